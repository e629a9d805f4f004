//! Listener of the two-host test (tests/tests/gateway_netns.rs): prints every
//! `global/tracks` message of its fabric, whole enough to compare two global trackers step
//! by step, with `--targets` every `drone/{d}/targets` message of the config's drones, and
//! every 200 ms the last heartbeat of each `--health` unit:
//!
//! `global time=T step=S count=C drones=MASK recv=R at=A tracks=ID:X:Y,...`
//! (T: the step's capture time, R: the global tracker's receive stamp, A: when this listener
//! took it, all CLOCK_MONOTONIC ns; the tracks in the message's order, positions in metres
//! to the micrometre), `targets D seq=S n=N capture=C at=A`, and
//! `health UNIT pid=P beat=H at=A NAME=VALUE ...`.
//! Ready (the runtime's line): `global-listen ready`.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ipc_types::*;
use runtime::{Event, Flow, ServiceArgs};
use skyweave_tests::peer::{counters, health_receiver, say};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// Print the heartbeats of this unit (repeatable).
    #[arg(long, value_name = "UNIT")]
    health: Vec<String>,
    /// Print every drone's targets messages too.
    #[arg(long)]
    targets: bool,
}

#[derive(Clone, Copy)]
enum Input {
    Global,
    /// Slot of the drone's receiver.
    Targets(usize),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("global-listen", &cli.service)?;
        let rx = rt.receiver(topic::global_tracks())?;
        let targets = (cfg.drones.iter().filter(|_| cli.targets))
            .map(|d| rt.receiver(topic::targets(d.id)))
            .collect::<Result<Vec<_>, _>>()?;
        let mut inputs = vec![(Input::Global, rx.listener())];
        inputs.extend((targets.iter().enumerate()).map(|(i, r)| (Input::Targets(i), r.listener())));
        let health = (cli.health.iter())
            .map(|u| Ok((u.as_str(), health_receiver(&rt, u)?)))
            .collect::<Result<Vec<_>, runtime::Error>>()?;
        let mut last: BTreeMap<&str, Health> = BTreeMap::new();
        let tick = Some(Duration::from_millis(200));
        rt.run(&inputs, tick, |event, _| {
            match event {
                Event::Input(Input::Global) => {
                    while let Ok(Some(s)) = rx.receive() {
                        say(&global_line(s.payload(), monotonic_ns()));
                    }
                }
                Event::Input(Input::Targets(i)) => {
                    while let Ok(Some(s)) = targets[i].receive() {
                        let (m, at) = (s.payload(), monotonic_ns());
                        say(&format!(
                            "targets {} seq={} n={} capture={} at={at}",
                            m.origin.drone,
                            m.origin.seq,
                            m.targets.len(),
                            m.origin.capture_ns
                        ));
                    }
                }
                Event::Tick => {
                    for (unit, r) in &health {
                        while let Ok(Some(s)) = r.receive() {
                            last.insert(unit, *s.payload());
                        }
                    }
                    let at = monotonic_ns();
                    for (unit, h) in &last {
                        say(&format!(
                            "health {unit} pid={} beat={} at={at} {}",
                            h.pid,
                            h.heartbeat,
                            counters(h)
                        ));
                    }
                }
            }
            Flow::Continue
        })?;
        Ok(())
    })
}

fn global_line(m: &GlobalTracks, at: u64) -> String {
    let tracks: Vec<String> = (m.tracks.iter())
        .map(|t| format!("{}:{:.6}:{:.6}", t.global_id, t.x, t.y))
        .collect();
    format!(
        "global time={} step={} count={} drones={:#b} recv={} at={at} tracks={}",
        m.time_ns,
        m.step,
        m.count,
        m.drones_mask,
        m.trace.get(Stage::GlobalRecv).unwrap_or(0),
        tracks.join(",")
    )
}
