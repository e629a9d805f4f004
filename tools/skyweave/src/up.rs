//! `skyweave up CONFIG`: a development supervisor. Starts every `[[service]]` of the config as
//! a child process, prefixes its log lines, restarts it by the policy a systemd unit would
//! have, and ends all cleanly on Ctrl-C/SIGTERM (or after `--for`).
//!
//! Like systemd with `Type=notify` and `WatchdogSec=`, it hands each child a notify socket
//! (`NOTIFY_SOCKET`, `WATCHDOG_USEC`): the child is ready when it sends `READY=1`, and one
//! that sends no `WATCHDOG=1` for `watchdog_sec` after that is killed and restarted.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ipc_types::config::ServiceConfig;
use ipc_types::ports::{Fabric, Receiver};
use ipc_types::{DeploymentConfig, Health};
use skyweave_cli::notify::{Notice, NotifySocket};
use skyweave_cli::policy::{Decision, Exit, RestartState};

/// How long children get to end after SIGTERM before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(5);

enum UnitState {
    Running { child: Child, started: Instant },
    Waiting { until: Instant },
    Done,
    Failed,
}

struct Unit {
    cfg: ServiceConfig,
    program: PathBuf,
    args: Vec<String>,
    restart: RestartState,
    state: UnitState,
    last_exit: Option<Exit>,
    starts: u32,
    health: Option<Receiver<Health>>,
    last_health: Option<Health>,
    live: Liveness,
}

/// What a unit's child said on its notify socket, and the watchdog over it.
struct Liveness {
    notify: Option<NotifySocket>,
    watchdog: Option<Duration>,
    /// When the running child said `READY=1`, and when it last said `WATCHDOG=1`.
    ready_at: Option<Instant>,
    last_ping: Instant,
    /// Start-to-ready time of each start that got ready.
    ready_after: Vec<Duration>,
    watchdog_kills: u32,
    status: Option<String>,
}

impl Liveness {
    fn new(notify: Option<NotifySocket>, watchdog_sec: f64) -> Self {
        Self {
            notify,
            watchdog: (watchdog_sec > 0.0).then(|| Duration::from_secs_f64(watchdog_sec)),
            ready_at: None,
            last_ping: Instant::now(),
            ready_after: Vec::new(),
            watchdog_kills: 0,
            status: None,
        }
    }

    /// A new child starts: not ready yet, and what a killed one left unread is dropped.
    fn restarted(&mut self) {
        self.ready_at = None;
        if let Some(n) = &self.notify {
            n.drain();
        }
    }

    /// Reads what the running child (started at `started`) said: readiness, logged with its
    /// start-to-ready time; watchdog pings; its status line.
    fn observe(&mut self, name: &str, started: Instant, now: Instant) {
        let notices = self
            .notify
            .as_ref()
            .map(NotifySocket::drain)
            .unwrap_or_default();
        for n in notices {
            match n {
                Notice::Ready if self.ready_at.is_none() => {
                    self.ready_at = Some(now);
                    self.last_ping = now;
                    let after = now.duration_since(started);
                    self.ready_after.push(after);
                    tracing::info!(unit = %name, "ready after {:.0} ms", after.as_secs_f64() * 1e3);
                }
                Notice::Ready => {}
                Notice::Watchdog => self.last_ping = now,
                Notice::Stopping => tracing::debug!(unit = %name, "stopping"),
                Notice::Status(s) => self.status = Some(s),
            }
        }
    }

    /// How long a ready child has been silent, when that is over its watchdog.
    fn overdue(&self, now: Instant) -> Option<(Duration, Duration)> {
        let w = self.watchdog?;
        self.ready_at?;
        let silent = now.duration_since(self.last_ping);
        (silent > w).then_some((silent, w))
    }
}

/// A unit's program: a path as given, else beside this binary, else on PATH.
fn resolve_program(program: &str) -> PathBuf {
    if program.contains('/') {
        return PathBuf::from(program);
    }
    if let Ok(exe) = std::env::current_exe()
        && let Some(dir) = exe.parent()
    {
        let beside = dir.join(program);
        if beside.is_file() {
            return beside;
        }
    }
    PathBuf::from(program)
}

fn exit_of(status: std::process::ExitStatus) -> Exit {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => Exit::Code(c),
        (None, Some(s)) => Exit::Signal(s),
        (None, None) => Exit::Code(-1),
    }
}

fn spawn(unit: &Unit, config_path: &Path) -> Result<Child> {
    let mut cmd = Command::new(&unit.program);
    cmd.args(&unit.args)
        .env("SKYWEAVE_UNIT", &unit.cfg.name)
        .env("SKYWEAVE_CONFIG", config_path)
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("WATCHDOG_PID");
    let nice = unit.cfg.nice;
    if nice != 0 {
        use std::os::unix::process::CommandExt;
        // SAFETY: setpriority is async-signal-safe; the closure touches nothing else.
        unsafe {
            cmd.pre_exec(move || {
                if libc::setpriority(libc::PRIO_PROCESS, 0, nice) == 0 {
                    Ok(())
                } else {
                    Err(std::io::Error::last_os_error())
                }
            });
        }
    }
    if let Some(n) = &unit.live.notify {
        cmd.env("NOTIFY_SOCKET", n.path());
        if let Some(w) = unit.live.watchdog {
            cmd.env("WATCHDOG_USEC", w.as_micros().to_string());
        }
    }
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| {
            format!(
                "cannot start {} ({}{})",
                unit.cfg.name,
                unit.program.display(),
                if nice != 0 {
                    format!(", nice {nice}")
                } else {
                    String::new()
                }
            )
        })?;
    for (stream, is_err) in [
        (
            child
                .stdout
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            false,
        ),
        (
            child
                .stderr
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            true,
        ),
    ] {
        if let Some(s) = stream {
            let name = unit.cfg.name.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(s).lines().map_while(|l| l.ok()) {
                    if is_err {
                        eprintln!("[{name}] {line}");
                    } else {
                        println!("[{name}] {line}");
                    }
                }
            });
        }
    }
    Ok(child)
}

/// What `--summary` writes.
#[derive(serde::Serialize)]
struct Summary {
    config: String,
    ran_s: f64,
    services: Vec<ServiceSummary>,
}

#[derive(serde::Serialize)]
struct ServiceSummary {
    name: String,
    starts: u32,
    restarts: u32,
    state: &'static str,
    last_exit: Option<String>,
    /// Start-to-`READY=1` of each start, ms.
    ready_ms: Vec<f64>,
    watchdog_kills: u32,
    /// The last `STATUS=` line it sent.
    status: Option<String>,
    counters: BTreeMap<String, u64>,
}

/// `skyweave up`'s arguments.
#[derive(Debug, clap::Args)]
pub struct UpArgs {
    #[arg(value_name = "CONFIG")]
    pub config_path: PathBuf,
    /// Stop after this long (e.g. 30s); default: until Ctrl-C.
    #[arg(long = "for", value_parser = skyweave_cli::parse_duration)]
    pub duration: Option<Duration>,
    /// Write a JSON summary (restarts, exit states, last health counters) here.
    #[arg(long)]
    pub summary: Option<PathBuf>,
}

/// Supervises the services of `cfg`, the config loaded from `args.config_path`.
pub fn run(args: UpArgs, cfg: &DeploymentConfig) -> Result<i32> {
    if cfg.services.is_empty() {
        anyhow::bail!("{}: no [[service]] to start", args.config_path.display());
    }
    let fabric = Fabric::new(&format!("skyweave-up-{}", std::process::id()), &cfg.fabric)?;
    let config_str = args.config_path.display().to_string();
    let notify_dir = NotifyDir::create()?;
    let mut units: Vec<Unit> = cfg
        .services
        .iter()
        .map(|s| Unit {
            program: resolve_program(&s.program),
            args: s
                .args
                .iter()
                .map(|a| a.replace("{config}", &config_str))
                .collect(),
            restart: RestartState::new(s),
            state: UnitState::Waiting {
                until: Instant::now(),
            },
            last_exit: None,
            starts: 0,
            health: fabric.health_receiver(&s.name).ok(),
            last_health: None,
            live: Liveness::new(notify_dir.socket(&s.name), s.watchdog_sec),
            cfg: s.clone(),
        })
        .collect();

    let started = Instant::now();
    let mut stop_reason = "duration elapsed";
    loop {
        if fabric.node().wait(Duration::from_millis(50)).is_err() {
            stop_reason = "signal";
            break;
        }
        if args.duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        let now = Instant::now();
        for u in units.iter_mut() {
            if let Some(r) = &u.health {
                while let Ok(Some(s)) = r.receive() {
                    u.last_health = Some(*s.payload());
                }
            }
            match &mut u.state {
                UnitState::Waiting { until } if now >= *until => {
                    u.live.restarted();
                    match spawn(u, &args.config_path) {
                        Ok(child) => {
                            u.restart.started(now);
                            u.starts += 1;
                            tracing::info!(unit = %u.cfg.name, pid = child.id(), "started");
                            u.state = UnitState::Running {
                                child,
                                started: now,
                            };
                        }
                        Err(e) => {
                            tracing::error!("{e:#}");
                            u.state = UnitState::Failed;
                        }
                    }
                }
                UnitState::Running { child, started } => {
                    u.live.observe(&u.cfg.name, *started, now);
                    if let Some((silent, w)) = u.live.overdue(now) {
                        tracing::error!(
                            unit = %u.cfg.name,
                            "watchdog: no WATCHDOG=1 for {:.1} s (watchdog_sec {:.1}); killing it",
                            silent.as_secs_f64(),
                            w.as_secs_f64()
                        );
                        let _ = child.kill();
                        u.live.watchdog_kills += 1;
                        u.live.ready_at = None;
                    }
                    if let Ok(Some(status)) = child.try_wait() {
                        let exit = exit_of(status);
                        u.last_exit = Some(exit);
                        match u.restart.ended(exit, *started, now) {
                            Decision::RestartAfter(d) => {
                                tracing::warn!(unit = %u.cfg.name, ?exit, "ended; restarting in {d:?}");
                                u.state = UnitState::Waiting { until: now + d };
                            }
                            Decision::Done => {
                                tracing::info!(unit = %u.cfg.name, ?exit, "ended");
                                u.state = UnitState::Done;
                            }
                            Decision::StartLimitHit => {
                                tracing::error!(unit = %u.cfg.name, ?exit, "start limit hit; not restarting");
                                u.state = UnitState::Failed;
                            }
                        }
                        // A dead child may leave shared memory behind; reclaim it now.
                        fabric.cleanup_dead_nodes();
                    }
                }
                _ => {}
            }
        }
        if units
            .iter()
            .all(|u| matches!(u.state, UnitState::Done | UnitState::Failed))
        {
            stop_reason = "all services ended";
            break;
        }
    }
    tracing::info!("stopping ({stop_reason})");
    // What the children said since the last turn of the loop (a READY=1 just sent).
    let now = Instant::now();
    for u in units.iter_mut() {
        if let UnitState::Running { started, .. } = &u.state {
            u.live.observe(&u.cfg.name, *started, now);
        }
    }
    stop_all(&mut units);
    for u in units.iter_mut() {
        if let Some(r) = &u.health {
            while let Ok(Some(s)) = r.receive() {
                u.last_health = Some(*s.payload());
            }
        }
    }
    let failed = units.iter().any(|u| matches!(u.state, UnitState::Failed));
    if let Some(path) = &args.summary {
        write_summary(path, &config_str, started.elapsed(), &units)?;
    }
    Ok(if failed { 1 } else { 0 })
}

fn stop_all(units: &mut [Unit]) {
    for u in units.iter_mut() {
        if let UnitState::Running { child, .. } = &u.state {
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        }
    }
    let deadline = Instant::now() + STOP_GRACE;
    for u in units.iter_mut() {
        if let UnitState::Running { child, .. } = &mut u.state {
            let status = loop {
                match child.try_wait() {
                    Ok(Some(s)) => break Some(s),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    _ => {
                        tracing::warn!(unit = %u.cfg.name, "did not end after SIGTERM; killing");
                        let _ = child.kill();
                        break child.wait().ok();
                    }
                }
            };
            if let Some(s) = status {
                let exit = exit_of(s);
                u.last_exit = Some(exit);
                tracing::info!(unit = %u.cfg.name, ?exit, "stopped");
            }
            u.state = UnitState::Done;
        }
    }
}

fn write_summary(path: &Path, config: &str, ran: Duration, units: &[Unit]) -> Result<()> {
    let summary = Summary {
        config: config.to_string(),
        ran_s: ran.as_secs_f64(),
        services: units
            .iter()
            .map(|u| ServiceSummary {
                name: u.cfg.name.clone(),
                starts: u.starts,
                restarts: u.restart.restarts,
                state: match u.state {
                    UnitState::Failed => "failed",
                    _ => "stopped",
                },
                last_exit: u.last_exit.map(|e| format!("{e:?}")),
                ready_ms: u
                    .live
                    .ready_after
                    .iter()
                    .map(|d| d.as_secs_f64() * 1e3)
                    .collect(),
                watchdog_kills: u.live.watchdog_kills,
                status: u.live.status.clone(),
                counters: u
                    .last_health
                    .map(|h| {
                        h.counters
                            .iter()
                            .map(|c| (c.name.as_str().to_string(), c.value))
                            .collect()
                    })
                    .unwrap_or_default(),
            })
            .collect(),
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The folder of the children's notify sockets, removed at the end.
struct NotifyDir(PathBuf);

impl NotifyDir {
    fn create() -> Result<Self> {
        use std::os::unix::fs::DirBuilderExt;
        let dir = std::env::temp_dir().join(format!("skyweave-up-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(Self(dir))
    }

    /// A socket for unit `name`; `None` (the unit runs without readiness and watchdog, said
    /// in the log) when it cannot be bound.
    fn socket(&self, name: &str) -> Option<NotifySocket> {
        match NotifySocket::bind(&self.0, name) {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::warn!(unit = %name, "no notify socket in {}: {e}; no watchdog", self.0.display());
                None
            }
        }
    }
}

impl Drop for NotifyDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
