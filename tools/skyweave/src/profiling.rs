//! `skyweave profile`'s pure part: the stages it reports (each from one trace stamp to
//! another, named), the join of every message of one frame by (drone, seq) into one trace,
//! the statistics per stage, the drops, and the JSON summary. No IPC here: the shell in
//! `profile.rs` receives the messages and hands them to [`Profile`].

use std::collections::{BTreeMap, HashMap, VecDeque};

use ipc_types::{Stage, Trace};
use serde::Serialize;

use crate::stats::percentile;

/// The stamp a topic's publisher writes last, just before it sends: where a hop on that topic
/// starts. `None` for topics that carry no trace.
pub fn send_stage(topic: &ipc_types::TopicId) -> Option<Stage> {
    use ipc_types::TopicId as T;
    match topic {
        T::Frame(_) => Some(Stage::IngestSend),
        T::Detections(_) => Some(Stage::DetectorSend),
        T::Embeddings(_) => Some(Stage::EmbedderSend),
        T::Tracks(_) | T::TrackEmbeddings(_) => Some(Stage::TrackerSend),
        T::Targets(_) => Some(Stage::LocalizerSend),
        T::Command(_) => Some(Stage::GuidanceSend),
        T::GlobalTracks => Some(Stage::GlobalSend),
        T::Select(_) | T::Pose(_) | T::SimTruth => None,
    }
}

/// The process a stage runs in (one track of the Chrome trace each).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub enum Process {
    Ingest,
    Detector,
    Tracker,
    Localizer,
    Guidance,
    Global,
}

impl Process {
    /// The unit name of drone `drone`'s process of this kind (as `skyweave up` and the
    /// systemd units name them).
    pub fn unit(self, drone: u32) -> String {
        match self {
            Process::Ingest => "ingest".into(),
            Process::Detector => "detector".into(),
            Process::Tracker => format!("tracker-{drone}"),
            Process::Localizer => format!("localizer-{drone}"),
            Process::Guidance => format!("guidance-{drone}"),
            Process::Global => "global-tracker".into(),
        }
    }

    /// Whether one process serves every drone.
    pub fn shared(self) -> bool {
        matches!(self, Process::Ingest | Process::Detector | Process::Global)
    }
}

/// What a stage is, for the paper's breakdown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Kind {
    /// Work inside a process.
    Work,
    /// A shared-memory hop: publisher's send stamp to the subscriber's receive stamp.
    Hop,
    /// Waiting inside a process (the detector's batch).
    Wait,
}

/// One reported stage of a frame: the time from stamp `from` to stamp `to` of its joined
/// trace.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Span {
    /// Short key (JSON, trace slices).
    pub key: &'static str,
    /// What it measures, from which stamp to which.
    pub what: &'static str,
    #[serde(serialize_with = "stage_name")]
    pub from: Stage,
    #[serde(serialize_with = "stage_name")]
    pub to: Stage,
    /// Where the slice goes in the trace (for a hop: the receiving process).
    pub process: Process,
    pub kind: Kind,
}

fn stage_name<S: serde::Serializer>(s: &Stage, ser: S) -> Result<S::Ok, S::Error> {
    ser.serialize_str(s.name())
}

const fn span(
    key: &'static str,
    what: &'static str,
    from: Stage,
    to: Stage,
    process: Process,
    kind: Kind,
) -> Span {
    Span {
        key,
        what,
        from,
        to,
        process,
        kind,
    }
}

/// The stages of one drone's frame, in pipeline order. Every one is measured on the joined
/// trace of the frame (the messages of one (drone, seq) carry the stamps of the stages
/// before them, so any message that has both stamps gives the same figure).
pub const SPANS: [Span; 14] = [
    span(
        "ingest",
        "capture -> ingest publish (capture .. ingest.send: render or decode, write to shm)",
        Stage::Capture,
        Stage::IngestSend,
        Process::Ingest,
        Kind::Work,
    ),
    span(
        "hop.frame",
        "frame hop (ingest.send .. detector.recv: shm, detector woken and took it)",
        Stage::IngestSend,
        Stage::DetectorRecv,
        Process::Detector,
        Kind::Hop,
    ),
    span(
        "detector.wait",
        "detector batching wait (detector.recv .. detector.batch: the other drones' frames)",
        Stage::DetectorRecv,
        Stage::DetectorBatch,
        Process::Detector,
        Kind::Wait,
    ),
    span(
        "detector.preprocess",
        "detector preprocess (detector.batch .. detector.preprocessed: letterbox into the input)",
        Stage::DetectorBatch,
        Stage::DetectorPreprocessed,
        Process::Detector,
        Kind::Work,
    ),
    span(
        "detector.inference",
        "detector inference (detector.preprocessed .. detector.model: ONNX Runtime runs)",
        Stage::DetectorPreprocessed,
        Stage::DetectorModelDone,
        Process::Detector,
        Kind::Work,
    ),
    span(
        "detector.decode",
        "detector decode + NMS (detector.model .. detector.infer: boxes back to the drones)",
        Stage::DetectorModelDone,
        Stage::DetectorInferDone,
        Process::Detector,
        Kind::Work,
    ),
    span(
        "detector.publish",
        "detector publish (detector.infer .. detector.send: the message filled)",
        Stage::DetectorInferDone,
        Stage::DetectorSend,
        Process::Detector,
        Kind::Work,
    ),
    span(
        "hop.detections",
        "detections hop (detector.send .. tracker.recv)",
        Stage::DetectorSend,
        Stage::TrackerRecv,
        Process::Tracker,
        Kind::Hop,
    ),
    span(
        "tracker",
        "tracker (tracker.recv .. tracker.send)",
        Stage::TrackerRecv,
        Stage::TrackerSend,
        Process::Tracker,
        Kind::Work,
    ),
    span(
        "hop.tracks.localizer",
        "tracks hop to the localizer (tracker.send .. localizer.recv)",
        Stage::TrackerSend,
        Stage::LocalizerRecv,
        Process::Localizer,
        Kind::Hop,
    ),
    span(
        "localizer",
        "localizer (localizer.recv .. localizer.send)",
        Stage::LocalizerRecv,
        Stage::LocalizerSend,
        Process::Localizer,
        Kind::Work,
    ),
    span(
        "hop.tracks.guidance",
        "tracks hop to guidance (tracker.send .. guidance.recv)",
        Stage::TrackerSend,
        Stage::GuidanceRecv,
        Process::Guidance,
        Kind::Hop,
    ),
    span(
        "guidance",
        "guidance (guidance.recv .. guidance.send)",
        Stage::GuidanceRecv,
        Stage::GuidanceSend,
        Process::Guidance,
        Kind::Work,
    ),
    span(
        "hop.targets",
        "targets hop to the global tracker (localizer.send of the step's first drone .. global.recv)",
        Stage::LocalizerSend,
        Stage::GlobalRecv,
        Process::Global,
        Kind::Hop,
    ),
];

/// The global tracker's own stage, measured on its `global/tracks` trace.
pub const GLOBAL_SPAN: Span = span(
    "global",
    "global tracker (global.recv .. global.send: the step's first targets in, its tracks out; \
     includes waiting for the step's other drones)",
    Stage::GlobalRecv,
    Stage::GlobalSend,
    Process::Global,
    Kind::Work,
);

/// End-to-end figures: from a frame's capture stamp to a later one.
pub const END_TO_END: [(&str, &str, Stage); 3] = [
    (
        "e2e.tracks",
        "capture -> tracks (capture .. tracker.send)",
        Stage::TrackerSend,
    ),
    (
        "e2e.global",
        "capture -> global tracks (the step's newest capture .. global.send)",
        Stage::GlobalSend,
    ),
    (
        "e2e.command",
        "capture -> command (capture .. guidance.send)",
        Stage::GuidanceSend,
    ),
];

/// Figures only a service's health can give (the stamp is taken where the message ends:
/// the simulator applying a command, the MAVLink bridge sending it): the counter's value at
/// each heartbeat is one sample.
pub const HEALTH_SPANS: [(&str, &str, &str, &str); 3] = [
    (
        "command.apply",
        "command applied by the simulator (guidance.send .. applied in ingest; last value per heartbeat)",
        "ingest",
        "command_apply_us",
    ),
    (
        "command.setpoint",
        "command sent by the MAVLink bridge (guidance.send .. datagram sent; last value per heartbeat)",
        "mavlink",
        "setpoint_send_us",
    ),
    (
        "e2e.applied",
        "capture -> command applied (capture .. applied in ingest; last value per heartbeat)",
        "ingest",
        "command_latency_us",
    ),
];

/// Health counters that count lost frames or messages, with where and why.
pub const DROP_COUNTERS: [(&str, &str, &str); 5] = [
    (
        "detector",
        "frames_stale",
        "frames overwritten in a newest-only buffer, or replaced before their batch (never inferred)",
    ),
    (
        "detector",
        "batches_partial",
        "batches sent without a late drone (batch_timeout_ms passed)",
    ),
    (
        "detector",
        "quadrants_empty",
        "drone places left empty in a batch",
    ),
    (
        "ingest",
        "consumer_timeouts",
        "frames a subscriber did not take in time (consumer pacing)",
    ),
    (
        "global-tracker",
        "step_timeouts",
        "global steps fused without a late drone (step_timeout_ms passed)",
    ),
];

/// One frame's joined trace: the union of the stamps of every message of (drone, seq).
#[derive(Debug, Clone, Copy, Default)]
pub struct FrameTrace {
    pub drone: u32,
    pub seq: u64,
    pub trace: Trace,
}

impl FrameTrace {
    fn merge(&mut self, t: &Trace) {
        for (mine, theirs) in self.trace.stamps_ns.iter_mut().zip(&t.stamps_ns) {
            if *mine == 0 {
                *mine = *theirs;
            }
        }
    }

    /// The span's duration in this frame, when both stamps are there in that order.
    pub fn span_ns(&self, s: &Span) -> Option<u64> {
        self.trace.span_ns(s.from, s.to)
    }
}

/// One `global/tracks` message.
#[derive(Debug, Clone, Copy)]
pub struct GlobalStep {
    pub step: u64,
    /// The step's newest capture.
    pub time_ns: u64,
    pub drones_mask: u32,
    pub count: u32,
    pub trace: Trace,
}

/// Which topic kinds carry a drone's messages (for the sequence-gap count).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub enum Carrier {
    Frame,
    Detections,
    Tracks,
    Targets,
    Command,
}

impl Carrier {
    pub fn name(self) -> &'static str {
        match self {
            Carrier::Frame => "frame",
            Carrier::Detections => "detections",
            Carrier::Tracks => "tracks",
            Carrier::Targets => "targets",
            Carrier::Command => "command",
        }
    }

    /// What a gap in this topic's sequence numbers means.
    pub fn gap_meaning(self) -> &'static str {
        match self {
            Carrier::Frame => {
                "frames the profiler never saw (ingest skipped a step, or its buffer overflowed)"
            }
            Carrier::Detections => {
                "frames the detector never published detections for (overwritten before a batch took them)"
            }
            Carrier::Tracks => "frames with no tracks message (detections lost before the tracker)",
            Carrier::Targets => "frames with no targets message (tracks lost before the localizer)",
            Carrier::Command => "frames with no command message (tracks lost before guidance)",
        }
    }
}

/// Frames this close to the newest capture are still on their way (no loss counted).
pub const IN_FLIGHT_NS: u64 = 2_000_000_000;

/// The hops a frame can be lost on after the detector: the topic of the next stage, the
/// stamp the frame has, the stamp it lacks.
const HOP_LOSSES: [(Carrier, Stage, Stage, &str); 3] = [
    (
        Carrier::Tracks,
        Stage::DetectorSend,
        Stage::TrackerSend,
        "detections with no tracks message",
    ),
    (
        Carrier::Targets,
        Stage::TrackerSend,
        Stage::LocalizerSend,
        "tracks with no targets message",
    ),
    (
        Carrier::Command,
        Stage::TrackerSend,
        Stage::GuidanceSend,
        "tracks with no command message",
    ),
];

/// Frames a profile keeps joined (the newest; older ones are forgotten).
pub const MAX_FRAMES: usize = 100_000;
/// Global steps a profile keeps.
pub const MAX_STEPS: usize = 50_000;

/// Everything a profile has seen: the joined frames, the global steps, the sequence gaps and
/// the health samples.
#[derive(Debug, Default)]
pub struct Profile {
    frames: HashMap<(u32, u64), FrameTrace>,
    order: VecDeque<(u32, u64)>,
    steps: VecDeque<GlobalStep>,
    last_seq: HashMap<(Carrier, u32), u64>,
    gaps: BTreeMap<(Carrier, u32), u64>,
    received: BTreeMap<(Carrier, u32), u64>,
    health_samples: BTreeMap<&'static str, Vec<f64>>,
    /// Per (unit, counter): the value first and last seen.
    health_counters: BTreeMap<(String, String), (u64, u64)>,
    /// Unit name -> pid, from health.
    pub pids: BTreeMap<String, u32>,
    pub forgotten_frames: u64,
}

impl Profile {
    /// Adds a message of drone `drone`'s frame `seq` carrying `trace`, received from a topic
    /// of kind `carrier`.
    pub fn add(&mut self, carrier: Carrier, drone: u32, seq: u64, trace: &Trace) {
        let key = (carrier, drone);
        *self.received.entry(key).or_default() += 1;
        // A message of no frame (guidance's hold command before any tracks) joins nothing.
        if trace.get(Stage::Capture).is_none() {
            return;
        }
        // Gaps are counted where frames enter the chain: a gap further down repeats it.
        if matches!(carrier, Carrier::Frame | Carrier::Detections)
            && let Some(&last) = self.last_seq.get(&key)
            && seq > last + 1
        {
            *self.gaps.entry(key).or_default() += seq - last - 1;
        }
        self.last_seq.insert(key, seq);
        let k = (drone, seq);
        let entry = self.frames.entry(k).or_insert_with(|| {
            self.order.push_back(k);
            FrameTrace {
                drone,
                seq,
                trace: Trace::default(),
            }
        });
        entry.merge(trace);
        while self.order.len() > MAX_FRAMES {
            if let Some(old) = self.order.pop_front() {
                self.frames.remove(&old);
                self.forgotten_frames += 1;
            }
        }
    }

    /// Adds a `global/tracks` message.
    pub fn add_global(&mut self, step: GlobalStep) {
        self.steps.push_back(step);
        if self.steps.len() > MAX_STEPS {
            self.steps.pop_front();
        }
    }

    /// Adds one heartbeat of unit `unit`: its pid and the counters the profile reads.
    pub fn add_health<'a>(
        &mut self,
        unit: &str,
        pid: u32,
        counters: impl Iterator<Item = (&'a str, u64)>,
    ) {
        self.pids.insert(unit.to_string(), pid);
        for (name, value) in counters {
            for (key, _, kind, counter) in HEALTH_SPANS {
                if unit_kind(unit) == kind && name == counter && value > 0 {
                    self.health_samples
                        .entry(key)
                        .or_default()
                        .push(value as f64);
                }
            }
            if DROP_COUNTERS
                .iter()
                .any(|(k, c, _)| unit_kind(unit) == *k && name == *c)
            {
                let e = self
                    .health_counters
                    .entry((unit.to_string(), name.to_string()))
                    .or_insert((value, value));
                e.1 = value;
            }
        }
    }

    /// The joined frames, oldest first.
    pub fn frames(&self) -> impl Iterator<Item = &FrameTrace> {
        self.order.iter().filter_map(|k| self.frames.get(k))
    }

    pub fn steps(&self) -> impl Iterator<Item = &GlobalStep> {
        self.steps.iter()
    }

    /// The frames of a global step: the drones of its mask, at the sequence number of the
    /// frame whose capture is the step's time (in one fabric every drone's frame of a step
    /// has the same sequence number).
    pub fn step_frames(
        &self,
        step: &GlobalStep,
        by_capture: &HashMap<u64, u64>,
    ) -> Vec<(u32, u64)> {
        let Some(&seq) = by_capture.get(&step.time_ns) else {
            return Vec::new();
        };
        (0..32)
            .filter(|d| step.drones_mask & (1 << d) != 0)
            .map(|d| (d, seq))
            .filter(|k| self.frames.contains_key(k))
            .collect()
    }

    /// Capture time -> sequence number of every joined frame.
    pub fn by_capture(&self) -> HashMap<u64, u64> {
        self.frames()
            .filter_map(|f| f.trace.get(Stage::Capture).map(|c| (c, f.seq)))
            .collect()
    }

    pub fn frame(&self, drone: u32, seq: u64) -> Option<&FrameTrace> {
        self.frames.get(&(drone, seq))
    }

    /// The targets hop of a step: its first drone's `localizer.send` to `global.recv`.
    pub fn targets_hop_ns(&self, step: &GlobalStep, frames: &[(u32, u64)]) -> Option<u64> {
        let first = frames
            .iter()
            .filter_map(|&(d, s)| self.frame(d, s)?.trace.get(Stage::LocalizerSend))
            .min()?;
        step.trace.get(Stage::GlobalRecv)?.checked_sub(first)
    }

    /// Frames that reached a stage and not the next one (as the profiler saw them), per drone
    /// and hop: only where the next stage's topic was seen at all, and not for the frames of
    /// the last [`IN_FLIGHT_NS`] (still on their way).
    pub fn hop_losses(&self) -> Vec<Drop> {
        let newest = self
            .frames()
            .filter_map(|f| f.trace.get(Stage::Capture))
            .max()
            .unwrap_or(0);
        let mut out = Vec::new();
        for (carrier, from, to, why) in HOP_LOSSES {
            let drones: Vec<u32> = self
                .received
                .keys()
                .filter(|(c, _)| *c == carrier)
                .map(|&(_, d)| d)
                .collect();
            for d in drones {
                let n = self
                    .frames()
                    .filter(|f| f.drone == d)
                    .filter(|f| {
                        f.trace
                            .get(Stage::Capture)
                            .is_some_and(|c| c + IN_FLIGHT_NS <= newest)
                    })
                    .filter(|f| f.trace.get(from).is_some() && f.trace.get(to).is_none())
                    .count();
                out.push(Drop {
                    where_: format!(
                        "drone/{d}/{} ({} .. {})",
                        carrier.name(),
                        from.name(),
                        to.name()
                    ),
                    why: why.into(),
                    count: n as u64,
                });
            }
        }
        out
    }

    /// The summary over `seconds` of profiling.
    pub fn summary(&self, seconds: f64, drones: usize) -> Summary {
        let secs = seconds.max(1e-9);
        let mut stages = Vec::new();
        let by_capture = self.by_capture();
        for s in &SPANS {
            let samples: Vec<f64> = if s.to == Stage::GlobalRecv {
                self.steps()
                    .filter_map(|st| self.targets_hop_ns(st, &self.step_frames(st, &by_capture)))
                    .map(|ns| ns as f64 / 1e6)
                    .collect()
            } else {
                self.frames()
                    .filter_map(|f| f.span_ns(s))
                    .map(|ns| ns as f64 / 1e6)
                    .collect()
            };
            stages.push(StageStats::of(s.key, s.what, &samples, secs));
        }
        let global: Vec<f64> = self
            .steps()
            .filter_map(|st| st.trace.span_ns(GLOBAL_SPAN.from, GLOBAL_SPAN.to))
            .map(|ns| ns as f64 / 1e6)
            .collect();
        stages.push(StageStats::of(
            GLOBAL_SPAN.key,
            GLOBAL_SPAN.what,
            &global,
            secs,
        ));
        for (key, what, _, _) in &HEALTH_SPANS[..2] {
            let v: Vec<f64> = self
                .health_samples
                .get(key)
                .map(|v| v.iter().map(|us| us / 1e3).collect())
                .unwrap_or_default();
            stages.push(StageStats::of(key, what, &v, secs));
        }
        let mut end_to_end = Vec::new();
        for (key, what, to) in END_TO_END {
            let samples: Vec<f64> = if to == Stage::GlobalSend {
                self.steps()
                    .filter_map(|st| st.trace.span_ns(Stage::Capture, to))
                    .map(|ns| ns as f64 / 1e6)
                    .collect()
            } else {
                self.frames()
                    .filter_map(|f| f.trace.span_ns(Stage::Capture, to))
                    .map(|ns| ns as f64 / 1e6)
                    .collect()
            };
            end_to_end.push(StageStats::of(key, what, &samples, secs));
        }
        let (key, what, _, _) = HEALTH_SPANS[2];
        let applied: Vec<f64> = self
            .health_samples
            .get(key)
            .map(|v| v.iter().map(|us| us / 1e3).collect())
            .unwrap_or_default();
        end_to_end.push(StageStats::of(key, what, &applied, secs));
        let mut drops = Vec::new();
        for (&(carrier, drone), &n) in &self.gaps {
            drops.push(Drop {
                where_: format!("drone/{drone}/{}", carrier.name()),
                why: carrier.gap_meaning().into(),
                count: n,
            });
        }
        drops.extend(self.hop_losses());
        for ((unit, counter), (first, last)) in &self.health_counters {
            let why = DROP_COUNTERS
                .iter()
                .find(|(k, c, _)| unit_kind(unit) == *k && counter == c)
                .map(|(_, _, w)| *w)
                .unwrap_or("");
            drops.push(Drop {
                where_: format!("{unit}.{counter}"),
                why: why.into(),
                count: last.saturating_sub(*first),
            });
        }
        let received = self
            .received
            .iter()
            .map(|(&(c, d), &n)| (format!("drone/{d}/{}", c.name()), n))
            .chain(std::iter::once((
                "global/tracks".to_string(),
                self.steps.len() as u64,
            )))
            .collect();
        Summary {
            seconds,
            drones,
            frames_joined: self.frames.len() as u64,
            frames_forgotten: self.forgotten_frames,
            global_steps: self.steps.len() as u64,
            stages,
            end_to_end,
            drops,
            received,
            breakdown: Breakdown::of_stages(self, &by_capture, drones),
            profiler_cpu_percent: None,
        }
    }
}

/// `tracker-2` -> `tracker`; `global-tracker` stays.
pub fn unit_kind(unit: &str) -> &str {
    match unit.rsplit_once('-') {
        Some((kind, d)) if d.chars().all(|c| c.is_ascii_digit()) && !d.is_empty() => kind,
        _ => unit,
    }
}

/// Figures of one stage, in milliseconds.
#[derive(Debug, Clone, Serialize)]
pub struct StageStats {
    pub key: String,
    pub what: String,
    pub samples: u64,
    /// Samples per second of profiling.
    pub per_s: f64,
    pub mean_ms: Option<f64>,
    pub p50_ms: Option<f64>,
    pub p95_ms: Option<f64>,
    pub p99_ms: Option<f64>,
    pub max_ms: Option<f64>,
}

impl StageStats {
    pub fn of(key: &str, what: &str, samples_ms: &[f64], secs: f64) -> Self {
        let n = samples_ms.len();
        Self {
            key: key.into(),
            what: what.into(),
            samples: n as u64,
            per_s: n as f64 / secs,
            mean_ms: (n > 0).then(|| samples_ms.iter().sum::<f64>() / n as f64),
            p50_ms: percentile(samples_ms, 50.0),
            p95_ms: percentile(samples_ms, 95.0),
            p99_ms: percentile(samples_ms, 99.0),
            max_ms: percentile(samples_ms, 100.0),
        }
    }
}

/// Frames or messages lost, with where and why.
#[derive(Debug, Clone, Serialize)]
pub struct Drop {
    #[serde(rename = "where")]
    pub where_: String,
    pub why: String,
    pub count: u64,
}

/// One timestep the way the paper splits it (preprocessing, inference, tracking, guidance),
/// the rest ours beside it (hops, waits, decode + NMS, capture), in mean milliseconds.
#[derive(Debug, Clone, Copy, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct Breakdown {
    pub drones: usize,
    pub preprocessing_ms: f64,
    pub inference_ms: f64,
    /// The per-drone tracker, localizer and the global tracker's own work.
    pub tracking_ms: f64,
    pub guidance_ms: f64,
    /// Everything else of capture -> global tracks: hops, the batching wait, decode + NMS,
    /// capture -> ingest publish.
    pub other_ms: f64,
    /// Mean capture -> global tracks (the step's newest capture .. global.send); capture ->
    /// tracks where no global tracker runs.
    pub step_ms: f64,
}

/// The paper's one-drone step (ms; no breakdown given) and its four-drone step with its shares
/// (GTX 1070, i7-8700K).
pub const PAPER_ONE_DRONE_MS: f64 = 34.0;
pub const PAPER_FOUR_DRONES_MS: f64 = 43.8;
/// Inference, tracking, preprocessing, guidance shares of the paper's four-drone step.
pub const PAPER_FOUR_SHARES: [f64; 4] = [0.381, 0.466, 0.138, 0.016];

impl Breakdown {
    /// The segments added up (the shares are of this).
    pub fn total(&self) -> f64 {
        self.preprocessing_ms
            + self.inference_ms
            + self.tracking_ms
            + self.guidance_ms
            + self.other_ms
    }

    /// The paper's four-drone step in ms.
    pub fn paper_four() -> Self {
        let t = PAPER_FOUR_DRONES_MS;
        let [inf, trk, pre, gui] = PAPER_FOUR_SHARES;
        Self {
            drones: 4,
            preprocessing_ms: pre * t,
            inference_ms: inf * t,
            tracking_ms: trk * t,
            guidance_ms: gui * t,
            other_ms: (1.0 - inf - trk - pre - gui).max(0.0) * t,
            step_ms: t,
        }
    }

    /// Ours: the means of the stages over the frames (the global tracker's over its steps).
    /// The tracker and localizer run once per drone per step, in parallel processes: a
    /// step waits for the slowest, so their mean per frame stands for the step.
    fn of_stages(p: &Profile, by_capture: &HashMap<u64, u64>, drones: usize) -> Option<Self> {
        let mean = |key: &str| -> f64 {
            let Some(s) = SPANS.iter().find(|s| s.key == key) else {
                return 0.0;
            };
            let v: Vec<f64> = p
                .frames()
                .filter_map(|f| f.span_ns(s))
                .map(|n| n as f64)
                .collect();
            if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64 / 1e6
            }
        };
        let steps: Vec<&GlobalStep> = p.steps().collect();
        let e2e: Vec<f64> = steps
            .iter()
            .filter_map(|s| s.trace.span_ns(Stage::Capture, Stage::GlobalSend))
            .map(|n| n as f64 / 1e6)
            .collect();
        // A fabric without a global tracker (one drone, say): the step ends at the tracks.
        let e2e = if e2e.is_empty() {
            p.frames()
                .filter_map(|f| f.trace.span_ns(Stage::Capture, Stage::TrackerSend))
                .map(|n| n as f64 / 1e6)
                .collect()
        } else {
            e2e
        };
        if e2e.is_empty() {
            return None;
        }
        let step_ms = e2e.iter().sum::<f64>() / e2e.len() as f64;
        // The global tracker's own work: its recv..send includes waiting for the step's
        // other drones (global.recv is the first one's arrival), so the spread of the drones'
        // localizer.send within the step is taken off it.
        let global: Vec<f64> = steps
            .iter()
            .filter_map(|s| {
                let span = s.trace.span_ns(Stage::GlobalRecv, Stage::GlobalSend)? as f64;
                let frames = p.step_frames(s, by_capture);
                let sends: Vec<u64> = frames
                    .iter()
                    .filter_map(|&(d, q)| p.frame(d, q)?.trace.get(Stage::LocalizerSend))
                    .collect();
                let spread = match (sends.iter().min(), sends.iter().max()) {
                    (Some(a), Some(b)) => (b - a) as f64,
                    _ => 0.0,
                };
                Some((span - spread).max(0.0) / 1e6)
            })
            .collect();
        let global_ms = if global.is_empty() {
            0.0
        } else {
            global.iter().sum::<f64>() / global.len() as f64
        };
        let preprocessing_ms = mean("detector.preprocess");
        let inference_ms = mean("detector.inference");
        let tracking_ms = mean("tracker") + mean("localizer") + global_ms;
        let guidance_ms = mean("guidance");
        let other_ms = (step_ms - preprocessing_ms - inference_ms - tracking_ms).max(0.0);
        Some(Self {
            drones,
            preprocessing_ms,
            inference_ms,
            tracking_ms,
            guidance_ms,
            other_ms,
            step_ms,
        })
    }
}

/// What `skyweave profile` writes as `summary.json` and prints as its table.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub seconds: f64,
    pub drones: usize,
    pub frames_joined: u64,
    pub frames_forgotten: u64,
    pub global_steps: u64,
    pub stages: Vec<StageStats>,
    pub end_to_end: Vec<StageStats>,
    pub drops: Vec<Drop>,
    /// Messages the profiler received per topic.
    pub received: BTreeMap<String, u64>,
    pub breakdown: Option<Breakdown>,
    /// The profiler's own CPU time over its run, per cent of one core.
    pub profiler_cpu_percent: Option<f64>,
}

impl Summary {
    /// The per-stage table as the profiler prints it.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let f = |v: Option<f64>| v.map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into());
        let mut s = String::new();
        let _ = writeln!(
            s,
            "skyweave profile: {:.1} s, {} drones, {} frames joined by (drone, seq), {} global steps",
            self.seconds, self.drones, self.frames_joined, self.global_steps
        );
        let _ = writeln!(
            s,
            "{:<22} {:>8} {:>8} {:>8} {:>8} {:>8}  what (from stamp .. to stamp)",
            "stage", "per s", "p50 ms", "p95 ms", "p99 ms", "max ms"
        );
        for st in self.stages.iter().chain(&self.end_to_end) {
            let _ = writeln!(
                s,
                "{:<22} {:>8.1} {:>8} {:>8} {:>8} {:>8}  {}",
                st.key,
                st.per_s,
                f(st.p50_ms),
                f(st.p95_ms),
                f(st.p99_ms),
                f(st.max_ms),
                st.what
            );
        }
        let _ = writeln!(s, "dropped:");
        let mut any = false;
        for d in &self.drops {
            if d.count > 0 {
                any = true;
                let _ = writeln!(s, "  {:<34} {:>7}  {}", d.where_, d.count, d.why);
            }
        }
        if !any {
            let _ = writeln!(s, "  nothing");
        }
        if let Some(b) = &self.breakdown {
            let paper = Breakdown::paper_four();
            let _ = writeln!(
                s,
                "step breakdown, mean ms (paper: {} drones, {:.1} ms; ours: {} drones, {:.1} ms capture -> global tracks, guidance beside it):",
                paper.drones, paper.step_ms, b.drones, b.step_ms
            );
            for (name, p, o) in [
                ("preprocessing", paper.preprocessing_ms, b.preprocessing_ms),
                ("inference", paper.inference_ms, b.inference_ms),
                ("tracking", paper.tracking_ms, b.tracking_ms),
                ("guidance", paper.guidance_ms, b.guidance_ms),
                (
                    "other (hops, waits, decode+NMS)",
                    paper.other_ms,
                    b.other_ms,
                ),
            ] {
                let _ = writeln!(
                    s,
                    "  {name:<32} paper {p:>6.1} ({:>4.1} %)   ours {o:>7.1} ({:>4.1} %)",
                    100.0 * p / paper.total(),
                    100.0 * o / b.total().max(1e-9)
                );
            }
        }
        if let Some(c) = self.profiler_cpu_percent {
            let _ = writeln!(s, "profiler's own CPU: {c:.2} % of one core");
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(stamps: &[(Stage, u64)]) -> Trace {
        let mut t = Trace::default();
        for &(s, ns) in stamps {
            t.stamp(s, ns);
        }
        t
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn every_stamp_the_stages_need_exists_and_each_key_is_unique() {
        let mut keys: Vec<&str> = SPANS.iter().map(|s| s.key).collect();
        keys.push(GLOBAL_SPAN.key);
        keys.extend(END_TO_END.iter().map(|e| e.0));
        keys.extend(HEALTH_SPANS.iter().map(|e| e.0));
        let n = keys.len();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), n);
        for s in SPANS {
            let (a, b) = (
                Stage::ALL.iter().position(|&x| x == s.from),
                Stage::ALL.iter().position(|&x| x == s.to),
            );
            assert!(a < b, "{} runs backwards", s.key);
            assert!(s.what.contains(s.from.name()), "{}: {}", s.key, s.what);
            assert!(s.what.contains(s.to.name()), "{}: {}", s.key, s.what);
        }
    }

    #[test]
    fn messages_of_one_frame_join_into_one_trace_and_gaps_are_counted() {
        let mut p = Profile::default();
        let det = trace(&[
            (Stage::Capture, 100 * MS),
            (Stage::IngestSend, 101 * MS),
            (Stage::DetectorRecv, 102 * MS),
            (Stage::DetectorBatch, 110 * MS),
            (Stage::DetectorPreprocessed, 114 * MS),
            (Stage::DetectorModelDone, 140 * MS),
            (Stage::DetectorInferDone, 142 * MS),
            (Stage::DetectorSend, 143 * MS),
        ]);
        p.add(Carrier::Detections, 1, 7, &det);
        // The tracks message carries the detector's stamps too, and its own.
        let mut trk = det;
        trk.stamp(Stage::TrackerRecv, 144 * MS);
        trk.stamp(Stage::TrackerSend, 150 * MS);
        p.add(Carrier::Tracks, 1, 7, &trk);
        // Only the capture and guidance stamps on a message of the same frame.
        p.add(
            Carrier::Command,
            1,
            7,
            &trace(&[
                (Stage::Capture, 100 * MS),
                (Stage::GuidanceRecv, 151 * MS),
                (Stage::GuidanceSend, 152 * MS),
            ]),
        );
        p.add(Carrier::Detections, 1, 10, &det);
        // A frame 3 s later: frame 10 is no longer in flight, and reached no tracker.
        let mut late = det;
        late.stamp(Stage::Capture, 3100 * MS);
        p.add(Carrier::Detections, 1, 11, &late);
        let f = p.frame(1, 7).expect("joined");
        let by_key = |k: &str| SPANS.iter().find(|s| s.key == k).and_then(|s| f.span_ns(s));
        assert_eq!(by_key("detector.wait"), Some(8 * MS));
        assert_eq!(by_key("detector.inference"), Some(26 * MS));
        assert_eq!(by_key("tracker"), Some(6 * MS));
        assert_eq!(by_key("hop.tracks.guidance"), Some(MS));
        assert_eq!(
            f.trace.span_ns(Stage::Capture, Stage::GuidanceSend),
            Some(52 * MS)
        );
        let s = p.summary(1.0, 1);
        let gap = s
            .drops
            .iter()
            .find(|d| d.where_ == "drone/1/detections")
            .expect("gap");
        assert_eq!(gap.count, 2, "seq 8 and 9 never came");
        let lost: Vec<(&str, u64)> = s
            .drops
            .iter()
            .filter(|d| d.where_.starts_with("drone/1/tracks"))
            .map(|d| (d.where_.as_str(), d.count))
            .collect();
        assert_eq!(
            lost,
            vec![("drone/1/tracks (detector.send .. tracker.send)", 1)],
            "frame 10 (frame 11 is still in flight)"
        );
        let trk = s
            .stages
            .iter()
            .find(|x| x.key == "tracker")
            .expect("tracker");
        assert_eq!(trk.samples, 1);
        assert_eq!(trk.p50_ms, Some(6.0));
    }

    #[test]
    fn a_global_step_joins_its_frames_by_capture_time() {
        let mut p = Profile::default();
        for d in 0..2u32 {
            let t = trace(&[
                (Stage::Capture, 100 * MS),
                (Stage::LocalizerRecv, 150 * MS),
                (Stage::LocalizerSend, (151 + d as u64 * 4) * MS),
            ]);
            p.add(Carrier::Targets, d, 3, &t);
        }
        let step = GlobalStep {
            step: 1,
            time_ns: 100 * MS,
            drones_mask: 0b11,
            count: 2,
            trace: trace(&[
                (Stage::Capture, 100 * MS),
                (Stage::GlobalRecv, 152 * MS),
                (Stage::GlobalSend, 160 * MS),
            ]),
        };
        p.add_global(step);
        let frames = p.step_frames(&step, &p.by_capture());
        assert_eq!(frames, vec![(0, 3), (1, 3)]);
        assert_eq!(p.targets_hop_ns(&step, &frames), Some(MS));
        let s = p.summary(1.0, 2);
        let e2e = s
            .end_to_end
            .iter()
            .find(|x| x.key == "e2e.global")
            .expect("e2e");
        assert_eq!(e2e.p50_ms, Some(60.0));
        let b = s.breakdown.expect("breakdown");
        assert_eq!(b.step_ms, 60.0);
        // The localizers' mean (1 and 5 ms) and the global tracker's recv..send (8 ms) less
        // the drones' 4 ms spread of localizer.send.
        assert!((b.tracking_ms - 3.0 - 4.0).abs() < 1e-9, "{b:?}");
    }

    #[test]
    fn drop_counters_count_what_happened_while_profiling() {
        let mut p = Profile::default();
        p.add_health(
            "detector",
            10,
            [("frames_stale", 40), ("infer_us", 5)].into_iter(),
        );
        p.add_health("detector", 10, [("frames_stale", 52)].into_iter());
        p.add_health("tracker-3", 11, [("messages_gap", 1)].into_iter());
        p.add_health("ingest", 12, [("command_apply_us", 800)].into_iter());
        let s = p.summary(2.0, 4);
        let stale = s.drops.iter().find(|d| d.where_ == "detector.frames_stale");
        assert_eq!(stale.map(|d| d.count), Some(12));
        // A relay's input gaps repeat the frames the detector skipped: not counted again.
        assert!(!s.drops.iter().any(|d| d.where_.starts_with("tracker-3")));
        let apply = s
            .stages
            .iter()
            .find(|x| x.key == "command.apply")
            .expect("apply");
        assert_eq!(apply.p50_ms, Some(0.8));
        assert_eq!(p.pids.get("tracker-3"), Some(&11));
        assert_eq!(unit_kind("tracker-3"), "tracker");
        assert_eq!(unit_kind("global-tracker"), "global-tracker");
    }
}
