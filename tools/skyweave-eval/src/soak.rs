//! The soak's figures without IPC: the time series a recorder writes (one [`Window`] per
//! reporting window, the whole run's percentiles in [`Overall`]), the targets it is checked
//! against ([`Targets`], [`report`]) and its figure (latency and RSS against time).
//!
//! `skyweave-eval soak record` fills a [`Series`] from a running fabric; `skyweave-eval soak
//! report` reads it back and prints which targets hold; `cargo xtask soak` runs both around
//! `skyweave up`.

use std::collections::BTreeMap;
use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::plot::{DrawError, FONT, Figure, PlotError, draw_legend, rgb, write_png};

pub use algorithms::stats::percentile;

/// p50, p99, the mean and the largest of a set of samples, and how many there were.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub n: usize,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    /// (0 in a series written before it was kept.)
    #[serde(default)]
    pub mean: f64,
}

impl Spread {
    pub fn of(samples: &[f64]) -> Self {
        Spread {
            n: samples.len(),
            p50: percentile(samples, 50.0).unwrap_or(0.0),
            p99: percentile(samples, 99.0).unwrap_or(0.0),
            max: samples.iter().copied().fold(0.0, f64::max),
            mean: match samples.len() {
                0 => 0.0,
                n => samples.iter().sum::<f64>() / n as f64,
            },
        }
    }
}

/// One stage of the way from capture to the global track, in microseconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageSpread {
    pub stage: String,
    pub us: Spread,
}

/// Shared memory the fabric holds: iceoryx2's files of this fabric's prefix in `/dev/shm`
/// (the segments) and under its root folder (node and service records).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ShmUse {
    pub files: u64,
    /// Sizes as `ls` shows them (the segments' mapped size).
    pub apparent_bytes: u64,
    /// Blocks actually allocated (what the tmpfs holds).
    pub allocated_bytes: u64,
}

/// One reporting window of the soak.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// End of the window, seconds since the first global track.
    pub t_s: f64,
    /// Length of the window, seconds.
    pub span_s: f64,
    /// `global/tracks` messages received in the window.
    pub global_msgs: u64,
    /// Capture (the step's newest frame) to the global tracker's send, ms.
    pub latency_ms: Spread,
    /// Longest time between two `global/tracks` messages in the window, ms.
    pub global_max_gap_ms: f64,
    /// `drone/{d}/targets` messages per drone (the drones in [`Series::drones`] order).
    pub drone_msgs: Vec<u64>,
    /// Longest time between two targets messages of each drone, ms.
    pub drone_max_gap_ms: Vec<f64>,
    /// Every stage outside inference, summed over one four-drone step, µs.
    pub outside_inference_us: Spread,
    /// Resident memory of each unit at the end of the window, KiB (`VmRSS`).
    pub rss_kib: BTreeMap<String, u64>,
    /// CPU time each unit's process has used since it started, at the end of the window,
    /// ms (user + system, `/proc/{pid}/stat`).
    #[serde(default)]
    pub cpu_ms: BTreeMap<String, u64>,
    pub shm: ShmUse,
}

/// Whole-run figures, from every sample of the run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Overall {
    pub latency_ms: Spread,
    pub outside_inference_us: Spread,
    /// The way from capture to the global track, stage by stage (from the trace stamps), and
    /// the gauges services publish in their health (inference, preprocessing, fusion,
    /// rendering), µs.
    pub stages: Vec<StageSpread>,
}

/// What `skyweave-eval soak record` writes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Series {
    pub config: String,
    /// The fabric's frame rate (`[fabric] rate_hz`).
    pub rate_hz: f64,
    pub window_s: f64,
    pub drones: Vec<u32>,
    pub windows: Vec<Window>,
    pub overall: Overall,
    /// Each unit's health counters when the measurement began and when it ended.
    pub counters_first: BTreeMap<String, BTreeMap<String, u64>>,
    pub counters_last: BTreeMap<String, BTreeMap<String, u64>>,
    /// Each unit's pids as its health reported them (more than one: it was restarted).
    pub pids: BTreeMap<String, Vec<u32>>,
}

/// The soak's targets (issue 12, section 5, made stricter by issue 25: every drone 99.5 % of
/// its frames, p50 under 25 ms, the mean a third below the paper's 43.8 ms, no stall of
/// 100 ms).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Targets {
    /// Smallest sustained rate per drone, as a share of `rate_hz`.
    pub rate_share: f64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    pub latency_mean_ms: f64,
    /// Median of every stage outside inference over a four-drone step, µs.
    pub outside_inference_us: f64,
    /// No output for this long is a stall, ms.
    pub stall_ms: f64,
    /// RSS (or shared memory) larger at the end than after the warm-up by more than both of
    /// these is growth.
    pub growth_share: f64,
    pub growth_kib: u64,
}

impl Default for Targets {
    fn default() -> Self {
        Targets {
            rate_share: 0.995,
            latency_p50_ms: 25.0,
            latency_p99_ms: 50.0,
            // the paper's 43.8 ms for four drones (a GTX 1070), less a third
            latency_mean_ms: 43.8 * 2.0 / 3.0,
            outside_inference_us: 3000.0,
            stall_ms: 100.0,
            growth_share: 0.05,
            growth_kib: 4096,
        }
    }
}

/// One target and whether it held, with the measured figure.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub target: String,
    pub holds: bool,
    pub measured: String,
}

/// One unit's resident memory: after the first window, after the warm-up, at the end.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RssRow {
    pub unit: String,
    pub start_kib: u64,
    pub warm_kib: u64,
    pub end_kib: u64,
}

/// One unit's CPU from the warm-up to the end, in % of one core (100 = one core busy).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CpuRow {
    pub unit: String,
    pub percent: f64,
}

/// What the soak's figures come to.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub ran_s: f64,
    /// Targets messages per second of each drone over the run: (drone, Hz, slowest window Hz).
    pub drone_rate_hz: Vec<(u32, f64, f64)>,
    pub global_rate_hz: f64,
    /// Counters that count a loss, per unit: how much each rose during the run.
    pub drops: BTreeMap<String, BTreeMap<String, u64>>,
    pub latency_ms: Spread,
    pub outside_inference_us: Spread,
    pub rss: Vec<RssRow>,
    /// Where the CPU went, most first (units whose process kept one pid from the warm-up to
    /// the end).
    pub cpu: Vec<CpuRow>,
    pub shm_start: ShmUse,
    pub shm_end: ShmUse,
    pub stages: Vec<StageSpread>,
    pub checks: Vec<Check>,
    /// The stage that takes the most of the capture-to-global-track time (median), when a
    /// target does not hold.
    pub slowest_stage: Option<StageSpread>,
    pub all_hold: bool,
}

/// Counter names that count something lost, refused or late (not `targets_skipped`: the
/// global tracker leaves out tentative tracks by design).
fn is_drop(name: &str) -> bool {
    [
        "stale", "gap", "missed", "timeout", "drop", "invalid", "overflow", "failed", "died",
    ]
    .iter()
    .any(|k| name.contains(k))
}

/// How far each loss counter rose between the first and last health of each unit; the
/// counters that did not rise are left out.
pub fn drops(series: &Series) -> BTreeMap<String, BTreeMap<String, u64>> {
    let mut out = BTreeMap::new();
    for (unit, last) in &series.counters_last {
        let first = series.counters_first.get(unit);
        let rows: BTreeMap<String, u64> = last
            .iter()
            .filter(|(name, _)| is_drop(name))
            .map(|(name, v)| {
                let before = first.and_then(|f| f.get(name)).copied().unwrap_or(0);
                (name.clone(), v.saturating_sub(before))
            })
            .filter(|(_, rise)| *rise > 0)
            .collect();
        if !rows.is_empty() {
            out.insert(unit.clone(), rows);
        }
    }
    out
}

/// The window whose RSS counts as "after the warm-up": the first tenth of the run, at
/// least the first window.
fn warm_index(n: usize) -> usize {
    (n / 10).max(1).min(n.saturating_sub(1))
}

/// Each unit's CPU share from window `warm` to the last one; a unit whose counter went
/// down (its process was restarted) is left out.
fn cpu_rows(w: &[Window], warm: usize) -> Vec<CpuRow> {
    let (Some(a), Some(b)) = (w.get(warm), w.last()) else {
        return Vec::new();
    };
    let span_s = b.t_s - a.t_s;
    if span_s <= 0.0 {
        return Vec::new();
    }
    let mut rows: Vec<CpuRow> = b
        .cpu_ms
        .iter()
        .filter_map(|(u, &end)| {
            let start = *a.cpu_ms.get(u)?;
            let used = end.checked_sub(start)?;
            Some(CpuRow {
                unit: u.clone(),
                percent: used as f64 / 10.0 / span_s,
            })
        })
        .collect();
    rows.sort_by(|x, y| y.percent.total_cmp(&x.percent).then(x.unit.cmp(&y.unit)));
    rows
}

fn grew(before: u64, after: u64, t: &Targets) -> bool {
    let d = after.saturating_sub(before);
    d > t.growth_kib && d as f64 > t.growth_share * before as f64
}

/// Checks `series` against `targets`.
pub fn report(series: &Series, targets: &Targets) -> Report {
    let w = &series.windows;
    let ran_s: f64 = w.iter().map(|x| x.span_s).sum();
    let drone_rate_hz: Vec<(u32, f64, f64)> = series
        .drones
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            let msgs: u64 = w
                .iter()
                .map(|x| x.drone_msgs.get(i).copied().unwrap_or(0))
                .sum();
            let slowest = w
                .iter()
                .filter(|x| x.span_s > 0.0)
                .map(|x| x.drone_msgs.get(i).copied().unwrap_or(0) as f64 / x.span_s)
                .fold(f64::INFINITY, f64::min);
            let rate = if ran_s > 0.0 {
                msgs as f64 / ran_s
            } else {
                0.0
            };
            (d, rate, if slowest.is_finite() { slowest } else { 0.0 })
        })
        .collect();
    let global_msgs: u64 = w.iter().map(|x| x.global_msgs).sum();
    let global_rate_hz = if ran_s > 0.0 {
        global_msgs as f64 / ran_s
    } else {
        0.0
    };

    let mut units: Vec<&String> = w.iter().flat_map(|x| x.rss_kib.keys()).collect();
    units.sort();
    units.dedup();
    let at = |i: usize, u: &str| w.get(i).and_then(|x| x.rss_kib.get(u)).copied();
    let warm = warm_index(w.len());
    let rss: Vec<RssRow> = units
        .iter()
        .filter_map(|u| {
            Some(RssRow {
                unit: (*u).clone(),
                start_kib: at(0, u)?,
                warm_kib: at(warm, u)?,
                end_kib: at(w.len().checked_sub(1)?, u)?,
            })
        })
        .collect();
    let cpu = cpu_rows(w, warm);
    let shm_start = w.first().map(|x| x.shm).unwrap_or_default();
    let shm_warm = w.get(warm).map(|x| x.shm).unwrap_or_default();
    let shm_end = w.last().map(|x| x.shm).unwrap_or_default();

    let mut checks = Vec::new();
    let growing: Vec<String> = rss
        .iter()
        .filter(|r| grew(r.warm_kib, r.end_kib, targets))
        .map(|r| {
            format!(
                "{} {:.1} -> {:.1} MiB",
                r.unit,
                r.warm_kib as f64 / 1024.0,
                r.end_kib as f64 / 1024.0
            )
        })
        .collect();
    let shm_grew = grew(
        shm_warm.allocated_bytes / 1024,
        shm_end.allocated_bytes / 1024,
        targets,
    );
    let restarted: Vec<&String> = series
        .pids
        .iter()
        .filter(|(_, p)| p.len() > 1)
        .map(|(u, _)| u)
        .collect();
    checks.push(Check {
        target: format!(
            "no memory growth (RSS and shared memory after the warm-up vs the end: at most +{} \
             MiB or +{:.0} %)",
            targets.growth_kib / 1024,
            targets.growth_share * 100.0
        ),
        holds: growing.is_empty() && !shm_grew && !rss.is_empty() && restarted.is_empty(),
        measured: if rss.is_empty() {
            "no RSS sampled".into()
        } else if !restarted.is_empty() {
            format!("restarted during the run: {restarted:?}")
        } else if growing.is_empty() && !shm_grew {
            let total = |f: fn(&RssRow) -> u64| rss.iter().map(f).sum::<u64>() as f64 / 1024.0;
            format!(
                "{} processes {:.1} MiB after the warm-up, {:.1} MiB at the end; shared memory \
                 {:.1} -> {:.1} MiB",
                rss.len(),
                total(|r| r.warm_kib),
                total(|r| r.end_kib),
                shm_warm.allocated_bytes as f64 / 1048576.0,
                shm_end.allocated_bytes as f64 / 1048576.0
            )
        } else {
            let mut g = growing.join(", ");
            if shm_grew {
                g.push_str(&format!(
                    " shared memory {:.1} -> {:.1} MiB",
                    shm_warm.allocated_bytes as f64 / 1048576.0,
                    shm_end.allocated_bytes as f64 / 1048576.0
                ));
            }
            g
        },
    });

    let worst_gap = |f: &dyn Fn(&Window) -> f64| w.iter().map(f).fold(0.0, f64::max);
    let global_gap = worst_gap(&|x| x.global_max_gap_ms);
    let drone_gap = worst_gap(&|x| x.drone_max_gap_ms.iter().copied().fold(0.0, f64::max));
    let empty_windows = w.iter().filter(|x| x.global_msgs == 0).count();
    checks.push(Check {
        target: format!(
            "no stalls (no drone's targets and no global track missing for {:.0} ms or more)",
            targets.stall_ms
        ),
        holds: !w.is_empty()
            && empty_windows == 0
            && global_gap < targets.stall_ms
            && drone_gap < targets.stall_ms,
        measured: format!(
            "longest gap: global/tracks {global_gap:.0} ms, a drone's targets {drone_gap:.0} ms; \
             {empty_windows} of {} windows without a global track",
            w.len()
        ),
    });

    let need = targets.rate_share * series.rate_hz;
    let slowest = drone_rate_hz
        .iter()
        .map(|r| r.1)
        .fold(f64::INFINITY, f64::min);
    checks.push(Check {
        target: format!(
            "{:.0} Hz per drone (at least {need:.1} Hz of targets from each drone over the run)",
            series.rate_hz
        ),
        holds: !drone_rate_hz.is_empty() && slowest >= need,
        measured: drone_rate_hz
            .iter()
            .map(|(d, r, _)| format!("drone {d} {r:.1} Hz"))
            .collect::<Vec<_>>()
            .join(", "),
    });

    let lat = series.overall.latency_ms;
    checks.push(Check {
        target: format!(
            "capture-to-global-track p50 under {:.0} ms, p99 under {:.0} ms, mean under {:.1} ms",
            targets.latency_p50_ms, targets.latency_p99_ms, targets.latency_mean_ms
        ),
        holds: lat.n > 0
            && lat.p50 < targets.latency_p50_ms
            && lat.p99 < targets.latency_p99_ms
            && lat.mean < targets.latency_mean_ms,
        measured: format!(
            "p50 {:.1} ms, p99 {:.1} ms, mean {:.1} ms, max {:.1} ms over {} global tracks",
            lat.p50, lat.p99, lat.mean, lat.max, lat.n
        ),
    });

    let out = series.overall.outside_inference_us;
    checks.push(Check {
        target: format!(
            "stages outside inference together under {:.1} ms per four-drone step (median)",
            targets.outside_inference_us / 1000.0
        ),
        holds: out.n > 0 && out.p50 < targets.outside_inference_us,
        measured: format!(
            "p50 {:.2} ms, p99 {:.2} ms over {} steps",
            out.p50 / 1000.0,
            out.p99 / 1000.0,
            out.n
        ),
    });

    let all_hold = checks.iter().all(|c| c.holds);
    let slowest_stage = (!all_hold)
        .then(|| {
            series
                .overall
                .stages
                .iter()
                .filter(|s| !s.stage.starts_with("gauge"))
                .max_by(|a, b| a.us.p50.total_cmp(&b.us.p50))
                .cloned()
        })
        .flatten();
    Report {
        ran_s,
        drone_rate_hz,
        global_rate_hz,
        drops: drops(series),
        latency_ms: lat,
        outside_inference_us: out,
        rss,
        cpu,
        shm_start,
        shm_end,
        stages: series.overall.stages.clone(),
        checks,
        slowest_stage,
        all_hold,
    }
}

impl Report {
    /// The report as printed.
    pub fn text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "== skyweave soak: {:.0} s measured ==", self.ran_s);
        let _ = writeln!(
            s,
            "sustained rate (targets per drone, whole run; slowest window): {}; global/tracks \
             {:.1} Hz",
            self.drone_rate_hz
                .iter()
                .map(|(d, r, w)| format!("drone {d} {r:.1} Hz ({w:.1})"))
                .collect::<Vec<_>>()
                .join(", "),
            self.global_rate_hz
        );
        let _ = writeln!(
            s,
            "drops per stage (loss counters that rose during the run; a stage's sequence gaps \
             repeat what a stage before it dropped):"
        );
        if self.drops.is_empty() {
            let _ = writeln!(s, "  none");
        }
        for (unit, rows) in &self.drops {
            let parts: Vec<String> = rows.iter().map(|(k, v)| format!("{k} {v}")).collect();
            let _ = writeln!(s, "  {unit:<16} {}", parts.join(", "));
        }
        let _ = writeln!(
            s,
            "capture to global track: p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms ({} tracks)",
            self.latency_ms.p50, self.latency_ms.p99, self.latency_ms.max, self.latency_ms.n
        );
        let _ = writeln!(
            s,
            "stages outside inference per four-drone step: p50 {:.2} ms, p99 {:.2} ms ({} steps)",
            self.outside_inference_us.p50 / 1000.0,
            self.outside_inference_us.p99 / 1000.0,
            self.outside_inference_us.n
        );
        let _ = writeln!(s, "where the time goes (µs):");
        let _ = writeln!(
            s,
            "  {:<52} {:>8} {:>8} {:>8}",
            "stage", "p50", "p99", "max"
        );
        for st in &self.stages {
            let _ = writeln!(
                s,
                "  {:<52} {:>8.0} {:>8.0} {:>8.0}",
                st.stage, st.us.p50, st.us.p99, st.us.max
            );
        }
        let _ = writeln!(s, "resident memory (MiB): start, after warm-up, end:");
        for r in &self.rss {
            let _ = writeln!(
                s,
                "  {:<16} {:>7.1} {:>7.1} {:>7.1}",
                r.unit,
                r.start_kib as f64 / 1024.0,
                r.warm_kib as f64 / 1024.0,
                r.end_kib as f64 / 1024.0
            );
        }
        if !self.cpu.is_empty() {
            let total: f64 = self.cpu.iter().map(|c| c.percent).sum();
            let _ = writeln!(
                s,
                "CPU after the warm-up (% of one core; {total:.0} % in all):"
            );
            for c in &self.cpu {
                let _ = writeln!(s, "  {:<16} {:>6.1}", c.unit, c.percent);
            }
        }
        let mib = |b: u64| b as f64 / 1048576.0;
        let _ = writeln!(
            s,
            "shared memory (iceoryx2 files of this fabric): start {} files, {:.1} MiB mapped, \
             {:.1} MiB allocated; end {} files, {:.1} MiB mapped, {:.1} MiB allocated",
            self.shm_start.files,
            mib(self.shm_start.apparent_bytes),
            mib(self.shm_start.allocated_bytes),
            self.shm_end.files,
            mib(self.shm_end.apparent_bytes),
            mib(self.shm_end.allocated_bytes)
        );
        let _ = writeln!(s, "targets:");
        for c in &self.checks {
            let tag = if c.holds { "HOLDS" } else { "MISSED" };
            let _ = writeln!(s, "  {tag:<6} {}: {}", c.target, c.measured);
        }
        if let Some(st) = &self.slowest_stage {
            let _ = writeln!(
                s,
                "the stage that takes the most time: {} (p50 {:.1} ms, p99 {:.1} ms)",
                st.stage,
                st.us.p50 / 1000.0,
                st.us.p99 / 1000.0
            );
        }
        let held = self.checks.iter().filter(|c| c.holds).count();
        let _ = writeln!(s, "{held} of {} targets hold", self.checks.len());
        s
    }
}

/// The unit's kind: its name without a trailing `-{drone}`.
fn kind_of(unit: &str) -> &str {
    match unit.rsplit_once('-') {
        Some((k, d)) if !d.is_empty() && d.chars().all(|c| c.is_ascii_digit()) => k,
        _ => unit,
    }
}

/// Latency (p50, p99) and RSS (per kind of service, summed over its units, and shared
/// memory) against time.
pub struct SoakFigure<'a> {
    pub series: &'a Series,
    pub latency_target_ms: f64,
}

const PALETTE: [[u8; 3]; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

impl SoakFigure<'_> {
    /// RSS series in MiB per kind of unit, in name order, then shared memory.
    fn memory_lines(&self) -> Vec<(String, Vec<(f64, f64)>)> {
        let mut kinds: BTreeMap<String, (usize, Vec<(f64, f64)>)> = BTreeMap::new();
        for w in &self.series.windows {
            let mut per: BTreeMap<&str, (usize, u64)> = BTreeMap::new();
            for (u, kib) in &w.rss_kib {
                let e = per.entry(kind_of(u)).or_default();
                e.0 += 1;
                e.1 += kib;
            }
            for (k, (n, kib)) in per {
                let e = kinds.entry(k.to_string()).or_default();
                e.0 = e.0.max(n);
                e.1.push((w.t_s, kib as f64 / 1024.0));
            }
        }
        let mut out: Vec<(String, Vec<(f64, f64)>)> = kinds
            .into_iter()
            .map(|(k, (n, pts))| {
                let label = if n > 1 { format!("{k} (x{n}, sum)") } else { k };
                (label, pts)
            })
            .collect();
        out.push((
            "shared memory (allocated)".into(),
            self.series
                .windows
                .iter()
                .map(|w| (w.t_s, w.shm.allocated_bytes as f64 / 1048576.0))
                .collect(),
        ));
        out
    }
}

impl Figure for SoakFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 760)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError<DB>> {
        root.fill(&WHITE)?;
        let (top, bottom) = root.split_vertically(360);
        let w = &self.series.windows;
        let t_max = w.iter().map(|x| x.t_s).fold(1.0, f64::max);

        let lat_max = w
            .iter()
            .map(|x| x.latency_ms.p99)
            .fold(self.latency_target_ms, f64::max)
            * 1.15;
        let mut chart = ChartBuilder::on(&top)
            .caption(
                format!(
                    "capture to global track, per {:.0} s window",
                    self.series.window_s
                ),
                (FONT, 18),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..t_max, 0.0..lat_max)?;
        chart
            .configure_mesh()
            .x_desc("time since the first global track (s)")
            .y_desc("latency (ms)")
            .label_style((FONT, 13))
            .draw()?;
        for (label, colour, pick) in [
            (
                "p50",
                PALETTE[0],
                (|x: &Window| x.latency_ms.p50) as fn(&Window) -> f64,
            ),
            ("p99", PALETTE[3], |x: &Window| x.latency_ms.p99),
        ] {
            let c = rgb(colour);
            chart
                .draw_series(LineSeries::new(
                    w.iter()
                        .filter(|x| x.latency_ms.n > 0)
                        .map(|x| (x.t_s, pick(x))),
                    c.stroke_width(2),
                ))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c));
        }
        let grey = rgb([120, 120, 120]);
        chart
            .draw_series(DashedLineSeries::new(
                [
                    (0.0, self.latency_target_ms),
                    (t_max, self.latency_target_ms),
                ],
                6,
                4,
                grey.stroke_width(1),
            ))?
            .label(format!("target p99 {:.0} ms", self.latency_target_ms))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey));
        draw_legend(&mut chart)?;

        let lines = self.memory_lines();
        let mem_max = lines
            .iter()
            .flat_map(|(_, p)| p.iter().map(|q| q.1))
            .fold(1.0, f64::max)
            * 1.15;
        let mut chart = ChartBuilder::on(&bottom)
            .caption(
                "resident memory per kind of service, and shared memory",
                (FONT, 18),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..t_max, 0.0..mem_max)?;
        chart
            .configure_mesh()
            .x_desc("time since the first global track (s)")
            .y_desc("MiB")
            .label_style((FONT, 13))
            .draw()?;
        for (i, (label, pts)) in lines.into_iter().enumerate() {
            let c = rgb(PALETTE[i % PALETTE.len()]);
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(2)))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c));
        }
        draw_legend(&mut chart)
    }
}

/// Writes the soak's figure as a PNG at `path`.
pub fn soak_png(series: &Series, latency_target_ms: f64, path: &Path) -> Result<(), PlotError> {
    write_png(
        &SoakFigure {
            series,
            latency_target_ms,
        },
        path,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn window(t: f64, lat_p99: f64, msgs: u64, rss: u64) -> Window {
        Window {
            t_s: t,
            span_s: 10.0,
            global_msgs: msgs,
            latency_ms: Spread {
                n: msgs as usize,
                p50: lat_p99 / 2.0,
                p99: lat_p99,
                max: lat_p99,
                mean: lat_p99 / 2.0,
            },
            global_max_gap_ms: 40.0,
            drone_msgs: vec![msgs, msgs],
            drone_max_gap_ms: vec![40.0, 45.0],
            outside_inference_us: Spread::default(),
            rss_kib: [
                ("detector".to_string(), rss),
                ("tracker-0".to_string(), 10_000),
            ]
            .into_iter()
            .collect(),
            // the detector busy 1.2 s per 10 s window (12 % of a core), the tracker 0.1 s
            cpu_ms: [
                ("detector".to_string(), (t * 120.0) as u64),
                ("tracker-0".to_string(), (t * 10.0) as u64),
            ]
            .into_iter()
            .collect(),
            shm: ShmUse {
                files: 10,
                apparent_bytes: 1 << 20,
                allocated_bytes: 1 << 20,
            },
        }
    }

    fn series(windows: Vec<Window>) -> Series {
        Series {
            config: "c.toml".into(),
            rate_hz: 30.0,
            window_s: 10.0,
            drones: vec![0, 1],
            windows,
            overall: Overall {
                latency_ms: Spread {
                    n: 900,
                    p50: 20.0,
                    p99: 40.0,
                    max: 45.0,
                    mean: 22.0,
                },
                outside_inference_us: Spread {
                    n: 900,
                    p50: 1500.0,
                    p99: 2500.0,
                    max: 3000.0,
                    mean: 1600.0,
                },
                stages: vec![
                    StageSpread {
                        stage: "tracker".into(),
                        us: Spread {
                            n: 10,
                            p50: 100.0,
                            p99: 200.0,
                            max: 300.0,
                            mean: 120.0,
                        },
                    },
                    StageSpread {
                        stage: "detector: inference".into(),
                        us: Spread {
                            n: 10,
                            p50: 30_000.0,
                            p99: 40_000.0,
                            max: 50_000.0,
                            mean: 32_000.0,
                        },
                    },
                ],
            },
            counters_first: [(
                "detector".to_string(),
                [
                    ("frames_stale".to_string(), 5),
                    ("frames_in".to_string(), 10),
                ]
                .into_iter()
                .collect(),
            )]
            .into_iter()
            .collect(),
            counters_last: [(
                "detector".to_string(),
                [
                    ("frames_stale".to_string(), 12),
                    ("frames_in".to_string(), 900),
                    ("frames_invalid".to_string(), 0),
                ]
                .into_iter()
                .collect(),
            )]
            .into_iter()
            .collect(),
            pids: [("detector".to_string(), vec![7])].into_iter().collect(),
        }
    }

    #[test]
    fn a_steady_run_holds_every_target() {
        let s = series(
            (1..=10)
                .map(|i| window(i as f64 * 10.0, 40.0, 300, 100_000))
                .collect(),
        );
        let r = report(&s, &Targets::default());
        assert!(r.all_hold, "{}", r.text());
        assert_eq!(r.drone_rate_hz, vec![(0, 30.0, 30.0), (1, 30.0, 30.0)]);
        assert_eq!(r.drops["detector"]["frames_stale"], 7);
        assert!(!r.drops["detector"].contains_key("frames_in"));
        // A loss counter that did not rise is left out.
        assert!(!r.drops["detector"].contains_key("frames_invalid"));
        assert_eq!(r.slowest_stage, None);
        assert!(r.text().contains("5 of 5 targets hold"), "{}", r.text());
    }

    #[test]
    fn growth_stalls_slow_drones_and_late_tracks_are_missed() {
        let mut w: Vec<Window> = (1..=10)
            .map(|i| window(i as f64 * 10.0, 40.0, 300, 100_000 + i * 2_000))
            .collect();
        w[5].global_max_gap_ms = 900.0;
        w[6].drone_msgs[1] = 100;
        let mut s = series(w);
        s.overall.latency_ms.p99 = 57.6;
        s.overall.outside_inference_us.p50 = 3500.0;
        let r = report(&s, &Targets::default());
        let missed: Vec<&str> = r
            .checks
            .iter()
            .filter(|c| !c.holds)
            .map(|c| c.target.split(' ').next().unwrap_or(""))
            .collect();
        assert_eq!(
            missed,
            ["no", "no", "30", "capture-to-global-track", "stages"],
            "{}",
            r.text()
        );
        assert!(
            r.checks[0].measured.contains("detector"),
            "{}",
            r.checks[0].measured
        );
        assert!(!r.checks[0].measured.contains("tracker-0"));
        // Drone 1 sent 2800 in 100 s.
        assert!((r.drone_rate_hz[1].1 - 28.0).abs() < 1e-9);
        assert!((r.drone_rate_hz[1].2 - 10.0).abs() < 1e-9);
        assert_eq!(
            r.slowest_stage.map(|s| s.stage),
            Some("detector: inference".to_string())
        );
    }

    #[test]
    fn a_restart_or_an_empty_run_is_not_a_pass() {
        let mut s = series(
            (1..=3)
                .map(|i| window(i as f64 * 10.0, 40.0, 300, 100_000))
                .collect(),
        );
        s.pids.insert("tracker-0".into(), vec![7, 8]);
        let r = report(&s, &Targets::default());
        assert!(!r.checks[0].holds && r.checks[0].measured.contains("tracker-0"));
        let r = report(&series(Vec::new()), &Targets::default());
        assert!(!r.all_hold);
        assert!(r.checks.iter().take(3).all(|c| !c.holds), "{}", r.text());
    }

    /// Issue 25's targets: a p50 of 26 ms, a mean of 30 ms, one 150 ms gap or a drone at
    /// 99.3 % of its frames each fail a run that holds every other target.
    #[test]
    fn each_of_the_real_time_targets_can_fail_alone() {
        let steady = || {
            series(
                (1..=10)
                    .map(|i| window(i as f64 * 10.0, 40.0, 300, 100_000))
                    .collect(),
            )
        };
        let fails = |s: &Series| -> Vec<String> {
            let r = report(s, &Targets::default());
            let out = r.checks.iter().filter(|c| !c.holds);
            out.map(|c| c.target.clone()).collect()
        };
        assert!(fails(&steady()).is_empty());
        let mut s = steady();
        s.overall.latency_ms.p50 = 26.0;
        assert_eq!(fails(&s).len(), 1, "{:?}", fails(&s));
        assert!(fails(&s)[0].starts_with("capture-to-global-track p50 under 25 ms"));
        let mut s = steady();
        s.overall.latency_ms.mean = 30.0;
        assert!(
            fails(&s)[0].contains("mean under 29.2 ms"),
            "{:?}",
            fails(&s)
        );
        let mut s = steady();
        s.windows[3].drone_max_gap_ms[0] = 150.0;
        assert!(fails(&s)[0].starts_with("no stalls"), "{:?}", fails(&s));
        let mut s = steady();
        // drone 1: 2 frames fewer in each of the ten windows, 29.8 Hz (99.3 %)
        for w in &mut s.windows {
            w.drone_msgs[1] = 298;
        }
        assert!(
            fails(&s)[0].starts_with("30 Hz per drone"),
            "{:?}",
            fails(&s)
        );
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=200).map(f64::from).collect();
        let s = Spread::of(&v);
        assert_eq!((s.n, s.p50, s.p99, s.max), (200, 100.0, 198.0, 200.0));
        assert!((s.mean - 100.5).abs() < 1e-12);
        assert_eq!((Spread::of(&[]).n, Spread::of(&[]).mean), (0, 0.0));
    }

    #[test]
    fn the_figure_draws_both_panels() {
        let s = series(
            (1..=6)
                .map(|i| window(i as f64 * 10.0, 40.0, 300, 100_000))
                .collect(),
        );
        let lines = SoakFigure {
            series: &s,
            latency_target_ms: 50.0,
        }
        .memory_lines();
        let labels: Vec<&str> = lines.iter().map(|l| l.0.as_str()).collect();
        assert_eq!(labels, ["detector", "tracker", "shared memory (allocated)"]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("soak.png");
        soak_png(&s, 50.0, &p).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (1000, 760));
        // The p99 line (red) is drawn in the top panel, the detector's RSS (blue) below.
        let red = rgb(PALETTE[3]);
        let has = |c: RGBColor, rows: std::ops::Range<u32>| {
            rows.into_iter()
                .any(|y| (0..1000).any(|x| img.get_pixel(x, y).0 == [c.0, c.1, c.2]))
        };
        assert!(has(red, 0..360));
        assert!(has(rgb(PALETTE[0]), 360..760));
    }

    #[test]
    fn cpu_shares_from_the_warm_up_most_first() {
        let w: Vec<Window> = (1..=10)
            .map(|i| window(10.0 * i as f64, 40.0, 300, 100_000))
            .collect();
        let rows = cpu_rows(&w, warm_index(w.len()));
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].unit, "detector");
        assert!((rows[0].percent - 12.0).abs() < 1e-9, "{rows:?}");
        assert!((rows[1].percent - 1.0).abs() < 1e-9, "{rows:?}");
        // a restarted unit (its counter went down) is left out
        let mut w = w;
        w.last_mut().unwrap().cpu_ms.insert("tracker-0".into(), 5);
        let rows = cpu_rows(&w, 1);
        assert_eq!(
            rows.iter().map(|r| r.unit.as_str()).collect::<Vec<_>>(),
            ["detector"]
        );
        let text = report(&series(w), &Targets::default()).text();
        assert!(text.contains("CPU after the warm-up"), "{text}");
    }
}
