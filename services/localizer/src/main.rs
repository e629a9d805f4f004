//! `skyweave-localizer`: the per-drone localizer.
//! - Service mode: `skyweave-localizer --drone D [--config FILE] [--name localizer-D]`
//!   subscribes `drone/{D}/tracks` and publishes `drone/{D}/targets`, through
//!   [`localizer::Localizer`].
//! - File mode: `skyweave-localizer --jsonl [FILE|-] [--config FILE]` reads JSON lines
//!   (see [`localizer::jsonl`]) from FILE or stdin and writes one result line each to stdout;
//!   without `--config`, the `[localizer]` section's defaults.

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser};
use ipc_types::{Stage, topic};
use localizer::file_mode::{self, FileArgs};
use localizer::{Localizer, Processed};
use runtime::{Error, Flow, ServiceArgs, relay};

#[derive(Debug, Parser)]
#[command(name = "skyweave-localizer", about = "skyweave per-drone localizer")]
#[command(after_help = "File mode without --config: the [localizer] section's defaults.")]
struct Cli {
    /// Service mode: localize this drone's tracks.
    #[arg(long, value_name = "D", conflicts_with = "jsonl")]
    drone: Option<u32>,
    #[command(flatten)]
    service: ServiceArgs,
    #[command(flatten)]
    file: FileArgs,
}

#[derive(Clone, Copy)]
enum Input {
    Tracks,
}

fn main() -> ExitCode {
    let matches = Cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let given = matches.value_source("config") == Some(clap::parser::ValueSource::CommandLine);
    let config = given.then_some(cli.service.config.as_path());
    runtime::main(|| match (cli.drone, &cli.file.jsonl) {
        (Some(drone), _) => serve(&cli, drone),
        (None, Some(input)) => file_mode::run(input, config).map(drop).map_err(|e| {
            if e.at_start() {
                Error::cannot_start(e)
            } else {
                Error::failed(e)
            }
        }),
        (None, None) => Err(Error::cannot_start(
            "nothing to do: give --drone D (service) or --jsonl [FILE|-] (file)",
        )),
    })
}

fn serve(cli: &Cli, drone: u32) -> Result<(), Error> {
    let (cfg, _, mut rt) = runtime::start_drone("localizer", drone, &cli.service)?;
    let core = Localizer::new(drone, cfg.section().map_err(Error::cannot_start)?);
    let tx = rt.sender(topic::targets(drone))?;
    let rx = rt.receiver(topic::tracks(drone))?;
    Processed::register(&mut rt.counters);
    let ground_z = core.settings().ground_z;
    tracing::info!(ground_z, "localizing {} into {}", rx.name(), tx.name());
    let stages = (Stage::LocalizerRecv, Stage::LocalizerSend);
    rt.run(&[(Input::Tracks, rx.listener())], None, |_, rt| {
        let step = |input: &_, msg: &mut _, _: &mut _| core.process(input, msg);
        relay(rt, &rx, &tx, stages, "messages_out", step, |p, sent, rt| {
            p.count(&mut rt.counters);
            if sent {
                p.count_sent(&mut rt.counters);
            }
        });
        Flow::Continue
    })?;
    Ok(())
}
