//! The Chrome trace-event JSON of a profile (what ui.perfetto.dev and chrome://tracing open):
//! one process per skyweave unit (its real pid when its health gave one), a thread per drone
//! in the shared processes and one for the hops into each process, a complete ("X") slice
//! per stage per frame, and a flow ("s" .. "t" .. "f") through each frame's slices, ending in
//! the global step it went into.

use std::collections::BTreeMap;
use std::io::Write;

use serde::Serialize;

use crate::profiling::{GLOBAL_SPAN, Kind, Process, Profile, SPANS};

/// Frames the trace holds at most (the newest): a frame is about 25 events.
pub const DEFAULT_TRACE_FRAMES: usize = 5_000;

#[derive(Debug, Serialize)]
struct Event<'a> {
    name: &'a str,
    ph: &'static str,
    pid: u32,
    tid: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    ts: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    dur: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    cat: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    id: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    bp: Option<&'static str>,
    #[serde(skip_serializing_if = "serde_json::Value::is_null")]
    args: serde_json::Value,
}

impl<'a> Event<'a> {
    fn meta(name: &'a str, pid: u32, tid: u32, value: String) -> Self {
        Self {
            name,
            ph: "M",
            pid,
            tid,
            ts: None,
            dur: None,
            cat: None,
            id: None,
            bp: None,
            args: serde_json::json!({ "name": value }),
        }
    }
}

/// The thread of a slice inside its process: drone `d`'s lane (`d + 1`), or its hop lane.
fn tid(process: Process, kind: Kind, drone: u32) -> u32 {
    let lane = if process.shared() { drone + 1 } else { 1 };
    if kind == Kind::Hop { 100 + lane } else { lane }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// The middle of a slice, where a flow point binds to it (the slice enclosing its time).
fn mid(a: u64, b: u64) -> f64 {
    (us(a) + us(b.max(a))) / 2.0
}

/// Pids of the units: the real ones where health told them, else made up (from 1 000 000 up,
/// above any real pid).
struct Pids<'a> {
    known: &'a BTreeMap<String, u32>,
    made: BTreeMap<String, u32>,
}

impl Pids<'_> {
    fn of(&mut self, unit: &str) -> u32 {
        if let Some(&p) = self.known.get(unit) {
            return p;
        }
        let next = 1_000_000 + self.made.len() as u32;
        *self.made.entry(unit.to_string()).or_insert(next)
    }
}

/// Writes the trace of `profile`'s newest `max_frames` frames (and the global steps they
/// went into) to `out`; returns the number of events written.
pub fn write(profile: &Profile, max_frames: usize, out: impl Write) -> std::io::Result<usize> {
    let mut pids = Pids {
        known: &profile.pids,
        made: BTreeMap::new(),
    };
    let mut events: Vec<Event<'_>> = Vec::new();
    let mut threads: BTreeMap<(u32, u32), String> = BTreeMap::new();
    let mut units: BTreeMap<u32, String> = BTreeMap::new();
    let frames: Vec<_> = profile.frames().collect();
    let skip = frames.len().saturating_sub(max_frames);
    let frames = &frames[skip..];
    let by_capture = profile.by_capture();
    // The global slice each joined frame ends in: (drone, seq) -> (ts, pid, tid).
    let mut ends: BTreeMap<(u32, u64), (f64, u32, u32)> = BTreeMap::new();
    let first_ns = frames
        .first()
        .and_then(|f| f.trace.get(ipc_types::Stage::Capture))
        .unwrap_or(0);
    for st in profile.steps().filter(|s| s.time_ns >= first_ns) {
        let (Some(recv), Some(sent)) =
            (st.trace.get(GLOBAL_SPAN.from), st.trace.get(GLOBAL_SPAN.to))
        else {
            continue;
        };
        let unit = GLOBAL_SPAN.process.unit(0);
        let pid = pids.of(&unit);
        units.insert(pid, unit);
        let t = tid(Process::Global, Kind::Work, 0);
        threads.insert((pid, t), "global steps".into());
        events.push(Event {
            name: GLOBAL_SPAN.key,
            ph: "X",
            pid,
            tid: t,
            ts: Some(us(recv)),
            dur: Some(us(sent.saturating_sub(recv)).max(0.001)),
            cat: Some("stage"),
            id: None,
            bp: None,
            args: serde_json::json!({ "step": st.step, "count": st.count, "drones_mask": st.drones_mask }),
        });
        let joined = profile.step_frames(st, &by_capture);
        if let Some(hop) = profile.targets_hop_ns(st, &joined) {
            let h = tid(Process::Global, Kind::Hop, 0);
            threads.insert((pid, h), "hop in (targets)".into());
            events.push(Event {
                name: "hop.targets",
                ph: "X",
                pid,
                tid: h,
                ts: Some(us(recv - hop)),
                dur: Some(us(hop).max(0.001)),
                cat: Some("stage"),
                id: None,
                bp: None,
                args: serde_json::json!({ "step": st.step }),
            });
        }
        for k in joined {
            ends.insert(k, (mid(recv, sent), pid, t));
        }
    }
    for f in frames {
        let mut points: Vec<(f64, u32, u32)> = Vec::new();
        for s in SPANS
            .iter()
            .filter(|s| s.kind != Kind::Hop || s.process != Process::Global)
        {
            let (Some(a), Some(_)) = (f.trace.get(s.from), f.span_ns(s)) else {
                continue;
            };
            let Some(b) = f.trace.get(s.to) else { continue };
            let unit = s.process.unit(f.drone);
            let pid = pids.of(&unit);
            units.insert(pid, unit);
            let t = tid(s.process, s.kind, f.drone);
            let lane = match (s.kind, s.process.shared()) {
                (Kind::Hop, _) => "hop in".to_string(),
                (_, true) => format!("drone {}", f.drone),
                (_, false) => "work".to_string(),
            };
            let lane = match (s.kind, s.process.shared()) {
                (Kind::Hop, true) => format!("{lane} (drone {})", f.drone),
                _ => lane,
            };
            threads.insert((pid, t), lane);
            events.push(Event {
                name: s.key,
                ph: "X",
                pid,
                tid: t,
                ts: Some(us(a)),
                dur: Some(us(b - a).max(0.001)),
                cat: Some("stage"),
                id: None,
                bp: None,
                args: serde_json::json!({ "drone": f.drone, "seq": f.seq }),
            });
            points.push((mid(a, b), pid, t));
        }
        if let Some(&end) = ends.get(&(f.drone, f.seq)) {
            points.push(end);
        }
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        let id = (u64::from(f.drone) << 40) | f.seq;
        let n = points.len();
        if n < 2 {
            continue;
        }
        for (i, &(ts, pid, tid)) in points.iter().enumerate() {
            let (ph, bp) = match i {
                0 => ("s", None),
                i if i == n - 1 => ("f", Some("e")),
                _ => ("t", None),
            };
            events.push(Event {
                name: "frame",
                ph,
                pid,
                tid,
                ts: Some(ts),
                dur: None,
                cat: Some("frame"),
                id: Some(id),
                bp,
                args: serde_json::Value::Null,
            });
        }
    }
    let mut meta = Vec::new();
    for (pid, unit) in &units {
        meta.push(Event::meta("process_name", *pid, 0, unit.clone()));
    }
    for ((pid, tid), name) in &threads {
        meta.push(Event::meta("thread_name", *pid, *tid, name.clone()));
    }
    let n = meta.len() + events.len();
    let doc = serde_json::json!({
        "displayTimeUnit": "ms",
        "otherData": {
            "source": "skyweave profile",
            "clock": "CLOCK_MONOTONIC, microseconds",
        },
    });
    let mut out = std::io::BufWriter::new(out);
    // The events are written one by one: a whole document in memory would be twice the size.
    out.write_all(b"{\"traceEvents\":[\n")?;
    for (i, e) in meta.iter().chain(&events).enumerate() {
        if i > 0 {
            out.write_all(b",\n")?;
        }
        serde_json::to_writer(&mut out, e)?;
    }
    out.write_all(b"\n],")?;
    let tail = serde_json::to_string(&doc)?;
    out.write_all(&tail.as_bytes()[1..])?;
    out.flush()?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profiling::{Carrier, GlobalStep};
    use ipc_types::{Stage, Trace};

    #[test]
    fn a_frame_gives_a_slice_per_stage_and_one_flow_through_them() {
        let mut p = Profile::default();
        p.pids.insert("tracker-0".into(), 4242);
        let mut t = Trace::default();
        for (i, s) in Stage::ALL.iter().enumerate().take(12) {
            t.stamp(*s, 1_000_000 + i as u64 * 1_000);
        }
        p.add(Carrier::Tracks, 0, 5, &t);
        p.add_global(GlobalStep {
            step: 9,
            time_ns: 1_000_000,
            drones_mask: 1,
            count: 1,
            trace: {
                let mut g = Trace::default();
                g.stamp(Stage::Capture, 1_000_000);
                g.stamp(Stage::GlobalRecv, 1_050_000);
                g.stamp(Stage::GlobalSend, 1_060_000);
                g
            },
        });
        let mut buf = Vec::new();
        let n = write(&p, 10, &mut buf).expect("write");
        let v: serde_json::Value = serde_json::from_slice(&buf).expect("valid JSON");
        let ev = v["traceEvents"].as_array().expect("events");
        assert_eq!(ev.len(), n);
        let slices: Vec<&str> = ev
            .iter()
            .filter(|e| e["ph"] == "X")
            .filter_map(|e| e["name"].as_str())
            .collect();
        // Capture .. localizer.send of the stamps above: ingest, the frame hop, the detector's
        // five, the detections hop, the tracker, the tracks hop and the localizer; then the
        // global step.
        for k in [
            "ingest",
            "detector.inference",
            "tracker",
            "localizer",
            "global",
        ] {
            assert!(slices.contains(&k), "{k} missing from {slices:?}");
        }
        let flow: Vec<&str> = ev
            .iter()
            .filter(|e| e["cat"] == "frame")
            .filter_map(|e| e["ph"].as_str())
            .collect();
        assert_eq!(flow.first(), Some(&"s"));
        assert_eq!(flow.last(), Some(&"f"));
        // One flow point per slice of the frame and one at its global step (the targets hop
        // belongs to the step, not to one frame).
        assert_eq!(flow.len(), slices.len() - 1, "{flow:?} {slices:?}");
        // Every flow point lies inside a slice of its own thread (what it binds to).
        for f in ev.iter().filter(|e| e["cat"] == "frame") {
            let t = f["ts"].as_f64().expect("flow ts");
            assert!(
                ev.iter().any(|x| x["ph"] == "X"
                    && x["pid"] == f["pid"]
                    && x["tid"] == f["tid"]
                    && x["ts"].as_f64() <= Some(t)
                    && x["ts"].as_f64().zip(x["dur"].as_f64()).map(|(a, d)| a + d) >= Some(t)),
                "flow point {f} binds to no slice"
            );
        }
        let tracker = ev
            .iter()
            .find(|e| e["name"] == "tracker" && e["ph"] == "X")
            .expect("tracker slice");
        assert_eq!(tracker["pid"], 4242, "the real pid from health");
        assert_eq!(tracker["dur"], 1.0);
        assert!(
            ev.iter()
                .any(|e| e["ph"] == "M" && e["args"]["name"] == "tracker-0")
        );
    }
}
