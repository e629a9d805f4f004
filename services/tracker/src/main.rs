//! `skyweave-tracker`: the per-drone tracker. Service mode (`--drone D`): `drone/{D}/detections`
//! and `drone/{D}/select` in, `drone/{D}/tracks` out, through [`tracker::DroneTracker`].
//! File mode: `--mot DET_TXT --out TRACKS_TXT` over MOTChallenge text.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ipc_types::{Stage, topic};
use runtime::{Error, Event, Flow, ServiceArgs, ServiceRuntime, drain, relay};
use tracker::appearance::{EmbeddingJoin, Missing, Ready};
use tracker::file_mode::{self, FileArgs};
use tracker::{DroneTracker, FollowMode, Preset, ServiceSettings};

#[derive(Debug, Parser)]
#[command(name = "skyweave-tracker", about = "skyweave per-drone tracker")]
struct Cli {
    /// Service mode: track this drone's detections.
    #[arg(long, value_name = "D", conflicts_with = "mot")]
    drone: Option<u32>,
    #[command(flatten)]
    service: ServiceArgs,
    /// Service mode: whom to follow while the operator selected nobody: first (the oldest
    /// confirmed track) or none.
    #[arg(long, default_value = "first")]
    follow: FollowMode,
    /// Parameter set: sort (reference SORT), paper (max_age 60, min_hits 7), byte,
    /// deepsort (appearance from the embeddings topic, or --embeddings in file mode).
    /// Default: byte in service mode (it wins on the bundled detector's boxes: README,
    /// "Per-drone preset"), sort in file mode.
    #[arg(long)]
    preset: Option<Preset>,
    /// Service mode, deepsort: how long a frame's detections wait for its embeddings
    /// before it is tracked without them (motion and IoU only, counted).
    #[arg(long, value_name = "MS", default_value_t = 100)]
    embeddings_wait_ms: u64,
    #[command(flatten)]
    file: FileArgs,
}

#[derive(Clone, Copy)]
enum Input {
    Detections,
    Select,
    Embeddings,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| match (cli.drone, &cli.file.mot, &cli.file.out) {
        (Some(drone), _, _) => serve(&cli, drone),
        (None, Some(det), Some(out)) => file_mode::run(&cli.file, det, out, cli.preset)
            .map(drop)
            .map_err(Error::cannot_start),
        _ => Err(Error::cannot_start(
            "nothing to do: give --drone D (service) or --mot DET_TXT --out TRACKS_TXT (file)",
        )),
    })
}

fn serve(cli: &Cli, drone: u32) -> Result<(), Error> {
    let (cfg, drone_cfg, mut rt) = runtime::start_drone("tracker", drone, &cli.service)?;
    let preset = cli.preset.unwrap_or(Preset::Byte);
    if preset == Preset::DeepSort {
        return serve_deepsort(cli, drone);
    }
    let mut core = DroneTracker::new(ServiceSettings::for_drone(
        &cfg, &drone_cfg, preset, cli.follow,
    ));
    let tx = rt.sender(topic::tracks(drone))?;
    let det = rt.receiver(topic::detections(drone))?;
    let sel = rt.receiver(topic::select(drone))?;
    rt.counters.register("selections");
    tracing::info!(preset = preset.name(), follow = ?cli.follow, "{} -> {}", det.name(), tx.name());
    let inputs = [
        (Input::Detections, det.listener()),
        (Input::Select, sel.listener()),
    ];
    let stages = (Stage::TrackerRecv, Stage::TrackerSend);
    rt.run(&inputs, None, |_: Event<Input>, rt| {
        // Selections first: one published before a frame applies to that frame.
        let step = |input: &_, msg: &mut _, rt: &mut ServiceRuntime| {
            drain(&sel, rt, "selections", |s| core.select(s));
            core.process(input, msg)
        };
        relay(rt, &det, &tx, stages, "tracks_out", step, |p, _, rt| {
            p.count(&mut rt.counters)
        });
        Flow::Continue
    })?;
    Ok(())
}

/// The `deepsort` preset: detections wait for their frame's embeddings
/// ([`EmbeddingJoin`]), then go through the tracker as in [`serve`].
fn serve_deepsort(cli: &Cli, drone: u32) -> Result<(), Error> {
    let (cfg, drone_cfg, mut rt) = runtime::start_drone("tracker", drone, &cli.service)?;
    let mut core = DroneTracker::new(ServiceSettings::for_drone(
        &cfg,
        &drone_cfg,
        Preset::DeepSort,
        cli.follow,
    ));
    let tx = rt.sender(topic::tracks(drone))?;
    let det = rt.receiver(topic::detections(drone))?;
    let emb = rt.receiver(topic::embeddings(drone))?;
    let sel = rt.receiver(topic::select(drone))?;
    rt.counters.register("selections");
    let wait = Duration::from_millis(cli.embeddings_wait_ms.max(1));
    let mut join = EmbeddingJoin::new(wait.as_nanos() as u64);
    tracing::info!(
        preset = "deepsort",
        follow = ?cli.follow,
        embeddings_wait_ms = cli.embeddings_wait_ms,
        "{} + {} -> {}",
        det.name(),
        emb.name(),
        tx.name()
    );
    let inputs = [
        (Input::Detections, det.listener()),
        (Input::Embeddings, emb.listener()),
        (Input::Select, sel.listener()),
    ];
    for c in [
        "messages_in",
        "tracks_out",
        "frames_with_embeddings",
        "frames_no_embeddings",
    ] {
        rt.counters.register(c);
    }
    rt.run(&inputs, Some(wait / 4), |_: Event<Input>, rt| {
        drain(&sel, rt, "selections", |s| core.select(s));
        drain(&det, rt, "messages_in", |d| {
            join.push_detections(ipc_types::monotonic_ns(), d);
            Ok(())
        });
        drain(&emb, rt, "embeddings_in", |e| {
            join.push_embeddings(e);
            Ok(())
        });
        while let Some(ready) = join.pop_ready(ipc_types::monotonic_ns()) {
            track_one(&mut core, &tx, rt, ready);
        }
        Flow::Continue
    })?;
    Ok(())
}

fn track_one(
    core: &mut DroneTracker,
    tx: &ipc_types::ports::Sender<ipc_types::messages::Tracks>,
    rt: &mut ServiceRuntime,
    ready: Ready,
) {
    match &ready.embeddings {
        Ok(_) => rt.counters.add_to("frames_with_embeddings", 1),
        Err(why) => {
            rt.counters.add_to("frames_no_embeddings", 1);
            if *why == Missing::Overflow {
                rt.counters.problem(
                    "embeddings_overflow",
                    "frames waited for embeddings beyond the queue; tracked without",
                );
            }
        }
    }
    let mut out = match tx.loan() {
        Ok(o) => o,
        Err(e) => {
            rt.counters.problem("send_failed", e);
            return;
        }
    };
    let msg = out.payload_mut();
    let emb = ready.embeddings.as_deref().ok();
    let p = match core.process_with(&ready.detections, emb, msg) {
        Ok(p) => p,
        Err(r) => {
            rt.counters.problem(r.kind(), r);
            return;
        }
    };
    msg.trace.stamp(Stage::TrackerRecv, ready.received_ns);
    msg.trace
        .stamp(Stage::TrackerSend, ipc_types::monotonic_ns());
    match tx.send(out) {
        Ok(_) => rt.counters.add_to("tracks_out", 1),
        Err(e) => rt.counters.problem("send_failed", e),
    }
    p.count(&mut rt.counters);
}
