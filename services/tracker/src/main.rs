//! `skyweave-tracker`: the per-drone tracker.
//! - Service mode: `skyweave-tracker --drone D [--config FILE] [--preset paper|sort|byte]
//!   [--follow first|none] [--name tracker-D]` subscribes `drone/{D}/detections` and
//!   `drone/{D}/select` and publishes `drone/{D}/tracks`. The algorithm (input checks, frame
//!   gaps, following) is [`tracker::DroneTracker`]; this shell receives, loans the outgoing
//!   sample, stamps the trace, sends and counts.
//! - File mode: `--mot DET_TXT --out TRACKS_TXT` over MOTChallenge text.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{
    CounterId, Flow, ServiceRuntime, cannot_start, init_logging, relay, start_drone_service,
};
use ipc_types::{Detections, Stage, TargetSelection, Topic, Tracks, monotonic_ns};
use tracker::mot::{MotFile, track_file};
use tracker::{DroneTracker, FollowMode, Preset, ServiceSettings, Tracker};

#[derive(Debug, Parser)]
#[command(name = "skyweave-tracker", about = "skyweave per-drone tracker")]
struct Cli {
    /// Service mode: track this drone's detections.
    #[arg(long, value_name = "D", conflicts_with = "mot")]
    drone: Option<u32>,
    /// Service mode: the deployment config.
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// Service mode: unit name (node and health topic); default tracker-D.
    #[arg(long)]
    name: Option<String>,
    /// Service mode: whom to follow while the operator selected nobody: first (the oldest
    /// confirmed track) or none.
    #[arg(long, default_value = "first")]
    follow: FollowMode,
    /// File mode: MOTChallenge detections to track (det.txt).
    #[arg(long, value_name = "DET_TXT", requires = "out")]
    mot: Option<PathBuf>,
    /// File mode: where to write the tracks (MOTChallenge text).
    #[arg(long, value_name = "TRACKS_TXT", requires = "mot")]
    out: Option<PathBuf>,
    /// Parameter set: sort (reference SORT), paper (max_age 60, min_hits 7), byte.
    /// Default: paper in service mode (as the paper ran it), sort in file mode.
    #[arg(long)]
    preset: Option<Preset>,
    /// File mode: ignore detections scoring below this.
    #[arg(long, value_name = "X")]
    min_confidence: Option<f32>,
    /// File mode: seconds between frames (only scales reported velocities).
    #[arg(long, default_value_t = 1.0 / 30.0)]
    dt: f64,
}

/// What the process was asked to do.
enum Mode {
    File { det: PathBuf, out: PathBuf },
    Service { drone: u32 },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if cli.drone.is_some() {
        init_logging();
    } else {
        // File mode: plain text when stderr is not a terminal (its lines are grepped).
        tracing_subscriber::fmt()
            .with_env_filter(
                tracing_subscriber::EnvFilter::try_from_default_env()
                    .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
            )
            .with_writer(std::io::stderr)
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .init();
    }
    let mode = match (&cli.mot, &cli.out, cli.drone) {
        (_, _, Some(drone)) => Mode::Service { drone },
        (Some(det), Some(out), None) => Mode::File {
            det: det.clone(),
            out: out.clone(),
        },
        _ => {
            eprintln!(
                "skyweave-tracker: nothing to do: give --drone D (service) or \
                 --mot DET_TXT --out TRACKS_TXT (file)"
            );
            return ExitCode::from(2);
        }
    };
    let result = match mode {
        Mode::File { det, out } => run_file(&cli, &det, &out),
        Mode::Service { drone } => run_service(&cli, drone),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("skyweave-tracker: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Health counters of the service.
struct Ids {
    overflow: CounterId,
    frames_gap: CounterId,
    selections: CounterId,
}

fn run_service(cli: &Cli, drone: u32) -> anyhow::Result<()> {
    let (cfg, mut rt) = start_drone_service("tracker", &cli.config, drone, cli.name.as_deref());
    let Some(drone_cfg) = cfg.drone(drone) else {
        cannot_start(format!("no [[drone]] with id = {drone}"));
    };
    let camera = cfg.camera_of(drone_cfg);
    let preset = cli.preset.unwrap_or(Preset::Paper);
    let tx: Sender<Tracks> = rt.sender_or_exit(Topic::Tracks(drone));
    let det_rx: Receiver<Detections> = rt.receiver_or_exit(Topic::Detections(drone));
    let sel_rx: Receiver<TargetSelection> = rt.receiver_or_exit(Topic::Select(drone));
    let ids = Ids {
        overflow: rt.counters.register("overflow"),
        frames_gap: rt.counters.register("frames_gap"),
        selections: rt.counters.register("selections"),
    };
    let mut core = DroneTracker::new(ServiceSettings {
        drone,
        preset,
        follow: cli.follow,
        nominal_dt_s: 1.0 / cfg.fabric.rate_hz,
        frame_w: camera.width,
        frame_h: camera.height,
        started_ns: monotonic_ns(),
    });
    tracing::info!(
        drone,
        preset = preset.name(),
        follow = ?cli.follow,
        "tracking {} into {}",
        Topic::Detections(drone),
        Topic::Tracks(drone)
    );
    rt.run(&[det_rx.listener(), sel_rx.listener()], None, |_, rt| {
        drain(&det_rx, &sel_rx, &tx, &mut core, rt, &ids);
        Flow::Continue
    })?;
    Ok(())
}

fn drain_selections(
    rx: &Receiver<TargetSelection>,
    core: &mut DroneTracker,
    rt: &mut ServiceRuntime,
    ids: &Ids,
) {
    loop {
        match rx.receive() {
            Ok(Some(s)) => match core.select(s.payload()) {
                Ok(()) => {
                    rt.counters.inc(ids.selections);
                    tracing::info!(track = s.payload().track_id, "selection");
                }
                Err(r) => rt.counters.problem(r.kind(), r),
            },
            Ok(None) => break,
            Err(e) => {
                rt.counters.problem("receive_failed", e);
                break;
            }
        }
    }
}

/// Handles everything queued. Before each detections message the selections are drained,
/// so a selection published before a frame applies to that frame, even when that frame
/// arrived while the previous one was being processed.
fn drain(
    rx: &Receiver<Detections>,
    sel_rx: &Receiver<TargetSelection>,
    tx: &Sender<Tracks>,
    core: &mut DroneTracker,
    rt: &mut ServiceRuntime,
    ids: &Ids,
) {
    relay(
        rt,
        rx,
        tx,
        (Stage::TrackerRecv, Stage::TrackerSend),
        "tracks_out",
        |input, msg, rt| {
            drain_selections(sel_rx, core, rt, ids);
            core.process(input, msg)
        },
        |p, _, rt| {
            rt.counters.add(ids.frames_gap, p.gap);
            rt.counters.add(ids.overflow, p.overflow as u64);
            if p.invalid_boxes > 0 {
                rt.counters.problem(
                    "invalid_box",
                    format_args!("{} non-finite or inverted boxes dropped", p.invalid_boxes),
                );
                let id = rt.counters.register("invalid_box");
                rt.counters.add(id, p.invalid_boxes as u64 - 1);
            }
            if p.stream_restarted {
                rt.counters
                    .problem("stream_restarts", "frame numbers began again; new stream");
            }
            if p.capture_time_stuck {
                rt.counters.problem(
                    "capture_time_stuck",
                    "capture time did not advance; nominal frame period used",
                );
            }
        },
    );
}

fn run_file(cli: &Cli, det: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    let file = MotFile::read(det)?;
    let preset = cli.preset.unwrap_or(Preset::Sort);
    let mut config = preset.config();
    if let Some(c) = cli.min_confidence {
        config.min_confidence = c;
    }
    let mut tracker = Tracker::new(config);
    let f =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let frames = track_file(&file, &mut tracker, cli.dt, &mut w)
        .with_context(|| format!("cannot write {}", out.display()))?;
    w.flush()
        .with_context(|| format!("cannot write {}", out.display()))?;
    tracing::info!(
        det = %det.display(),
        out = %out.display(),
        preset = preset.name(),
        frames,
        skipped_lines = file.bad_lines.len(),
        "tracked"
    );
    Ok(())
}
