//! `skyweave-tracker`: the per-drone tracker. Service mode (`--drone D`): `drone/{D}/detections`
//! and `drone/{D}/select` in, `drone/{D}/tracks` out, through [`tracker::DroneTracker`].
//! File mode: `--mot DET_TXT --out TRACKS_TXT` over MOTChallenge text.

use std::process::ExitCode;

use clap::Parser;
use ipc_types::{Stage, topic};
use runtime::{Error, Event, Flow, ServiceArgs, ServiceRuntime, drain, relay};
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
    /// Default: paper in service mode (as the paper ran it), sort in file mode.
    #[arg(long)]
    preset: Option<Preset>,
    #[command(flatten)]
    file: FileArgs,
}

#[derive(Clone, Copy)]
enum Input {
    Detections,
    Select,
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
    let preset = cli.preset.unwrap_or(Preset::Paper);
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
