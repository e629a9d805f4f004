//! `skyweave-eval soak record | report`: the soak's recorder on a running fabric and its
//! report (the figures and checks are [`skyweave_eval::soak`]'s).
//!
//! The recorder joins the fabric like `skyweave probe` (a node of its own, woken by the
//! topics it reads): every drone's `drone/{d}/targets` (their trace stamps give each stage
//! from capture to the localizer), `global/tracks` (capture to the global tracker's send)
//! and the health of every `[[service]]` of the config (counters, pids, the gauges of
//! inference, preprocessing, fusion and rendering). Each window it also reads every unit's
//! `VmRSS` from `/proc/{pid}/status` and the size of this fabric's iceoryx2 files.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use ipc_types::ports::{NAMESPACE_ENV, Receiver};
use ipc_types::{DeploymentConfig, GlobalTracks, Health, Stage, Targets, monotonic_ns, topic};
use runtime::{Event, Flow, ServiceRuntime};
use skyweave_eval::soak::{
    Overall, Series, ShmUse, Spread, StageSpread, Targets as SoakTargets, Window, report, soak_png,
};

#[derive(Debug, clap::Subcommand)]
pub enum SoakCmd {
    /// Records a running fabric for DUR from its first global track: writes OUT (JSON).
    Record(RecordArgs),
    /// Prints the figures of a recorded soak and which targets hold; exits 3 when one does
    /// not.
    Report(ReportArgs),
}

#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// How long to record, in seconds from the first global track.
    #[arg(long = "for", value_name = "SECONDS", value_parser = seconds, default_value = "600")]
    duration: Duration,
    /// Length of one reporting window, seconds.
    #[arg(long, value_name = "SECONDS", value_parser = seconds, default_value = "10")]
    window: Duration,
    /// Give up when no global track came this many seconds after the start.
    #[arg(long, value_name = "SECONDS", value_parser = seconds, default_value = "120")]
    startup_timeout: Duration,
    /// Where the series goes (JSON).
    #[arg(long, default_value = "target/soak/series.json")]
    out: PathBuf,
}

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// A series written by `soak record`.
    series: PathBuf,
    /// Also draw latency and RSS against time into this PNG.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Also write the report (figures and checks) as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// A positive number of seconds (`cargo xtask soak` passes its `--for` on this way).
fn seconds(s: &str) -> Result<Duration, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|x| *x > 0.0)
        .and_then(|x| Duration::try_from_secs_f64(x).ok())
        .ok_or_else(|| format!("{s:?} is not a positive number of seconds"))
}

pub fn run(cmd: &SoakCmd) -> anyhow::Result<bool> {
    match cmd {
        SoakCmd::Record(a) => record(a).map(|()| true),
        SoakCmd::Report(a) => report_cmd(a),
    }
}

fn report_cmd(a: &ReportArgs) -> anyhow::Result<bool> {
    let text = std::fs::read_to_string(&a.series)
        .with_context(|| format!("cannot read {}", a.series.display()))?;
    let series: Series = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a soak series", a.series.display()))?;
    let targets = SoakTargets::default();
    let r = report(&series, &targets);
    print!("{}", r.text());
    if let Some(p) = &a.png {
        soak_png(&series, targets.latency_p99_ms, p)?;
        println!("figure: {}", p.display());
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(r.all_hold)
}

// ---------------------------------------------------------------------------------------
// The recorder

/// Per-drone stages, from one targets message's trace: (name, from, to).
const DRONE_STAGES: [(&str, Stage, Stage); 8] = [
    (
        "ingest: render + publish",
        Stage::Capture,
        Stage::IngestSend,
    ),
    (
        "hop ingest -> detector",
        Stage::IngestSend,
        Stage::DetectorRecv,
    ),
    (
        "detector: batch wait + preprocess + inference",
        Stage::DetectorRecv,
        Stage::DetectorInferDone,
    ),
    (
        "detector: decode + publish",
        Stage::DetectorInferDone,
        Stage::DetectorSend,
    ),
    (
        "hop detector -> tracker",
        Stage::DetectorSend,
        Stage::TrackerRecv,
    ),
    ("tracker", Stage::TrackerRecv, Stage::TrackerSend),
    (
        "hop tracker -> localizer",
        Stage::TrackerSend,
        Stage::LocalizerRecv,
    ),
    ("localizer", Stage::LocalizerRecv, Stage::LocalizerSend),
];

/// Gauges read from health: (unit, counter, stage name).
const GAUGES: [(&str, &str, &str); 4] = [
    (
        "detector",
        "infer_us",
        "gauge: detector inference (one 832 input)",
    ),
    (
        "detector",
        "preprocess_us",
        "gauge: detector preprocess (four frames)",
    ),
    (
        "global-tracker",
        "step_us",
        "gauge: global tracker fusion step",
    ),
    (
        "ingest",
        "render_us",
        "gauge: ingest render (four drones, simulation)",
    ),
];

/// Samples kept per series (a 10-minute soak at 30 Hz has 18 000 steps).
const MAX_SAMPLES: usize = 1 << 20;

#[derive(Default)]
struct Samples(Vec<f64>);

impl Samples {
    fn push(&mut self, x: f64) {
        if self.0.len() < MAX_SAMPLES {
            self.0.push(x);
        }
    }
}

/// One four-drone step being put together from its drones' targets.
#[derive(Default)]
struct StepAcc {
    drones: usize,
    infer_done: u64,
    last_detector_send: u64,
    tracker_ns: u64,
    localizer_ns: u64,
}

#[derive(Default)]
struct WindowAcc {
    started: Option<Instant>,
    global_msgs: u64,
    latency_ms: Samples,
    global_max_gap_ms: f64,
    drone_msgs: Vec<u64>,
    drone_max_gap_ms: Vec<f64>,
    outside_us: Samples,
}

struct Recorder {
    drones: Vec<u32>,
    /// When the first global track came (the measurement's start).
    t0: Option<Instant>,
    win: WindowAcc,
    windows: Vec<Window>,
    all_latency_ms: Samples,
    all_outside_us: Samples,
    stages: Vec<Samples>,
    gauges: Vec<Samples>,
    last_global_ns: Option<u64>,
    last_drone_ns: Vec<Option<u64>>,
    steps: HashMap<u64, StepAcc>,
    step_order: VecDeque<u64>,
    /// Localizer send time of each recent capture (to join the global step to its frame).
    localized: HashMap<u64, u64>,
    localized_order: VecDeque<u64>,
    health: BTreeMap<String, Health>,
    counters_first: BTreeMap<String, BTreeMap<String, u64>>,
    pids: BTreeMap<String, Vec<u32>>,
}

fn counters_of(h: &Health) -> BTreeMap<String, u64> {
    h.counters
        .iter()
        .map(|c| (c.name.as_str().to_string(), c.value))
        .collect()
}

impl Recorder {
    fn new(drones: Vec<u32>) -> Self {
        let n = drones.len();
        Recorder {
            drones,
            t0: None,
            win: WindowAcc {
                drone_msgs: vec![0; n],
                drone_max_gap_ms: vec![0.0; n],
                ..Default::default()
            },
            windows: Vec::new(),
            all_latency_ms: Samples::default(),
            all_outside_us: Samples::default(),
            stages: (0..DRONE_STAGES.len() + 1)
                .map(|_| Samples::default())
                .collect(),
            gauges: GAUGES.iter().map(|_| Samples::default()).collect(),
            last_global_ns: None,
            last_drone_ns: vec![None; n],
            steps: HashMap::new(),
            step_order: VecDeque::new(),
            localized: HashMap::new(),
            localized_order: VecDeque::new(),
            health: BTreeMap::new(),
            counters_first: BTreeMap::new(),
            pids: BTreeMap::new(),
        }
    }

    fn gauge(&self, unit: &str, name: &str) -> u64 {
        self.health
            .get(unit)
            .and_then(|h| h.counter(name))
            .unwrap_or(0)
    }

    fn on_targets(&mut self, slot: usize, m: &Targets) {
        let now = monotonic_ns();
        if self.t0.is_none() {
            return;
        }
        self.win.drone_msgs[slot] += 1;
        if let Some(last) = self.last_drone_ns[slot] {
            let gap = now.saturating_sub(last) as f64 / 1e6;
            self.win.drone_max_gap_ms[slot] = self.win.drone_max_gap_ms[slot].max(gap);
        }
        self.last_drone_ns[slot] = Some(now);
        let t = &m.trace;
        for (i, (_, from, to)) in DRONE_STAGES.iter().enumerate() {
            if let Some(ns) = t.span_ns(*from, *to) {
                self.stages[i].push(ns as f64 / 1e3);
            }
        }
        if let Some(sent) = t.get(Stage::LocalizerSend) {
            remember(
                &mut self.localized,
                &mut self.localized_order,
                m.origin.capture_ns,
                sent,
            );
        }
        // Stages outside inference, summed over the step's drones.
        let seq = m.origin.seq;
        if !self.steps.contains_key(&seq) {
            self.step_order.push_back(seq);
            while self.step_order.len() > 64 {
                if let Some(old) = self.step_order.pop_front() {
                    self.steps.remove(&old);
                }
            }
        }
        let acc = self.steps.entry(seq).or_default();
        acc.drones += 1;
        acc.infer_done = t.get(Stage::DetectorInferDone).unwrap_or(acc.infer_done);
        acc.last_detector_send = acc
            .last_detector_send
            .max(t.get(Stage::DetectorSend).unwrap_or(0));
        acc.tracker_ns += t
            .span_ns(Stage::TrackerRecv, Stage::TrackerSend)
            .unwrap_or(0);
        acc.localizer_ns += t
            .span_ns(Stage::LocalizerRecv, Stage::LocalizerSend)
            .unwrap_or(0);
        if acc.drones == self.drones.len() {
            let Some(acc) = self.steps.remove(&seq) else {
                return;
            };
            // Decoding and publishing of the four drones run one after another after the
            // one inference: the last send minus the inference's end covers them all.
            let decode = acc.last_detector_send.saturating_sub(acc.infer_done);
            let preprocess = self.gauge("detector", "preprocess_us") * 1000;
            let fuse = self.gauge("global-tracker", "step_us") * 1000;
            let us = (decode + acc.tracker_ns + acc.localizer_ns + preprocess + fuse) as f64 / 1e3;
            self.win.outside_us.push(us);
            self.all_outside_us.push(us);
        }
    }

    fn on_global(&mut self, m: &GlobalTracks) {
        let now = monotonic_ns();
        if self.t0.is_none() {
            self.t0 = Some(Instant::now());
            self.win.started = self.t0;
            self.counters_first = self
                .health
                .iter()
                .map(|(u, h)| (u.clone(), counters_of(h)))
                .collect();
            tracing::info!("first global track: recording");
        }
        self.win.global_msgs += 1;
        if let Some(last) = self.last_global_ns {
            let gap = now.saturating_sub(last) as f64 / 1e6;
            self.win.global_max_gap_ms = self.win.global_max_gap_ms.max(gap);
        }
        self.last_global_ns = Some(now);
        let t = &m.trace;
        if let Some(ns) = t.span_ns(Stage::Capture, Stage::GlobalSend) {
            let ms = ns as f64 / 1e6;
            self.win.latency_ms.push(ms);
            self.all_latency_ms.push(ms);
        }
        if let (Some(sent), Some(loc)) = (t.get(Stage::GlobalSend), self.localized.get(&m.time_ns))
        {
            let i = DRONE_STAGES.len();
            self.stages[i].push(sent.saturating_sub(*loc) as f64 / 1e3);
        }
    }

    fn on_health(&mut self, h: Health) {
        let unit = h.service.as_str().to_string();
        let pids = self.pids.entry(unit.clone()).or_default();
        if pids.last() != Some(&h.pid) {
            pids.push(h.pid);
        }
        if self.t0.is_some() {
            for (j, (u, name, _)) in GAUGES.iter().enumerate() {
                if *u == unit
                    && let Some(v) = h.counter(name)
                    && v > 0
                {
                    self.gauges[j].push(v as f64);
                }
            }
        }
        self.health.insert(unit, h);
    }

    /// Closes the window when it is due; whether the recording is over.
    fn on_tick(&mut self, window: Duration, duration: Duration, shm: &ShmScan) -> bool {
        let (Some(t0), Some(started)) = (self.t0, self.win.started) else {
            return false;
        };
        let over = t0.elapsed() >= duration;
        if started.elapsed() < window && !over {
            return false;
        }
        let n = self.drones.len();
        let acc = std::mem::replace(
            &mut self.win,
            WindowAcc {
                started: Some(Instant::now()),
                drone_msgs: vec![0; n],
                drone_max_gap_ms: vec![0.0; n],
                ..Default::default()
            },
        );
        let rss_kib = self
            .health
            .iter()
            .filter_map(|(u, h)| Some((u.clone(), rss_kib(h.pid)?)))
            .collect();
        let cpu_ms = self
            .health
            .iter()
            .filter_map(|(u, h)| Some((u.clone(), cpu_ms(h.pid)?)))
            .collect();
        let w = Window {
            t_s: t0.elapsed().as_secs_f64(),
            span_s: started.elapsed().as_secs_f64(),
            global_msgs: acc.global_msgs,
            latency_ms: Spread::of(&acc.latency_ms.0),
            global_max_gap_ms: acc.global_max_gap_ms,
            drone_msgs: acc.drone_msgs,
            drone_max_gap_ms: acc.drone_max_gap_ms,
            outside_inference_us: Spread::of(&acc.outside_us.0),
            rss_kib,
            cpu_ms,
            shm: shm.measure(),
        };
        println!(
            "soak {:>6.0} s: global {} msgs, latency p50 {:.1} ms p99 {:.1} ms, targets/drone {:?}, \
             outside inference p50 {:.2} ms, shm {:.1} MiB",
            w.t_s,
            w.global_msgs,
            w.latency_ms.p50,
            w.latency_ms.p99,
            w.drone_msgs,
            w.outside_inference_us.p50 / 1000.0,
            w.shm.allocated_bytes as f64 / 1048576.0
        );
        self.windows.push(w);
        over
    }

    fn series(self, cfg: &DeploymentConfig, config: &Path, window: Duration) -> Series {
        let mut stages: Vec<StageSpread> = DRONE_STAGES
            .iter()
            .map(|s| s.0)
            .chain(["localizer -> global tracker send (hop, step wait, fusion)"])
            .zip(&self.stages)
            .map(|(name, s)| StageSpread {
                stage: name.to_string(),
                us: Spread::of(&s.0),
            })
            .collect();
        stages.extend(GAUGES.iter().zip(&self.gauges).map(|(g, s)| StageSpread {
            stage: g.2.to_string(),
            us: Spread::of(&s.0),
        }));
        Series {
            config: config.display().to_string(),
            rate_hz: cfg.fabric.rate_hz,
            window_s: window.as_secs_f64(),
            drones: self.drones,
            windows: self.windows,
            overall: Overall {
                latency_ms: Spread::of(&self.all_latency_ms.0),
                outside_inference_us: Spread::of(&self.all_outside_us.0),
                stages,
            },
            counters_first: self.counters_first,
            counters_last: self
                .health
                .iter()
                .map(|(u, h)| (u.clone(), counters_of(h)))
                .collect(),
            pids: self.pids,
        }
    }
}

/// Keeps `key -> value` among the last 256 remembered.
fn remember(map: &mut HashMap<u64, u64>, order: &mut VecDeque<u64>, key: u64, value: u64) {
    if map.insert(key, value).is_none() {
        order.push_back(key);
        while order.len() > 256 {
            if let Some(old) = order.pop_front() {
                map.remove(&old);
            }
        }
    }
}

/// CPU time `pid` used (user + system), ms; `None` when the process is gone.
fn cpu_ms(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // SAFETY: sysconf only reads a constant of the system.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    parse_cpu_ticks(&text)
        .map(|t| t * 1000 / u64::try_from(hz).ok().filter(|h| *h > 0).unwrap_or(100))
}

/// utime + stime (fields 14 and 15) of a `/proc/{pid}/stat` line, in clock ticks. The
/// command name (field 2) may hold spaces and parentheses: fields are counted after its
/// last `)`.
fn parse_cpu_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut f = rest.split_whitespace().skip(11);
    let utime: u64 = f.next()?.parse().ok()?;
    let stime: u64 = f.next()?.parse().ok()?;
    Some(utime + stime)
}

/// `VmRSS` of `pid` in KiB; `None` when the process is gone or the line is missing.
fn rss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    parse_vm_rss(&text)
}

fn parse_vm_rss(status: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// This fabric's iceoryx2 files: in `/dev/shm` (segments) and under iceoryx2's root
/// folder (node and service records), by the file-name prefix `ipc_types::ports` gives the
/// fabric (`sw{namespace}_` with `SKYWEAVE_NAMESPACE`, else iceoryx2's `iox2_`).
struct ShmScan {
    prefix: String,
    dirs: Vec<PathBuf>,
}

impl ShmScan {
    fn from_env() -> Self {
        ShmScan {
            prefix: fabric_prefix(std::env::var(NAMESPACE_ENV).ok().as_deref()),
            dirs: vec!["/dev/shm".into(), "/tmp/iceoryx2".into()],
        }
    }

    fn measure(&self) -> ShmUse {
        let mut u = ShmUse::default();
        for d in &self.dirs {
            scan(d, &self.prefix, &mut u, 0);
        }
        u
    }
}

/// The file-name prefix of a fabric's iceoryx2 files, as `ipc_types::ports::iceoryx_config`
/// makes it.
fn fabric_prefix(namespace: Option<&str>) -> String {
    let clean: String = namespace
        .unwrap_or("")
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(24)
        .collect();
    if clean.is_empty() {
        "iox2_".into()
    } else {
        format!("sw{clean}_")
    }
}

fn scan(dir: &Path, prefix: &str, u: &mut ShmUse, depth: u32) {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let Ok(meta) = e.metadata() else { continue };
        if meta.is_dir() {
            if depth < 3 {
                scan(&e.path(), prefix, u, depth + 1);
            }
        } else if e.file_name().to_string_lossy().starts_with(prefix) {
            u.files += 1;
            u.apparent_bytes += meta.len();
            u.allocated_bytes += meta.blocks() * 512;
        }
    }
}

fn record(a: &RecordArgs) -> anyhow::Result<()> {
    let cfg = DeploymentConfig::load(&a.config)?;
    let drones: Vec<u32> = cfg.drones.iter().map(|d| d.id).collect();
    let units: Vec<String> = cfg.services.iter().map(|s| s.name.clone()).collect();
    if units.is_empty() {
        bail!("{}: no [[service]] to record", a.config.display());
    }
    let mut rt = ServiceRuntime::new(&format!("soak-recorder-{}", std::process::id()), &cfg)?;
    let targets = drones
        .iter()
        .map(|&d| rt.fabric().receiver(topic::targets(d)))
        .collect::<Result<Vec<_>, _>>()?;
    let global = rt.fabric().receiver(topic::global_tracks())?;
    let health: Vec<Receiver<Health>> = units
        .iter()
        .map(|u| rt.fabric().health_receiver(u))
        .collect::<Result<_, _>>()?;
    // Inputs: the drones' targets by slot, then the global tracks.
    let mut inputs: Vec<(usize, _)> = targets.iter().map(|r| r.listener()).enumerate().collect();
    inputs.push((drones.len(), global.listener()));

    let shm = ShmScan::from_env();
    let mut rec = Recorder::new(drones.clone());
    let started = Instant::now();
    let mut failure = None;
    rt.run(&inputs, Some(Duration::from_millis(250)), |event, _rt| {
        match event {
            Event::Input(i) if i < drones.len() => {
                while let Ok(Some(s)) = targets[i].receive() {
                    rec.on_targets(i, s.payload());
                }
            }
            Event::Input(_) => {
                while let Ok(Some(s)) = global.receive() {
                    rec.on_global(s.payload());
                }
            }
            Event::Tick => {
                for r in &health {
                    while let Ok(Some(s)) = r.receive() {
                        rec.on_health(*s.payload());
                    }
                }
                if rec.t0.is_none() && started.elapsed() >= a.startup_timeout {
                    failure = Some(format!(
                        "no global track within {:?} of the start: is the fabric of {} up \
                         (same {NAMESPACE_ENV})?",
                        a.startup_timeout,
                        a.config.display()
                    ));
                    return Flow::Stop;
                }
                if rec.on_tick(a.window, a.duration, &shm) {
                    return Flow::Stop;
                }
            }
        }
        Flow::Continue
    })?;
    if let Some(f) = failure {
        bail!(f);
    }
    let series = rec.series(&cfg, &a.config, a.window);
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&series)?)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    println!("series: {}", a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vm_rss_is_read_from_proc_status() {
        let status = "Name:\tx\nVmPeak:\t  9000 kB\nVmRSS:\t  1234 kB\nThreads:\t3\n";
        assert_eq!(parse_vm_rss(status), Some(1234));
        assert_eq!(parse_vm_rss("Name:\tx\n"), None);
        // This process has a resident set.
        assert!(rss_kib(std::process::id()).is_some_and(|k| k > 0));
    }

    #[test]
    fn cpu_ticks_from_proc_stat() {
        // state is field 3; utime 14 = 150, stime 15 = 25; a name with a space and a ')'
        let stat = "42 (a b) c) S 1 42 42 0 -1 4194560 100 0 0 0 150 25 0 0 20 0 1 0 5 1000 10";
        assert_eq!(parse_cpu_ticks(stat), Some(175));
        assert_eq!(parse_cpu_ticks("42 (x) S 1 2"), None);
        assert_eq!(parse_cpu_ticks("no parenthesis"), None);
        assert!(cpu_ms(std::process::id()).is_some());
    }

    #[test]
    fn the_prefix_follows_the_namespace_as_the_fabric_does() {
        assert_eq!(fabric_prefix(None), "iox2_");
        assert_eq!(fabric_prefix(Some("")), "iox2_");
        assert_eq!(fabric_prefix(Some("soak-12")), "swsoak12_");
    }

    #[test]
    fn shared_memory_counts_only_the_fabrics_files() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("swsoak1_a"), vec![1u8; 8192]).unwrap();
        std::fs::create_dir(dir.path().join("nodes")).unwrap();
        std::fs::write(dir.path().join("nodes/swsoak1_b"), b"x").unwrap();
        std::fs::write(dir.path().join("swother_c"), vec![1u8; 4096]).unwrap();
        let s = ShmScan {
            prefix: "swsoak1_".into(),
            dirs: vec![dir.path().to_owned()],
        };
        let u = s.measure();
        assert_eq!((u.files, u.apparent_bytes), (2, 8193));
        assert!(u.allocated_bytes >= 8192);
    }

    fn targets_msg(drone: u32, seq: u64, base: u64) -> Targets {
        let mut m = Targets::default();
        m.origin.drone = drone;
        m.origin.seq = seq;
        m.origin.capture_ns = base;
        let t = &mut m.trace;
        for (i, s) in [
            Stage::Capture,
            Stage::IngestSend,
            Stage::DetectorRecv,
            Stage::DetectorInferDone,
        ]
        .into_iter()
        .enumerate()
        {
            t.stamp(s, base + i as u64 * 1_000_000);
        }
        // Decoded and sent one after another: drone d at +0.1 ms * (d + 1).
        t.stamp(
            Stage::DetectorSend,
            base + 3_000_000 + 100_000 * (drone as u64 + 1),
        );
        t.stamp(Stage::TrackerRecv, base + 4_000_000);
        t.stamp(Stage::TrackerSend, base + 4_200_000);
        t.stamp(Stage::LocalizerRecv, base + 4_300_000);
        t.stamp(Stage::LocalizerSend, base + 4_350_000);
        m
    }

    #[test]
    fn a_four_drone_step_sums_its_stages_outside_inference() {
        let mut r = Recorder::new(vec![0, 1, 2, 3]);
        let mut g = GlobalTracks {
            time_ns: 10_000_000,
            ..Default::default()
        };
        g.trace.stamp(Stage::Capture, 10_000_000);
        g.trace.stamp(Stage::GlobalSend, 10_000_000 + 20_000_000);
        r.on_global(&g);
        for d in 0..4 {
            r.on_targets(d as usize, &targets_msg(d, 7, 10_000_000));
        }
        // decode 0.4 ms (last send) + 4 x tracker 0.2 + 4 x localizer 0.05 = 1.4 ms; no
        // gauges heard yet.
        assert_eq!(r.all_outside_us.0.len(), 1);
        assert!(
            (r.all_outside_us.0[0] - 1400.0).abs() < 1e-6,
            "{:?}",
            r.all_outside_us.0
        );
        assert_eq!(r.all_latency_ms.0, vec![20.0]);
        assert_eq!(r.win.drone_msgs, vec![1, 1, 1, 1]);
        // The tracker's 0.2 ms, four times.
        assert_eq!(r.stages[5].0, vec![200.0; 4]);
        // A step with three drones is not counted.
        for d in 0..3 {
            r.on_targets(d as usize, &targets_msg(d, 8, 20_000_000));
        }
        assert_eq!(r.all_outside_us.0.len(), 1);
    }
}
