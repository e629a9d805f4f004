//! `skyweave-guidance --drone D [--config FILE] [--name guidance-D]`: the per-drone
//! guidance. Subscribes `drone/{D}/tracks` (which carries the tracker's follow state: the
//! operator's `drone/{D}/select` and the headless first-confirmed choice are made there)
//! and publishes one `drone/{D}/command` per tracks message. The algorithm is
//! [`guidance::Guidance`]; this shell receives, loans the outgoing sample, stamps the
//! trace, sends and counts. A tick at `guidance.rate_hz` sends a hold when no tracks came
//! for `guidance.input_timeout_ms`: without perception the drone stays where it is rather
//! than flying on a stale command or (after `sim.command_timeout_ms`) back to its path.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use guidance::{Guidance, Step};
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{
    CounterId, Flow, ServiceRuntime, Wake, init_logging, relay, start_drone_service,
};
use ipc_types::{GuidanceCommand, GuidanceMode, Stage, Topic, Tracks, monotonic_ns};

#[derive(Debug, Parser)]
#[command(name = "skyweave-guidance", about = "skyweave per-drone guidance")]
struct Cli {
    /// Steer this drone.
    #[arg(long, value_name = "D")]
    drone: u32,
    /// The deployment config (its `[guidance]` section).
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// Unit name (node and health topic); default guidance-D.
    #[arg(long)]
    name: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("skyweave-guidance: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Health counters of the service.
struct Ids {
    follow: CounterId,
    hold: CounterId,
    search: CounterId,
    no_input: CounterId,
    limited: CounterId,
}

impl Ids {
    fn count(&self, step: &Step, rt: &mut ServiceRuntime) {
        let id = match step.mode {
            GuidanceMode::Follow => self.follow,
            GuidanceMode::Hold => self.hold,
            GuidanceMode::Search => self.search,
        };
        rt.counters.inc(id);
        if step.limited {
            rt.counters.inc(self.limited);
        }
    }
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    let drone = cli.drone;
    let (cfg, mut rt) = start_drone_service("guidance", &cli.config, drone, cli.name.as_deref());
    let tx: Sender<GuidanceCommand> = rt.sender_or_exit(Topic::Command(drone));
    let rx: Receiver<Tracks> = rt.receiver_or_exit(Topic::Tracks(drone));
    let ids = Ids {
        follow: rt.counters.register("mode_follow"),
        hold: rt.counters.register("mode_hold"),
        search: rt.counters.register("mode_search"),
        no_input: rt.counters.register("holds_no_input"),
        limited: rt.counters.register("limited"),
    };
    let commands_out = rt.counters.register("commands_out");
    let mut core = Guidance::new(drone, &cfg.guidance);
    let timeout_ns = cfg.guidance.input_timeout_ms * 1_000_000;
    let tick = Duration::from_secs_f64(1.0 / cfg.guidance.rate_hz);
    // The pipeline gets one timeout from the start before guidance holds the drone.
    let mut last_input_ns = monotonic_ns();
    tracing::info!(
        drone,
        smoothing = ?cfg.guidance.smoothing,
        "guiding on {} into {}",
        Topic::Tracks(drone),
        Topic::Command(drone)
    );
    rt.run(&[rx.listener()], Some(tick), |wake, rt| {
        match wake {
            Wake::Input(_) => {
                relay(
                    rt,
                    &rx,
                    &tx,
                    (Stage::GuidanceRecv, Stage::GuidanceSend),
                    "commands_out",
                    |input, msg, _| {
                        last_input_ns = monotonic_ns();
                        core.process(input, msg)
                    },
                    |step, sent, rt| {
                        if sent {
                            ids.count(step, rt);
                        }
                    },
                );
            }
            Wake::Tick => {
                if monotonic_ns().saturating_sub(last_input_ns) > timeout_ns {
                    send_hold(&tx, &mut core, rt, &ids, commands_out);
                }
            }
        }
        Flow::Continue
    })?;
    Ok(())
}

/// The hold sent while no tracks arrive.
fn send_hold(
    tx: &Sender<GuidanceCommand>,
    core: &mut Guidance,
    rt: &mut ServiceRuntime,
    ids: &Ids,
    commands_out: CounterId,
) {
    let mut out = match tx.loan() {
        Ok(o) => o,
        Err(e) => {
            rt.counters.problem("send_failed", e);
            return;
        }
    };
    let msg = out.payload_mut();
    let step = core.hold_without_input(msg);
    msg.trace.stamp(Stage::GuidanceSend, monotonic_ns());
    match tx.send(out) {
        Ok(_) => {
            rt.counters.inc(commands_out);
            rt.counters.inc(ids.no_input);
            ids.count(&step, rt);
        }
        Err(e) => rt.counters.problem("send_failed", e),
    }
}
