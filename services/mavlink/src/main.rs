//! `skyweave-mavlink --drone D [--udp HOST:PORT] [--bind ADDR] [--config FILE]`: the bridge
//! between the fabric and one drone's autopilot (PX4 or ArduPilot) over MAVLink 2 on UDP:
//! `drone/{D}/command` in, as set-points to `--udp`; the autopilot's pose out, as
//! `drone/{D}/pose`. What it sends and takes is [`mavlink_bridge::bridge`]; commands wake
//! the loop, the socket's datagrams are taken on its 10 ms tick.

use std::process::ExitCode;

use clap::Parser;
use ipc_types::ports::Receiver;
use ipc_types::{GuidanceCommand, monotonic_ns, topic};
use mavlink_bridge::bridge::{Bridge, DRAIN_EVERY, LinkArgs};
use runtime::{DroneArgs, Error, Event, Flow, ServiceRuntime};

#[derive(Debug, Parser)]
#[command(
    name = "skyweave-mavlink",
    about = "skyweave MAVLink bridge: guidance commands to an autopilot, its pose back"
)]
struct Cli {
    #[command(flatten)]
    service: DroneArgs,
    #[command(flatten)]
    link: LinkArgs,
}

#[derive(Clone, Copy)]
enum Input {
    Command,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| {
        let (drone, config) = (cli.service.drone, &cli.service.service.config);
        let (_, drone_cfg, mut rt) = runtime::start_drone_args("mavlink", &cli.service)?;
        let settings = cli.link.settings(drone, drone_cfg.mavlink.as_ref(), config);
        let settings = settings.map_err(Error::cannot_start)?;
        let bridge = Bridge::open(drone, &settings, &mut rt.counters);
        let mut bridge = bridge.map_err(Error::cannot_start)?;
        let commands = rt.receiver(topic::command(drone))?;
        let poses = rt.sender(topic::pose(drone))?;
        let inputs = [(Input::Command, commands.listener())];
        rt.run(&inputs, Some(DRAIN_EVERY), |event: Event<Input>, rt| {
            match event {
                Event::Input(Input::Command) => {
                    while let Some(cmd) = next(&commands, rt) {
                        bridge.command(&cmd, monotonic_ns(), &mut rt.counters);
                    }
                }
                Event::Tick => {
                    if let Some(pose) = bridge.tick(monotonic_ns(), &mut rt.counters) {
                        match poses.publish(|p| *p = pose) {
                            Ok(_) => rt.counters.add_to("poses_out", 1),
                            Err(e) => rt.counters.problem("send_failed", e),
                        }
                    }
                }
            }
            Flow::Continue
        })?;
        Ok(())
    })
}

/// The next queued command; a failed receive is counted and ends the batch.
fn next(rx: &Receiver<GuidanceCommand>, rt: &mut ServiceRuntime) -> Option<GuidanceCommand> {
    let got = rx.receive().unwrap_or_else(|e| {
        rt.counters.problem("receive_failed", e);
        None
    });
    got.map(|s| *s.payload())
}
