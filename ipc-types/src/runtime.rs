//! What every service repeats, written once: logging, the config, the node, the WaitSet loop
//! with its wake-ups and ticks, SIGTERM/SIGINT, health counters and heartbeats, dead-peer
//! cleanup, and the exit-2 rule for a service that cannot start.
//!
//! A service's `main.rs` opens its ports, then calls [`ServiceRuntime::run`] with the
//! listeners it waits on and one handler.

use std::collections::HashSet;
use std::fmt::Display;
use std::path::Path;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use crate::clock::monotonic_ns;
use crate::config::DeploymentConfig;
use crate::fixed::FixedStr;
use crate::messages::{Counter, Health, MAX_COUNTERS};
use crate::names::Topic;
use crate::ports::{Fabric, PortError, Receiver, Sender};

/// Exit status of a service that cannot start (bad config, missing model or library).
pub const EXIT_CANNOT_START: i32 = 2;

/// Logs to stderr with `RUST_LOG` (default `info`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .try_init();
    // iceoryx2 logs through its own logger; keep it to warnings and worse.
    set_log_level(LogLevel::Warn);
}

/// Prints one line naming what is wrong and how to fix it, and exits with status 2.
pub fn cannot_start(what: impl Display) -> ! {
    eprintln!("error: {what}");
    std::process::exit(EXIT_CANNOT_START)
}

/// Loads the deployment config or exits 2 with the file, key and problem.
pub fn load_config_or_exit(path: &Path) -> DeploymentConfig {
    DeploymentConfig::load(path).unwrap_or_else(|e| cannot_start(e))
}

/// What every per-drone service does first: loads `config`, checks that it has a
/// `[[drone]]` with id `drone`, names the unit (`{kind}-{drone}` unless `name` is given) and
/// joins the fabric. Any failure exits 2 with one line naming the file or the unit.
pub fn start_drone_service(
    kind: &str,
    config: &Path,
    drone: u32,
    name: Option<&str>,
) -> (DeploymentConfig, ServiceRuntime) {
    let cfg = load_config_or_exit(config);
    if cfg.drone(drone).is_none() {
        cannot_start(format!(
            "{}: no [[drone]] with id = {drone}; give --drone one of {:?}",
            config.display(),
            cfg.drones.iter().map(|d| d.id).collect::<Vec<_>>()
        ));
    }
    let name = name.map_or_else(|| format!("{kind}-{drone}"), str::to_string);
    let rt = ServiceRuntime::new(&name, &cfg)
        .unwrap_or_else(|e| cannot_start(format!("{name}: cannot join the fabric: {e}")));
    (cfg, rt)
}

/// Handle of a registered counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CounterId(usize);

/// Named monotonic counters, published in every heartbeat.
#[derive(Debug, Default)]
pub struct Counters {
    names: Vec<&'static str>,
    values: Vec<u64>,
    /// Problem kinds already logged (each is logged once, counted always).
    logged: HashSet<&'static str>,
}

impl Counters {
    /// Registers `name` (at most [`MAX_COUNTERS`] are published; more are kept locally).
    pub fn register(&mut self, name: &'static str) -> CounterId {
        if let Some(i) = self.names.iter().position(|n| *n == name) {
            return CounterId(i);
        }
        if self.names.len() == MAX_COUNTERS {
            tracing::warn!(
                "more than {MAX_COUNTERS} health counters: {name} and later ones are counted \
                 but not published"
            );
        }
        self.names.push(name);
        self.values.push(0);
        CounterId(self.names.len() - 1)
    }

    pub fn add(&mut self, id: CounterId, n: u64) {
        self.values[id.0] = self.values[id.0].saturating_add(n);
    }

    pub fn inc(&mut self, id: CounterId) {
        self.add(id, 1);
    }

    /// Sets a gauge-like counter (e.g. last inference time in µs).
    pub fn set(&mut self, id: CounterId, v: u64) {
        self.values[id.0] = v;
    }

    pub fn get(&self, id: CounterId) -> u64 {
        self.values[id.0]
    }

    pub fn value(&self, name: &str) -> Option<u64> {
        self.names
            .iter()
            .position(|n| *n == name)
            .map(|i| self.values[i])
    }

    /// Counts a problem of `kind` (a counter of that name) and logs it the first time only.
    pub fn problem(&mut self, kind: &'static str, detail: impl Display) {
        let id = self.register(kind);
        self.inc(id);
        if self.logged.insert(kind) {
            tracing::warn!("{kind}: {detail} (further cases are counted in health, not logged)");
        }
    }

    fn write_into(&self, health: &mut Health) {
        health.counters.clear();
        for (name, value) in self.names.iter().zip(&self.values).take(MAX_COUNTERS) {
            health.counters.push(Counter {
                name: FixedStr::new(name),
                value: *value,
            });
        }
    }
}

/// Why a one-in, one-out stage refused a message: counted under `kind`, logged once.
pub trait Refusal: Display {
    fn kind(&self) -> &'static str;
}

/// Messages that never arrived, from the sequence numbers of one upstream (one drone's
/// stage). A number at or below the last one seen means the upstream restarted and counts
/// nothing: the count starts again from it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqGaps {
    last: Option<u64>,
}

impl SeqGaps {
    /// Records `seq` and returns how many numbers were skipped since the last one.
    pub fn observe(&mut self, seq: u64) -> u64 {
        let missed = match self.last {
            Some(last) if seq > last => seq - last - 1,
            _ => 0,
        };
        self.last = Some(seq);
        missed
    }
}

/// Messages that carry the [`crate::messages::Origin`] of the frame they come from.
pub trait HasOrigin {
    fn origin(&self) -> &crate::messages::Origin;
}

macro_rules! has_origin {
    ($($t:ty),*) => {$(
        impl HasOrigin for $t {
            fn origin(&self) -> &crate::messages::Origin {
                &self.origin
            }
        }
    )*};
}
has_origin!(
    crate::messages::Detections,
    crate::messages::Tracks,
    crate::messages::Targets
);

/// The loop of a one-in, one-out stage (tracker, localizer, guidance): for each queued
/// input, loans a zeroed output in place and lets `process` fill it from the input; a
/// refused input is counted under its kind and its loan goes back unsent. Otherwise the
/// output is stamped with `recv` (when the input was taken) and `send` and sent, and
/// `counted` records the stage's own figures (told whether the send succeeded). Inputs and
/// outputs are counted as `messages_in` and `out_counter`; inputs that never arrived (gaps
/// in their origin's sequence numbers: upstream drops, a full buffer) as `messages_gap`.
pub fn relay<I, O, P, E>(
    rt: &mut ServiceRuntime,
    rx: &crate::ports::Receiver<I>,
    tx: &Sender<O>,
    (recv, send): (crate::messages::Stage, crate::messages::Stage),
    out_counter: &'static str,
    mut process: impl FnMut(&I, &mut O, &mut ServiceRuntime) -> Result<P, E>,
    mut counted: impl FnMut(&P, bool, &mut ServiceRuntime),
) where
    I: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + HasOrigin,
    O: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + bytemuck::Zeroable + TraceMut,
    E: Refusal,
{
    let messages_in = rt.counters.register("messages_in");
    let messages_gap = rt.counters.register("messages_gap");
    let messages_out = rt.counters.register(out_counter);
    loop {
        let input = match rx.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => {
                rt.counters.problem("receive_failed", e);
                break;
            }
        };
        let recv_ns = monotonic_ns();
        rt.counters.inc(messages_in);
        let missed = rt.relay_input_seq.observe(input.payload().origin().seq);
        rt.counters.add(messages_gap, missed);
        let mut out = match tx.loan() {
            Ok(o) => o,
            Err(e) => {
                rt.counters.problem("send_failed", e);
                continue;
            }
        };
        let msg = out.payload_mut();
        let p = match process(input.payload(), msg, rt) {
            Ok(p) => p,
            Err(r) => {
                rt.counters.problem(r.kind(), r);
                continue;
            }
        };
        drop(input);
        msg.trace_mut().stamp(recv, recv_ns);
        msg.trace_mut().stamp(send, monotonic_ns());
        let sent = match tx.send(out) {
            Ok(_) => {
                rt.counters.inc(messages_out);
                true
            }
            Err(e) => {
                rt.counters.problem("send_failed", e);
                false
            }
        };
        counted(&p, sent, rt);
    }
}

/// Outputs of a relay stage carry a trace it stamps.
pub trait TraceMut {
    fn trace_mut(&mut self) -> &mut crate::messages::Trace;
}

impl TraceMut for crate::messages::Tracks {
    fn trace_mut(&mut self) -> &mut crate::messages::Trace {
        &mut self.trace
    }
}

impl TraceMut for crate::messages::Targets {
    fn trace_mut(&mut self) -> &mut crate::messages::Trace {
        &mut self.trace
    }
}

impl TraceMut for crate::messages::GuidanceCommand {
    fn trace_mut(&mut self) -> &mut crate::messages::Trace {
        &mut self.trace
    }
}

/// Why a handler woke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The input at this index (in the slice given to `run`) has events.
    Input(usize),
    /// The periodic tick given to `run` fired.
    Tick,
}

/// What the loop does after a handler returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

/// How the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// SIGTERM or SIGINT.
    Signal,
    /// A handler returned [`Flow::Stop`].
    Stopped,
}

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error("event loop: {0}")]
    WaitSet(String),
}

/// A running service: its name, node, counters and heartbeat.
pub struct ServiceRuntime {
    name: String,
    fabric: Fabric,
    health: Sender<Health>,
    pub counters: Counters,
    started_ns: u64,
    heartbeat: u64,
    health_interval: Duration,
    /// The sequence numbers [`relay`] has seen (a service runs one relay).
    relay_input_seq: SeqGaps,
}

impl ServiceRuntime {
    /// Joins the fabric as unit `name` (node name and health topic).
    pub fn new(name: &str, cfg: &DeploymentConfig) -> Result<Self, RuntimeError> {
        let fabric = Fabric::new(name, &cfg.fabric)?;
        let health = fabric.health_sender::<Health>(name)?;
        Ok(Self {
            name: name.to_string(),
            fabric,
            health,
            counters: Counters::default(),
            started_ns: monotonic_ns(),
            heartbeat: 0,
            health_interval: Duration::from_millis(cfg.fabric.health_interval_ms),
            relay_input_seq: SeqGaps::default(),
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn fabric(&self) -> &Fabric {
        &self.fabric
    }

    /// [`Fabric::sender`], or exit 2 naming this unit and the port.
    pub fn sender_or_exit<T: std::fmt::Debug + ZeroCopySend + bytemuck::Zeroable>(
        &self,
        topic: Topic,
    ) -> Sender<T> {
        self.fabric
            .sender(topic)
            .unwrap_or_else(|e| cannot_start(format!("{}: {e}", self.name)))
    }

    /// [`Fabric::receiver`], or exit 2 naming this unit and the port.
    pub fn receiver_or_exit<T: std::fmt::Debug + ZeroCopySend>(&self, topic: Topic) -> Receiver<T> {
        self.fabric
            .receiver(topic)
            .unwrap_or_else(|e| cannot_start(format!("{}: {e}", self.name)))
    }

    /// Publishes the counters now.
    pub fn publish_health(&mut self) {
        self.heartbeat += 1;
        let (name, started, beat, pid) = (
            &self.name,
            self.started_ns,
            self.heartbeat,
            std::process::id(),
        );
        let counters = &self.counters;
        let r = self.health.publish(|h| {
            h.service = FixedStr::new(name);
            h.pid = pid;
            h.started_ns = started;
            h.now_ns = monotonic_ns();
            h.heartbeat = beat;
            counters.write_into(h);
        });
        if let Err(e) = r {
            tracing::debug!("health publish failed: {e}");
        }
    }

    /// Runs the event loop until SIGTERM/SIGINT or the handler stops it.
    ///
    /// `inputs` are the listeners of the receivers this service waits on; the handler is
    /// called with [`Wake::Input(i)`] after the listener's events were consumed (it then
    /// drains receiver `i`), and with [`Wake::Tick`] every `tick` if one is given. Health
    /// is published every `fabric.health_interval_ms`, and dead peers are cleaned up when
    /// an input reports one.
    pub fn run(
        &mut self,
        inputs: &[&Listener<ipc::Service>],
        tick: Option<Duration>,
        mut handler: impl FnMut(Wake, &mut ServiceRuntime) -> Flow,
    ) -> Result<Ended, RuntimeError> {
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?;
        let mut guards = Vec::with_capacity(inputs.len());
        for l in inputs {
            guards.push(
                waitset
                    .attach_notification(*l)
                    .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?,
            );
        }
        let health_guard = waitset
            .attach_interval(self.health_interval)
            .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?;
        let tick_guard = match tick {
            Some(t) => Some(
                waitset
                    .attach_interval(t)
                    .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?,
            ),
            None => None,
        };
        let peers_died = self.counters.register("peers_died");
        self.publish_health();
        tracing::info!(service = %self.name, "running");

        let mut stopped = false;
        let result = waitset.wait_and_process(|id| {
            for (i, g) in guards.iter().enumerate() {
                if id.has_event_from(g) {
                    let mut died = false;
                    let _ = inputs[i].try_wait(|ev| {
                        if ev.id == EventId::new(crate::ports::event::PEER_DIED) {
                            died = true;
                        }
                    });
                    if died {
                        self.counters.inc(peers_died);
                        self.fabric.cleanup_dead_nodes();
                    }
                    if handler(Wake::Input(i), self) == Flow::Stop {
                        stopped = true;
                        return CallbackProgression::Stop;
                    }
                }
            }
            if let Some(g) = &tick_guard
                && id.has_event_from(g)
                && handler(Wake::Tick, self) == Flow::Stop
            {
                stopped = true;
                return CallbackProgression::Stop;
            }
            if id.has_event_from(&health_guard) {
                self.publish_health();
            }
            CallbackProgression::Continue
        });
        match result {
            Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt) => {
                tracing::info!(service = %self.name, "signal received, shutting down");
                Ok(Ended::Signal)
            }
            Ok(_) if stopped => Ok(Ended::Stopped),
            Ok(_) => Ok(Ended::Stopped),
            Err(e) => Err(RuntimeError::WaitSet(format!("{e:?}"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_register_once_and_problems_count() {
        let mut c = Counters::default();
        let a = c.register("frames_in");
        assert_eq!(c.register("frames_in"), a);
        c.inc(a);
        c.add(a, 2);
        c.problem("bad_frame", "size 3");
        c.problem("bad_frame", "size 4");
        assert_eq!(c.value("frames_in"), Some(3));
        assert_eq!(c.value("bad_frame"), Some(2));
        let mut h = Health::default();
        c.write_into(&mut h);
        assert_eq!(h.counter("bad_frame"), Some(2));
    }

    #[test]
    fn seq_gaps_count_skipped_numbers_and_restart_on_a_lower_one() {
        let mut g = SeqGaps::default();
        assert_eq!(g.observe(7), 0, "the first message has nothing before it");
        assert_eq!(g.observe(8), 0);
        assert_eq!(g.observe(11), 2);
        assert_eq!(g.observe(11), 0, "a repeat is not a gap");
        assert_eq!(g.observe(0), 0, "upstream restarted");
        assert_eq!(g.observe(1), 0);
        assert_eq!(g.observe(4), 2);
    }
}
