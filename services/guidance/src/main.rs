//! `skyweave-guidance --drone D [--config FILE] [--name guidance-D]`: [`guidance::Guidance`]
//! from `drone/{D}/tracks` (which carries the tracker's follow state) to one
//! `drone/{D}/command` per message. A tick at `guidance.rate_hz` sends a hold when no tracks
//! came for `guidance.input_timeout_ms`: the drone stays where it is rather than flying on a
//! stale command or (after `sim.command_timeout_ms`) back to its path.

use std::{process::ExitCode, time::Duration};

use clap::Parser;
use guidance::{Guidance, InputWatch, Step};
use ipc_types::{GuidanceCommand, Stage, monotonic_ns, ports::Sender, topic};
use runtime::{DroneArgs, Error, Event, Flow, ServiceRuntime, relay};

#[derive(Debug, Parser)]
#[command(name = "skyweave-guidance", about = "skyweave per-drone guidance")]
struct Cli {
    #[command(flatten)]
    service: DroneArgs,
}

#[derive(Clone, Copy)]
enum Input {
    Tracks,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| serve(&cli.service))
}

fn serve(args: &DroneArgs) -> Result<(), Error> {
    let (cfg, _, mut rt) = runtime::start_drone_args("guidance", args)?;
    let mut core = Guidance::new(args.drone, &cfg.section().map_err(Error::cannot_start)?);
    let tx = rt.sender(topic::command(args.drone))?;
    let rx = rt.receiver(topic::tracks(args.drone))?;
    Step::register(&mut rt.counters);
    let mut watch = InputWatch::new(core.config(), monotonic_ns());
    let tick = Duration::from_secs_f64(1.0 / core.config().rate_hz);
    tracing::info!(smoothing = ?core.config().smoothing, "{} -> {}", rx.name(), tx.name());
    let stages = (Stage::GuidanceRecv, Stage::GuidanceSend);
    let inputs = [(Input::Tracks, rx.listener())];
    rt.run(&inputs, Some(tick), |event, rt| {
        match event {
            Event::Input(Input::Tracks) => {
                let step = |input: &_, msg: &mut _, _: &mut _| {
                    watch.seen(monotonic_ns());
                    core.process(input, msg)
                };
                relay(rt, &rx, &tx, stages, "commands_out", step, counted);
            }
            Event::Tick if watch.timed_out(monotonic_ns()) => send_hold(&tx, &mut core, rt),
            Event::Tick => {}
        }
        Flow::Continue
    })?;
    Ok(())
}

/// A command's step is counted once it was sent.
fn counted(step: &Step, sent: bool, rt: &mut ServiceRuntime) {
    if sent {
        step.count(&mut rt.counters);
    }
}

/// The hold sent while no tracks arrive.
fn send_hold(tx: &Sender<GuidanceCommand>, core: &mut Guidance, rt: &mut ServiceRuntime) {
    let mut step = None;
    let sent = tx.publish(|msg| {
        step = Some(core.hold_without_input(msg));
        msg.trace.stamp(Stage::GuidanceSend, monotonic_ns());
    });
    match &sent {
        Ok(_) => rt.counters.add_to("commands_out", 1),
        Err(e) => rt.counters.problem("send_failed", e),
    }
    if let Some(step) = step {
        counted(&step, sent.is_ok(), rt);
    }
}
