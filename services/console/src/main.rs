//! `skyweave-console [--config FILE] [--name console]`: the operator's web page
//! ([`skyweave_console`]). Inputs: every drone's frames, tracks, targets, commands and
//! selections, the global tracks, and the health of every other `[[service]]`; a tick sends
//! the health strip. Output: the pages' selections on `drone/{d}/select`, published by a
//! thread of its own that sleeps until a page asks ([`ports::selections`]).

mod ports;

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ipc_types::monotonic_ns;
use ports::Input;
use runtime::{Error, Event, Flow, ServiceArgs, drain};
use skyweave_console::Console;

#[derive(Debug, Parser)]
#[command(
    name = "skyweave-console",
    about = "skyweave operator console (web page)"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| serve(&cli.service))
}

fn serve(args: &ServiceArgs) -> Result<(), Error> {
    let (cfg, mut rt) = runtime::start("console", args)?;
    let (s, ground_z, web) = ports::settings(&cfg, args)?;
    let units: Vec<String> = cfg
        .services
        .iter()
        .map(|u| u.name.clone())
        .filter(|n| n != rt.name())
        .collect();
    let ids: Vec<u32> = cfg.drones.iter().map(|d| d.id).collect();
    let p = ports::Ports::open(&rt, &ids, &units)?;
    let (mut console, asks) =
        Console::start(&cfg, &s, ground_z, units, web).map_err(Error::cannot_start)?;
    let publisher = ports::selections(
        cfg.fabric.clone(),
        format!("{}-select", rt.name()),
        ids,
        asks,
    )?;
    tracing::info!(
        token = s.token_file.is_some(),
        "operator console on http://{}/",
        s.listen
    );
    let inputs = p.inputs();
    let mut failed = None;
    rt.run(&inputs, Some(Duration::from_millis(500)), |event, rt| {
        let c = &mut console;
        match event {
            Event::Input(Input::Frame(i)) => ports::frame(c, i, &p.frames[i], rt),
            Event::Input(Input::Tracks(i)) => {
                drain(&p.tracks[i], rt, "tracks_in", |t| c.tracks(i, t))
            }
            Event::Input(Input::Targets(i)) => {
                drain(&p.targets[i], rt, "targets_in", |t| c.targets(i, t))
            }
            Event::Input(Input::Command(i)) => drain(&p.commands[i], rt, "commands_in", |m| {
                c.command(i, m).map(drop)
            }),
            Event::Input(Input::Select(i)) => {
                drain(&p.selects[i], rt, "selections_in", |m| c.selection(i, m))
            }
            Event::Input(Input::Global) => drain(&p.global, rt, "global_in", |g| c.global(g)),
            Event::Input(Input::Health(i)) => drain(&p.health[i], rt, "health_in", |h| {
                c.health(i, h, monotonic_ns());
                Ok(())
            }),
            Event::Tick => {
                if let Err(e) = c.tick(monotonic_ns(), &mut rt.counters) {
                    failed = Some(e);
                    return Flow::Stop;
                }
            }
        }
        Flow::Continue
    })?;
    console.hub().close_selections();
    let _ = publisher.join();
    failed.map_or(Ok(()), |e| Err(Error::failed(e)))
}
