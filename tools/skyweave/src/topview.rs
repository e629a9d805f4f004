//! `skyweave top`'s pure part: what it knows of every unit from the fabric (health messages
//! and data topics) and from /proc, and the rows it shows. No IPC and no terminal here.
//!
//! - state: `up` while heartbeats come, `late` when none came for three health intervals,
//!   `gone` when its pid is no longer a process;
//! - restarts: a new pid or `started_ns` in a unit's health (so it works under `skyweave up`
//!   and systemd alike);
//! - input and output rates: messages per second on the unit's input and output topics
//!   (frames from the health counters `frames_sent` and `frames_in`: top takes no frame
//!   subscriber slot);
//! - stage latency: the unit's own receive .. send stamps of the messages it published;
//! - drops: the unit's health counters that count losses, added up;
//! - CPU % and RSS: /proc/{pid}/stat and /proc/{pid}/status of the pid its health gives.

use std::collections::{BTreeMap, HashMap, VecDeque};

use ipc_types::{Stage, TopicId, Trace};

use crate::profiling::unit_kind;
use crate::stats::percentile;

/// Latency samples kept per unit (the newest).
const SAMPLES: usize = 512;

/// Health counter names that count something lost or refused.
const DROP_WORDS: [&str; 8] = [
    "stale", "gap", "dropped", "timeout", "invalid", "skipped", "failed", "overflow",
];
/// Counters with such a word that count no loss: the global tracker's targets of tentative
/// tracks, left out by design (`confirmed_only`).
const NOT_DROPS: [&str; 1] = ["targets_skipped"];

/// Whether a counter counts losses (its name has one of [`DROP_WORDS`]).
pub fn is_drop_counter(name: &str) -> bool {
    DROP_WORDS.iter().any(|w| name.contains(w)) && !NOT_DROPS.contains(&name)
}

/// Where a unit's figures come from: its input and output topics, its own stage.
#[derive(Debug, Clone, PartialEq)]
pub struct Role {
    pub inputs: Vec<TopicId>,
    pub outputs: Vec<TopicId>,
    /// Its receive and send stamps (for ingest: capture .. ingest.send).
    pub stage: Option<(Stage, Stage)>,
    /// A health counter standing for a frame topic the view does not subscribe to.
    pub in_counter: Option<&'static str>,
    pub out_counter: Option<&'static str>,
}

/// The role of unit `unit` in a fabric of `drones`.
pub fn role(unit: &str, drones: &[u32]) -> Role {
    let drone: Option<u32> = unit.rsplit_once('-').and_then(|(_, d)| d.parse().ok());
    let each = |f: fn(u32) -> TopicId| drones.iter().map(|&d| f(d)).collect::<Vec<_>>();
    let none = Role {
        inputs: vec![],
        outputs: vec![],
        stage: None,
        in_counter: None,
        out_counter: None,
    };
    match (unit_kind(unit), drone) {
        ("ingest", _) => Role {
            inputs: each(TopicId::Command),
            stage: Some((Stage::Capture, Stage::IngestSend)),
            out_counter: Some("frames_sent"),
            ..none
        },
        ("detector", _) => Role {
            outputs: each(TopicId::Detections),
            stage: Some((Stage::DetectorRecv, Stage::DetectorSend)),
            in_counter: Some("frames_in"),
            ..none
        },
        ("tracker", Some(d)) => Role {
            inputs: vec![TopicId::Detections(d)],
            outputs: vec![TopicId::Tracks(d)],
            stage: Some((Stage::TrackerRecv, Stage::TrackerSend)),
            ..none
        },
        ("localizer", Some(d)) => Role {
            inputs: vec![TopicId::Tracks(d)],
            outputs: vec![TopicId::Targets(d)],
            stage: Some((Stage::LocalizerRecv, Stage::LocalizerSend)),
            ..none
        },
        ("guidance", Some(d)) => Role {
            inputs: vec![TopicId::Tracks(d)],
            outputs: vec![TopicId::Command(d)],
            stage: Some((Stage::GuidanceRecv, Stage::GuidanceSend)),
            ..none
        },
        ("global-tracker", _) => Role {
            inputs: each(TopicId::Targets),
            outputs: vec![TopicId::GlobalTracks],
            stage: Some((Stage::GlobalRecv, Stage::GlobalSend)),
            ..none
        },
        ("mavlink", Some(d)) => Role {
            inputs: vec![TopicId::Command(d)],
            out_counter: Some("setpoints_sent"),
            ..none
        },
        _ => none,
    }
}

/// Which unit's stage a message of `topic` closes (the publisher's).
fn publisher(topic: &TopicId) -> Option<String> {
    match topic {
        TopicId::Detections(_) => Some("detector".into()),
        TopicId::Tracks(d) => Some(format!("tracker-{d}")),
        TopicId::Targets(d) => Some(format!("localizer-{d}")),
        TopicId::Command(d) => Some(format!("guidance-{d}")),
        TopicId::GlobalTracks => Some("global-tracker".into()),
        _ => None,
    }
}

/// One unit's state as top keeps it.
#[derive(Debug, Clone, Default)]
struct Unit {
    pid: u32,
    started_ns: u64,
    restarts: u64,
    last_heartbeat_ns: u64,
    counters: BTreeMap<String, u64>,
    /// Counter values at the last refresh (for the counter rates).
    counters_then: BTreeMap<String, u64>,
    latency_ms: VecDeque<f64>,
    /// /proc CPU ticks at the last refresh.
    ticks_then: Option<(u32, u64)>,
    row: Row,
}

/// One line of the view.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Row {
    pub unit: String,
    pub state: &'static str,
    pub pid: u32,
    pub restarts: u64,
    pub in_per_s: Option<f64>,
    pub out_per_s: Option<f64>,
    pub p50_ms: Option<f64>,
    pub p99_ms: Option<f64>,
    pub drops: u64,
    pub cpu_percent: Option<f64>,
    pub rss_kib: Option<u64>,
}

/// What a process's /proc files say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcStat {
    /// utime + stime, clock ticks.
    pub ticks: u64,
    pub rss_kib: Option<u64>,
}

/// utime + stime of a /proc/{pid}/stat line (fields 14 and 15; the command name in
/// parentheses may hold spaces, so fields are counted after its closing one).
pub fn parse_stat_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // rest starts at field 3 (state): utime is field 14, stime 15.
    let utime: u64 = f.get(11)?.parse().ok()?;
    let stime: u64 = f.get(12)?.parse().ok()?;
    Some(utime + stime)
}

/// VmRSS of a /proc/{pid}/status text, KiB.
pub fn parse_status_rss_kib(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// Reads /proc for `pid`; `None` when it is no process (any more).
pub fn read_proc(pid: u32) -> Option<ProcStat> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let ticks = parse_stat_ticks(&stat)?;
    let rss_kib = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| parse_status_rss_kib(&s));
    Some(ProcStat { ticks, rss_kib })
}

/// Everything top shows.
#[derive(Debug, Default)]
pub struct TopView {
    drones: Vec<u32>,
    health_interval_ns: u64,
    units: BTreeMap<String, Unit>,
    messages: HashMap<TopicId, u64>,
    messages_then: HashMap<TopicId, u64>,
    last_refresh_ns: Option<u64>,
    /// The global tracker's live count and its tracks, from the newest global/tracks.
    pub live_count: Option<(u32, usize)>,
    /// Units that are left out of the view (top's own).
    pub hide: Vec<String>,
}

impl TopView {
    pub fn new(drones: Vec<u32>, health_interval_ns: u64) -> Self {
        Self {
            drones,
            health_interval_ns,
            ..Default::default()
        }
    }

    /// A heartbeat of `unit` received at `now_ns`.
    pub fn on_health<'a>(
        &mut self,
        unit: &str,
        pid: u32,
        started_ns: u64,
        counters: impl Iterator<Item = (&'a str, u64)>,
        now_ns: u64,
    ) {
        let u = self.units.entry(unit.to_string()).or_default();
        if u.pid != 0 && (u.pid != pid || u.started_ns != started_ns) {
            u.restarts += 1;
            u.counters_then.clear();
            u.ticks_then = None;
        }
        u.pid = pid;
        u.started_ns = started_ns;
        u.last_heartbeat_ns = now_ns;
        u.counters = counters.map(|(n, v)| (n.to_string(), v)).collect();
    }

    /// A message of `topic` with `trace` received.
    pub fn on_message(&mut self, topic: TopicId, trace: &Trace) {
        *self.messages.entry(topic).or_default() += 1;
        let Some(unit) = publisher(&topic) else {
            return;
        };
        let mut add = |unit: String, (a, b): (Stage, Stage)| {
            if let Some(ns) = trace.span_ns(a, b) {
                let u = self.units.entry(unit).or_default();
                if u.latency_ms.len() == SAMPLES {
                    u.latency_ms.pop_front();
                }
                u.latency_ms.push_back(ns as f64 / 1e6);
            }
        };
        if let Some(stage) = role(&unit, &self.drones).stage {
            add(unit, stage);
        }
        // Ingest's stage (capture .. ingest.send) travels on in the detections.
        if matches!(topic, TopicId::Detections(_)) {
            add("ingest".into(), (Stage::Capture, Stage::IngestSend));
        }
    }

    /// Recomputes the rows at `now_ns`; `proc` reads a pid's /proc files and `ticks_per_s`
    /// is the kernel's clock tick rate.
    pub fn refresh(
        &mut self,
        now_ns: u64,
        ticks_per_s: f64,
        proc: impl Fn(u32) -> Option<ProcStat>,
    ) {
        let dt = self
            .last_refresh_ns
            .map(|t| now_ns.saturating_sub(t) as f64 / 1e9)
            .filter(|&d| d > 0.0);
        self.last_refresh_ns = Some(now_ns);
        let msg_rate =
            |topics: &[TopicId], now: &HashMap<TopicId, u64>, then: &HashMap<TopicId, u64>| {
                let n: u64 = topics
                    .iter()
                    .map(|t| {
                        let n = now.get(t).copied().unwrap_or(0);
                        n.saturating_sub(then.get(t).copied().unwrap_or(0))
                    })
                    .sum();
                (!topics.is_empty()).then_some(n)
            };
        for (name, u) in &mut self.units {
            let r = role(name, &self.drones);
            let counter_rate = |c: Option<&'static str>| -> Option<u64> {
                let c = c?;
                let now = *u.counters.get(c)?;
                Some(now.saturating_sub(u.counters_then.get(c).copied().unwrap_or(now)))
            };
            let per_s = |n: Option<u64>| match (n, dt) {
                (Some(n), Some(dt)) => Some(n as f64 / dt),
                _ => None,
            };
            let input = msg_rate(&r.inputs, &self.messages, &self.messages_then)
                .or_else(|| counter_rate(r.in_counter));
            let output = msg_rate(&r.outputs, &self.messages, &self.messages_then)
                .or_else(|| counter_rate(r.out_counter));
            let lat: Vec<f64> = u.latency_ms.iter().copied().collect();
            let stat = (u.pid != 0).then(|| proc(u.pid)).flatten();
            let cpu = match (stat, u.ticks_then, dt) {
                (Some(s), Some((pid, then)), Some(dt)) if pid == u.pid => {
                    Some(100.0 * s.ticks.saturating_sub(then) as f64 / ticks_per_s / dt)
                }
                _ => None,
            };
            u.ticks_then = stat.map(|s| (u.pid, s.ticks));
            let late = now_ns.saturating_sub(u.last_heartbeat_ns) > 3 * self.health_interval_ns;
            let state = match (u.pid, stat, late) {
                (0, _, _) => "no health",
                (_, None, _) => "gone",
                (_, Some(_), true) => "late",
                _ => "up",
            };
            u.row = Row {
                unit: name.clone(),
                state,
                pid: u.pid,
                restarts: u.restarts,
                in_per_s: per_s(input),
                out_per_s: per_s(output),
                p50_ms: percentile(&lat, 50.0),
                p99_ms: percentile(&lat, 99.0),
                drops: u
                    .counters
                    .iter()
                    .filter(|(n, _)| is_drop_counter(n))
                    .map(|(_, v)| v)
                    .sum(),
                cpu_percent: cpu,
                rss_kib: stat.and_then(|s| s.rss_kib),
            };
            u.counters_then = u.counters.clone();
        }
        self.messages_then = self.messages.clone();
    }

    /// The rows, in pipeline order (ingest, detector, per drone, global tracker, the rest).
    pub fn rows(&self) -> Vec<&Row> {
        let rank = |n: &str| match unit_kind(n) {
            "ingest" => 0,
            "detector" => 1,
            "tracker" => 2,
            "localizer" => 3,
            "guidance" => 4,
            "global-tracker" => 5,
            "mavlink" => 6,
            _ => 7,
        };
        let mut rows: Vec<&Row> = self
            .units
            .iter()
            .filter(|(n, u)| !self.hide.contains(n) && u.pid != 0)
            .map(|(_, u)| &u.row)
            .collect();
        rows.sort_by(|a, b| (rank(&a.unit), &a.unit).cmp(&(rank(&b.unit), &b.unit)));
        rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proc_files_are_read_after_the_command_name() {
        let stat = "4242 (skyweave (top) x) S 1 2 3 4 5 6 7 8 9 10 150 25 0 0 20 0 1 0 99";
        assert_eq!(parse_stat_ticks(stat), Some(175));
        let status = "Name:\tskyweave\nVmPeak:\t  9000 kB\nVmRSS:\t    5120 kB\n";
        assert_eq!(parse_status_rss_kib(status), Some(5120));
        assert_eq!(parse_stat_ticks("garbage"), None);
        let me = read_proc(std::process::id()).expect("this process");
        assert!(me.rss_kib.unwrap_or(0) > 0);
        assert!(read_proc(u32::MAX).is_none());
    }

    #[test]
    fn rates_latency_restarts_and_cpu_come_from_the_fabric_and_proc() {
        let mut v = TopView::new(vec![0], 500_000_000);
        let s = 1_000_000_000u64;
        v.on_health("tracker-0", 10, 1, [("messages_gap", 2)].into_iter(), s);
        v.refresh(s, 100.0, |_| {
            Some(ProcStat {
                ticks: 1000,
                rss_kib: Some(2048),
            })
        });
        let mut t = Trace::default();
        t.stamp(Stage::TrackerRecv, 5_000_000);
        t.stamp(Stage::TrackerSend, 7_000_000);
        for _ in 0..30 {
            v.on_message(TopicId::Detections(0), &Trace::default());
        }
        for _ in 0..20 {
            v.on_message(TopicId::Tracks(0), &t);
        }
        v.on_health("tracker-0", 10, 1, [("messages_gap", 3)].into_iter(), 2 * s);
        // One second later the process used 50 more ticks at 100 ticks/s: half a core.
        v.refresh(2 * s, 100.0, |_| {
            Some(ProcStat {
                ticks: 1050,
                rss_kib: Some(2048),
            })
        });
        let rows = v.rows();
        let r = rows.first().expect("a row");
        assert_eq!(r.unit, "tracker-0");
        assert_eq!(r.state, "up");
        assert_eq!(r.in_per_s, Some(30.0));
        assert_eq!(r.out_per_s, Some(20.0));
        assert_eq!(r.p50_ms, Some(2.0));
        assert_eq!(r.drops, 3);
        assert_eq!(r.cpu_percent, Some(50.0));
        assert_eq!(r.rss_kib, Some(2048));
        assert_eq!(r.restarts, 0);
        // A new pid in its health: restarted once; silent and its pid gone: gone.
        v.on_health("tracker-0", 11, 5, std::iter::empty(), 3 * s);
        v.refresh(5 * s, 100.0, |_| None);
        let r = v.rows()[0].clone();
        assert_eq!((r.restarts, r.pid, r.state), (1, 11, "gone"));
        v.refresh(6 * s, 100.0, |_| {
            Some(ProcStat {
                ticks: 1,
                rss_kib: None,
            })
        });
        assert_eq!(v.rows()[0].state, "late");
    }

    #[test]
    fn every_unit_of_the_default_deployment_has_its_topics() {
        let drones = [0, 1, 2, 3];
        assert_eq!(role("tracker-2", &drones).outputs, vec![TopicId::Tracks(2)]);
        assert_eq!(role("global-tracker", &drones).inputs.len(), 4);
        assert_eq!(role("ingest", &drones).out_counter, Some("frames_sent"));
        assert_eq!(role("console", &drones).stage, None);
        assert!(is_drop_counter("frames_stale") && !is_drop_counter("frames_in"));
        assert!(is_drop_counter("frames_skipped") && !is_drop_counter("targets_skipped"));
    }
}
