//! A running service: its node, health heartbeat and event loop.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_posix::signal::SignalHandler;

use ipc_types::config::DroneConfig;
use ipc_types::fixed::FixedStr;
use ipc_types::messages::{Frame, Health, Message};
use ipc_types::ports::{Fabric, FrameReceiver, FrameSender, PortError, Receiver, Sender};
use ipc_types::{DeploymentConfig, Topic, monotonic_ns};

use crate::args::{DroneArgs, ServiceArgs};
use crate::exit::Error;
use crate::notify::{Notifier, status_line};
use ipc_types::health::{Counters, SeqGaps};

/// Loads the config and joins the fabric as unit `--name`, else `kind`: what a service of the
/// whole fabric (detector, global tracker) does first. Fails as [`Error::CannotStart`].
pub fn start(kind: &str, args: &ServiceArgs) -> Result<(DeploymentConfig, ServiceRuntime), Error> {
    let cfg = DeploymentConfig::load(&args.config).map_err(Error::cannot_start)?;
    let rt = ServiceRuntime::join(&args.unit(kind), &cfg)?;
    Ok((cfg, rt))
}

/// What every per-drone service does first: loads the config, checks that it has a
/// `[[drone]]` with id `--drone`, names the unit (`{kind}-{drone}` unless `--name` is
/// given) and joins the fabric. Fails as [`Error::CannotStart`] naming the file or the unit.
pub fn start_drone(
    kind: &str,
    drone: u32,
    args: &ServiceArgs,
) -> Result<(DeploymentConfig, DroneConfig, ServiceRuntime), Error> {
    let cfg = DeploymentConfig::load(&args.config).map_err(Error::cannot_start)?;
    let Some(drone_cfg) = cfg.drone(drone).cloned() else {
        return Err(Error::cannot_start(format!(
            "{}: no [[drone]] with id = {drone}; give --drone one of {:?}",
            args.config.display(),
            cfg.drones.iter().map(|d| d.id).collect::<Vec<_>>()
        )));
    };
    let rt = ServiceRuntime::join(&args.unit(&format!("{kind}-{drone}")), &cfg)?;
    Ok((cfg, drone_cfg, rt))
}

/// [`start_drone`] with the arguments of a service that has only its service mode.
pub fn start_drone_args(
    kind: &str,
    args: &DroneArgs,
) -> Result<(DeploymentConfig, DroneConfig, ServiceRuntime), Error> {
    start_drone(kind, args.drone, &args.service)
}

/// Why a handler woke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event<I> {
    /// This input (as named in the list given to `run`) has events; drain its receiver.
    Input(I),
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
    /// The sequence numbers [`crate::relay`] has seen (a service runs one relay).
    pub(crate) relay_input_seq: SeqGaps,
    /// The service manager (systemd, or `skyweave up`), when one started this process.
    notifier: Notifier,
}

impl ServiceRuntime {
    /// Joins the fabric as unit `name` (node name and health topic).
    pub fn new(name: &str, cfg: &DeploymentConfig) -> Result<Self, RuntimeError> {
        let fabric = Fabric::new(name, &cfg.fabric)?;
        let health = fabric.health_sender(name)?;
        Ok(Self {
            name: name.to_string(),
            fabric,
            health,
            counters: Counters::default(),
            started_ns: monotonic_ns(),
            heartbeat: 0,
            health_interval: Duration::from_millis(cfg.fabric.health_interval_ms),
            relay_input_seq: SeqGaps::default(),
            notifier: Notifier::from_env(),
        })
    }

    /// [`new`](Self::new), failing as [`Error::CannotStart`].
    pub fn join(name: &str, cfg: &DeploymentConfig) -> Result<Self, Error> {
        // Before any port: a /dev/shm too small for the fabric is a SIGBUS later.
        ipc_types::shm::check(cfg).map_err(|e| Error::cannot_start(format!("{name}: {e}")))?;
        Self::new(name, cfg)
            .map_err(|e| Error::cannot_start(format!("{name}: cannot join the fabric: {e}")))
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn fabric(&self) -> &Fabric {
        &self.fabric
    }

    fn at_start(&self, e: PortError) -> Error {
        Error::cannot_start(format!("{}: {e}", self.name))
    }

    /// A sender on `topic`; a port that cannot be opened is [`Error::CannotStart`].
    pub fn sender<T: Message>(&self, topic: Topic<T>) -> Result<Sender<T>, Error> {
        self.fabric.sender(topic).map_err(|e| self.at_start(e))
    }

    /// A receiver on `topic`; a port that cannot be opened is [`Error::CannotStart`].
    pub fn receiver<T: Message>(&self, topic: Topic<T>) -> Result<Receiver<T>, Error> {
        self.fabric.receiver(topic).map_err(|e| self.at_start(e))
    }

    /// The frame sender on `topic` for frames of up to `max_bytes`.
    pub fn frame_sender(
        &self,
        topic: Topic<Frame>,
        max_bytes: usize,
    ) -> Result<FrameSender, Error> {
        self.fabric
            .frame_sender(topic, max_bytes)
            .map_err(|e| self.at_start(e))
    }

    /// The frame receiver on `topic`.
    pub fn frame_receiver(&self, topic: Topic<Frame>) -> Result<FrameReceiver, Error> {
        self.fabric
            .frame_receiver(topic)
            .map_err(|e| self.at_start(e))
    }

    /// The readiness signal: `READY=1` to the service manager, one line `{unit} ready` on
    /// stdout, flushed, and the same in the log.
    fn announce_ready(&mut self) {
        use std::io::Write;
        self.notifier.ready(&status_line(&self.counters));
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{} ready", self.name);
        let _ = out.flush();
        tracing::info!(service = %self.name, "ready");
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
    /// `inputs` name the listeners of the receivers this service waits on; the handler is
    /// called with [`Event::Input`] and the input's name after the listener's events were
    /// consumed (it then drains that receiver), and with [`Event::Tick`] every `tick` if one
    /// is given. Health is published every `fabric.health_interval_ms`, and dead peers are
    /// cleaned up when an input reports one. Once everything is attached, the service is
    /// ready: it sends `READY=1` to its service manager (systemd or `skyweave up`, see
    /// [`crate::notify`]), prints `{unit} ready` on stdout and logs it. While it runs, the
    /// loop itself sends `WATCHDOG=1` and a `STATUS=` line of the counters, so a loop that
    /// stops turning is noticed; SIGTERM sends `STOPPING=1`.
    pub fn run<I: Copy>(
        &mut self,
        inputs: &[(I, &Listener<ipc::Service>)],
        tick: Option<Duration>,
        mut handler: impl FnMut(Event<I>, &mut ServiceRuntime) -> Flow,
    ) -> Result<Ended, RuntimeError> {
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?;
        let mut guards = Vec::with_capacity(inputs.len());
        for (_, l) in inputs {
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
        let notify_guard = match self.notifier.interval() {
            Some(t) => Some(
                waitset
                    .attach_interval(t)
                    .map_err(|e| RuntimeError::WaitSet(format!("{e:?}")))?,
            ),
            None => None,
        };
        let peers_died = self.counters.register("peers_died");
        self.publish_health();
        self.announce_ready();

        let mut stopped = false;
        let result = loop {
            let r = waitset.wait_and_process(|id| {
                for (i, g) in guards.iter().enumerate() {
                    if id.has_event_from(g) {
                        let mut died = false;
                        let (input, listener) = inputs[i];
                        let _ = listener.try_wait(|ev| {
                            if ev.id == EventId::new(ipc_types::ports::event::PEER_DIED) {
                                died = true;
                            }
                        });
                        if died {
                            self.counters.inc(peers_died);
                            self.fabric.cleanup_dead_nodes();
                        }
                        if handler(Event::Input(input), self) == Flow::Stop {
                            stopped = true;
                            return CallbackProgression::Stop;
                        }
                    }
                }
                if let Some(g) = &tick_guard
                    && id.has_event_from(g)
                    && handler(Event::Tick, self) == Flow::Stop
                {
                    stopped = true;
                    return CallbackProgression::Stop;
                }
                if id.has_event_from(&health_guard) {
                    self.publish_health();
                }
                if let Some(g) = &notify_guard
                    && id.has_event_from(g)
                {
                    let line = status_line(&self.counters);
                    self.notifier.alive(&line);
                }
                CallbackProgression::Continue
            });
            match r {
                // Interrupted with no SIGINT or SIGTERM: the process was stopped and continued
                // (SIGSTOP/SIGCONT, a debugger), which ends epoll_wait with EINTR on Linux
                // (signal(7)). That is no request to stop: wait again.
                Ok(WaitSetRunResult::Interrupt) if !SignalHandler::termination_requested() => {
                    tracing::debug!(service = %self.name, "wait interrupted without a signal (stopped and continued)");
                }
                r => break r,
            }
        };
        match result {
            Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt) => {
                tracing::info!(service = %self.name, "signal received, shutting down");
                self.notifier.stopping();
                Ok(Ended::Signal)
            }
            Ok(_) if stopped => Ok(Ended::Stopped),
            Ok(_) => Ok(Ended::Stopped),
            Err(e) => Err(RuntimeError::WaitSet(format!("{e:?}"))),
        }
    }
}
