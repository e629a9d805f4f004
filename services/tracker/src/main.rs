//! `skyweave-tracker`: the per-drone tracker. Service mode (`--drone D`): `drone/{D}/detections`
//! and `drone/{D}/select` in, `drone/{D}/tracks` out, through [`tracker::DroneTracker`] (the
//! `deepsort` preset also takes `drone/{D}/embeddings` and publishes the tracks' appearance on
//! `drone/{D}/track_embeddings`; see [`tracker::serve`]). File mode: `--mot DET_TXT --out
//! TRACKS_TXT` over MOTChallenge text.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use runtime::{Error, ServiceArgs};
use tracker::file_mode::{self, FileArgs};
use tracker::serve::{self, ServeArgs};
use tracker::{DroneTracker, Preset, ServiceSettings};

#[derive(Debug, Parser)]
#[command(name = "skyweave-tracker", about = "skyweave per-drone tracker")]
struct Cli {
    /// Service mode: track this drone's detections.
    #[arg(long, value_name = "D", conflicts_with = "mot")]
    drone: Option<u32>,
    #[command(flatten)]
    service: ServiceArgs,
    #[command(flatten)]
    serve: ServeArgs,
    /// Parameter set: sort (reference SORT), paper (max_age 60, min_hits 7), byte,
    /// deepsort (appearance from the embeddings topic, or --embeddings in file mode).
    /// Default: byte in service mode (it wins on the bundled detector's boxes: README,
    /// "Per-drone preset"), sort in file mode.
    #[arg(long)]
    preset: Option<Preset>,
    #[command(flatten)]
    file: FileArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| match (cli.drone, &cli.file.mot, &cli.file.out) {
        (Some(drone), _, _) => run_service(&cli, drone),
        (None, Some(det), Some(out)) => file_mode::run(&cli.file, det, out, cli.preset)
            .map(drop)
            .map_err(Error::cannot_start),
        _ => Err(Error::cannot_start(
            "nothing to do: give --drone D (service) or --mot DET_TXT --out TRACKS_TXT (file)",
        )),
    })
}

fn run_service(cli: &Cli, drone: u32) -> Result<(), Error> {
    let (cfg, drone_cfg, mut rt) = runtime::start_drone("tracker", drone, &cli.service)?;
    let preset = cli.preset.unwrap_or(Preset::Byte);
    let settings = ServiceSettings::for_drone(&cfg, &drone_cfg, preset, cli.serve.follow);
    let core = DroneTracker::new(settings);
    if preset == Preset::DeepSort {
        let wait = Duration::from_millis(cli.serve.embeddings_wait_ms);
        serve::deepsort(&mut rt, core, drone, wait)
    } else {
        serve::plain(&mut rt, core, drone)
    }
}
