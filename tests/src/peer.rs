//! What the test peers (`src/bin/*.rs`) share: their common arguments, one way to print a
//! line, a heartbeat's counters as a line, [`listen`], the loop of the listeners
//! (`det-listen`, `cmd-listen`), [`feed`], the one loop of the scripted feeders
//! (`det-feed`, `tracks-feed`, `command-feed`), and [`join`], the recorders' join of frames
//! with the simulator's truth.
//!
//! A peer runs on the services' own runtime (`runtime::main`, [`runtime::ServiceRuntime`]),
//! so it starts, stops and exits as they do, and its readiness is the runtime's line
//! `{unit} ready`.

use std::collections::BTreeMap;
use std::io::Write;
use std::time::Duration;

use ipc_types::ports::Receiver;
use ipc_types::{DeploymentConfig, Health, Message, Topic};
use runtime::{Error, Event, Flow, ServiceArgs, ServiceRuntime};

pub mod feed;
pub mod join;

/// The arguments of a peer of one drone: `--config FILE [--name UNIT] [--drone D]
/// [--health UNIT]`.
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    #[command(flatten)]
    pub service: ServiceArgs,
    #[arg(long, default_value_t = 0)]
    pub drone: u32,
    /// Print the heartbeats of this unit.
    #[arg(long, value_name = "UNIT")]
    pub health: Option<String>,
}

/// Prints one line on stdout, flushed at once: the tests read it as it comes.
pub fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// `NAME=VALUE ...` of a heartbeat's counters.
pub fn counters(h: &Health) -> String {
    h.counters
        .iter()
        .map(|c| format!("{}={}", c.name.as_str(), c.value))
        .collect::<Vec<_>>()
        .join(" ")
}

/// A receiver of unit `unit`'s heartbeats.
pub fn health_receiver(rt: &ServiceRuntime, unit: &str) -> Result<Receiver<Health>, Error> {
    rt.fabric()
        .health_receiver(unit)
        .map_err(|e| Error::cannot_start(format!("{}: {e}", rt.name())))
}

impl PeerArgs {
    /// A receiver of the `--health` unit's heartbeats, if one is asked for.
    pub fn health_receiver(&self, rt: &ServiceRuntime) -> Result<Option<Receiver<Health>>, Error> {
        self.health
            .as_deref()
            .map(|u| health_receiver(rt, u))
            .transpose()
    }
}

/// The loop of a listener peer (`det-listen`, `cmd-listen`): prints `line` of every message
/// on `topic(d)` for each drone `d` of the config, and every 200 ms
/// `health UNIT pid=P beat=H NAME=VALUE ...` with the last heartbeat heard of each `health` unit.
pub fn listen<T: Message>(
    rt: &mut ServiceRuntime,
    cfg: &DeploymentConfig,
    topic: impl Fn(u32) -> Topic<T>,
    line: impl Fn(&T) -> String,
    health: &[String],
) -> Result<(), Error> {
    let rx = cfg
        .drones
        .iter()
        .map(|d| Ok((d.id, rt.receiver(topic(d.id))?)))
        .collect::<Result<BTreeMap<_, _>, Error>>()?;
    let health = health
        .iter()
        .map(|h| Ok((h.as_str(), health_receiver(rt, h)?)))
        .collect::<Result<Vec<_>, Error>>()?;
    let inputs: Vec<_> = rx.iter().map(|(d, r)| (*d, r.listener())).collect();
    let mut last: BTreeMap<&str, Health> = BTreeMap::new();
    let tick = Some(Duration::from_millis(200));
    rt.run(&inputs, tick, |event: Event<u32>, _| {
        match event {
            Event::Input(d) => {
                while let Ok(Some(s)) = rx[&d].receive() {
                    say(&line(s.payload()));
                }
            }
            Event::Tick => {
                for (unit, r) in &health {
                    while let Ok(Some(s)) = r.receive() {
                        last.insert(unit, *s.payload());
                    }
                }
                for (unit, h) in &last {
                    say(&format!(
                        "health {unit} pid={} beat={} {}",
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
}
