//! `skyweave-localizer`: the per-drone localizer.
//! - Service mode: `skyweave-localizer --drone D [--config FILE] [--name localizer-D]`
//!   subscribes `drone/{D}/tracks` and publishes `drone/{D}/targets`. The algorithm is
//!   [`localizer::Localizer`]; this shell receives, loans the outgoing sample, stamps the
//!   trace, sends and counts.
//! - File mode: `skyweave-localizer --jsonl [FILE|-] [--config FILE]` reads JSON lines
//!   (see [`localizer::jsonl`]) from FILE or stdin and writes one result line each to stdout.

use std::io::BufRead;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use ipc_types::config::LocalizerConfig;
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{
    CounterId, Flow, ServiceRuntime, init_logging, load_config_or_exit, relay, start_drone_service,
};
use ipc_types::{Stage, Targets, Topic, Tracks};
use localizer::{Localizer, Settings, jsonl};

#[derive(Debug, Parser)]
#[command(name = "skyweave-localizer", about = "skyweave per-drone localizer")]
struct Cli {
    /// Service mode: localize this drone's tracks.
    #[arg(long, value_name = "D", conflicts_with = "jsonl")]
    drone: Option<u32>,
    /// The deployment config (its `[localizer]` section). File mode without it: the
    /// section's defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Service mode: unit name (node and health topic); default localizer-D.
    #[arg(long)]
    name: Option<String>,
    /// File mode: JSON lines from FILE, or stdin when FILE is `-` or not given.
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-")]
    jsonl: Option<PathBuf>,
}

const DEFAULT_CONFIG: &str = "configs/default.toml";

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    let result = match (cli.drone, &cli.jsonl) {
        (Some(drone), _) => run_service(&cli, drone),
        (None, Some(file)) => run_jsonl(&cli, file),
        (None, None) => {
            eprintln!(
                "skyweave-localizer: nothing to do: give --drone D (service) or \
                 --jsonl [FILE|-] (file)"
            );
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("skyweave-localizer: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run_jsonl(cli: &Cli, file: &PathBuf) -> anyhow::Result<()> {
    let settings = match &cli.config {
        Some(p) => Settings::from(&load_config_or_exit(p).localizer),
        None => Settings::from(&LocalizerConfig::default()),
    };
    let input: Box<dyn BufRead> = if file.as_os_str() == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        let f =
            std::fs::File::open(file).with_context(|| format!("cannot open {}", file.display()))?;
        Box::new(std::io::BufReader::new(f))
    };
    let out = std::io::BufWriter::new(std::io::stdout().lock());
    let sum = jsonl::run(input, out, &settings).context("reading or writing lines")?;
    tracing::info!(points = sum.points, errors = sum.errors, "localized");
    Ok(())
}

/// Health counters of the service.
struct Ids {
    targets_out: CounterId,
    horizon: CounterId,
    grazing: CounterId,
    overflow: CounterId,
}

fn run_service(cli: &Cli, drone: u32) -> anyhow::Result<()> {
    let path = cli
        .config
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_CONFIG));
    let (cfg, mut rt) = start_drone_service("localizer", &path, drone, cli.name.as_deref());
    let tx: Sender<Targets> = rt.sender_or_exit(Topic::Targets(drone));
    let rx: Receiver<Tracks> = rt.receiver_or_exit(Topic::Tracks(drone));
    let ids = Ids {
        targets_out: rt.counters.register("targets_out"),
        horizon: rt.counters.register("rejected_horizon"),
        grazing: rt.counters.register("rejected_grazing"),
        overflow: rt.counters.register("overflow"),
    };
    let core = Localizer::new(drone, Settings::from(&cfg.localizer));
    tracing::info!(
        drone,
        ground_z = cfg.localizer.ground_z,
        "localizing {} into {}",
        Topic::Tracks(drone),
        Topic::Targets(drone)
    );
    rt.run(&[rx.listener()], None, |_, rt| {
        drain(&rx, &tx, &core, rt, &ids);
        Flow::Continue
    })?;
    Ok(())
}

/// Handles everything queued.
fn drain(
    rx: &Receiver<Tracks>,
    tx: &Sender<Targets>,
    core: &Localizer,
    rt: &mut ServiceRuntime,
    ids: &Ids,
) {
    relay(
        rt,
        rx,
        tx,
        (Stage::LocalizerRecv, Stage::LocalizerSend),
        "messages_out",
        |input, msg, _| core.process(input, msg),
        |p, sent, rt| {
            rt.counters.add(ids.horizon, p.horizon as u64);
            rt.counters.add(ids.grazing, p.grazing as u64);
            rt.counters.add(ids.overflow, p.overflow as u64);
            for _ in 0..p.invalid_boxes {
                rt.counters
                    .problem("invalid_box", "non-finite or inverted track box dropped");
            }
            for _ in 0..p.not_above_ground {
                rt.counters.problem(
                    "camera_not_above_ground",
                    "camera at or below localizer.ground_z: no ground point (check the pose and \
                     [localizer] ground_z)",
                );
            }
            if sent {
                rt.counters.add(ids.targets_out, p.targets as u64);
            }
        },
    );
}
