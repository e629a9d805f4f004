//! The console's picture of the fabric, free of IPC: what each message becomes on the page
//! (JSON), the guidance state of each drone, camera footprints, global trails, service
//! health with rates and restarts, per-stage latency, and which drone sees a global track
//! best.

use std::collections::{BTreeMap, HashMap, VecDeque};

use ipc_types::camera::{CameraInfo, Pose};
use ipc_types::geometry::BoxPx;
use ipc_types::messages::{
    FollowStatus, GlobalTracks, GuidanceCommand, GuidanceMode, Health, Stage, Trace, TrackState,
    Tracks,
};
use serde_json::{Value, json};

/// Footprint corners further than this from the drone are cut back along the image edge
/// (a top edge near the horizon meets the ground kilometres away), m.
pub const FOOTPRINT_MAX_M: f64 = 120.0;

fn state_name(s: u32) -> &'static str {
    match TrackState::from_wire(s) {
        Some(TrackState::Tentative) => "tentative",
        Some(TrackState::Confirmed) => "confirmed",
        Some(TrackState::Lost) => "lost",
        None => "invalid",
    }
}

fn follow_name(s: u32) -> &'static str {
    match FollowStatus::from_wire(s) {
        Some(FollowStatus::Idle) => "idle",
        Some(FollowStatus::Following) => "following",
        Some(FollowStatus::Reacquiring) => "reacquiring",
        Some(FollowStatus::Lost) => "lost",
        None => "invalid",
    }
}

fn r2(v: f64) -> f64 {
    (v * 100.0).round() / 100.0
}

fn r1f(v: f32) -> f64 {
    (v as f64 * 10.0).round() / 10.0
}

/// The camera's footprint on the ground plane `z = ground_z`: the image corners top-left,
/// top-right, bottom-right, bottom-left, each where its ray meets the ground; a top corner
/// whose ray misses the ground or meets it beyond [`FOOTPRINT_MAX_M`] moves down its image
/// edge until it does not. `None` when even the bottom edge misses (camera above the horizon
/// or below the ground).
pub fn footprint(camera: &CameraInfo, pose: &Pose, ground_z: f64) -> Option<[[f64; 2]; 4]> {
    if !camera.is_valid() || !pose.is_finite() {
        return None;
    }
    let (w, h) = (camera.width as f64, camera.height as f64);
    let near = |u: f64, v: f64| {
        camera
            .ground_point(pose, u, v, ground_z)
            .filter(|p| ((p.x - pose.x).powi(2) + (p.y - pose.y).powi(2)).sqrt() <= FOOTPRINT_MAX_M)
    };
    let down_edge = |u: f64| {
        (0..=32)
            .map(|k| h * k as f64 / 32.0)
            .find_map(|v| near(u, v))
            .map(|p| [r2(p.x), r2(p.y)])
    };
    let bl = near(0.0, h)?;
    let br = near(w, h)?;
    Some([
        down_edge(0.0)?,
        down_edge(w)?,
        [r2(br.x), r2(br.y)],
        [r2(bl.x), r2(bl.y)],
    ])
}

/// What guidance does for a drone, as the page names it: `following` (the operator's
/// choice), `headless` (following the tracker's own pick, no operator choice in force),
/// `holding`, `searching`.
pub fn guidance_state(cmd: &GuidanceCommand, operator: Option<u64>) -> &'static str {
    match GuidanceMode::from_wire(cmd.mode) {
        Some(GuidanceMode::Follow) if operator.is_some_and(|t| t == cmd.target_id) => "following",
        Some(GuidanceMode::Follow) => "headless",
        Some(GuidanceMode::Hold) => "holding",
        Some(GuidanceMode::Search) => "searching",
        None => "invalid",
    }
}

/// `drone/{d}/tracks` as the page draws it over the feed, with the drone's pose and camera
/// footprint for the map.
pub fn tracks_json(t: &Tracks, ground_z: f64) -> Value {
    let o = &t.origin;
    let tracks: Vec<Value> = t
        .tracks
        .iter()
        .filter(|k| k.bbox.is_finite())
        // Coasting tracks (not seen this frame) are left out, except the followed one: the
        // page does not draw them, and they are most of a busy tracker's list.
        .filter(|k| {
            TrackState::from_wire(k.state) != Some(TrackState::Lost) || k.id == t.follow.followed_id
        })
        .map(|k| {
            json!({
                "id": k.id,
                "b": [r1f(k.bbox.x1), r1f(k.bbox.y1), r1f(k.bbox.x2), r1f(k.bbox.y2)],
                "s": state_name(k.state),
            })
        })
        .collect();
    json!({
        "t": "tracks",
        "drone": o.drone,
        "seq": o.seq,
        "w": o.camera.width,
        "h": o.camera.height,
        "pose": {"x": r2(o.pose.x), "y": r2(o.pose.y), "z": r2(o.pose.z), "yaw": r2(o.pose.yaw)},
        "footprint": footprint(&o.camera, &o.pose, ground_z),
        "follow": {
            "status": follow_name(t.follow.status),
            "followed": t.follow.followed_id,
            "candidate": t.follow.candidate_id,
        },
        "tracks": tracks,
    })
}

/// `drone/{d}/command` with the guidance state.
pub fn command_json(drone: u32, c: &GuidanceCommand, operator: Option<u64>) -> Value {
    let mode = match GuidanceMode::from_wire(c.mode) {
        Some(GuidanceMode::Follow) => "follow",
        Some(GuidanceMode::Hold) => "hold",
        Some(GuidanceMode::Search) => "search",
        None => "invalid",
    };
    json!({
        "t": "cmd",
        "drone": drone,
        "seq": c.origin.seq,
        "mode": mode,
        "target": c.target_id,
        "operator": operator,
        "state": guidance_state(c, operator),
        "v": [r2(c.vx), r2(c.vy), r2(c.vz)],
        "yaw_rate": r2(c.yaw_rate),
    })
}

/// Which drone sees a global track best, and through which of its tracks: among the
/// contributors whose track is in that drone's latest `tracks`, the one with the largest box
/// (nearest, least hidden); the first contributor when none is.
pub fn best_view(
    contributors: &[(u32, u64)],
    latest: &HashMap<u32, HashMap<u64, BoxPx>>,
) -> Option<(u32, u64)> {
    contributors
        .iter()
        .filter_map(|&(d, t)| {
            latest
                .get(&d)
                .and_then(|m| m.get(&t))
                .map(|b| (b.area(), d, t))
        })
        .max_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)))
        .map(|(_, d, t)| (d, t))
        .or_else(|| contributors.first().copied())
}

/// The global picture: the latest global tracks with their trails, and what
/// [`best_view`] needs.
#[derive(Debug, Default)]
pub struct Picture {
    trails: HashMap<u64, VecDeque<[f64; 2]>>,
    trail_len: usize,
    /// Global id -> its contributors (drone, per-drone track id), latest step.
    pub contributors: HashMap<u64, Vec<(u32, u64)>>,
    /// Drone -> its latest tracks' boxes by id.
    pub boxes: HashMap<u32, HashMap<u64, BoxPx>>,
    /// The operator's selection in force per drone (the latest on `drone/{d}/select`).
    pub operator: HashMap<u32, u64>,
}

impl Picture {
    pub fn new(trail_len: usize) -> Self {
        Self {
            trail_len,
            ..Default::default()
        }
    }

    pub fn tracks(&mut self, t: &Tracks) {
        let m = self.boxes.entry(t.origin.drone).or_default();
        m.clear();
        m.extend(t.tracks.iter().map(|k| (k.id, k.bbox)));
    }

    /// A selection seen on `drone/{d}/select` (0 = back to headless).
    pub fn selection(&mut self, drone: u32, track: u64) {
        if track == 0 {
            self.operator.remove(&drone);
        } else {
            self.operator.insert(drone, track);
        }
    }

    pub fn operator(&self, drone: u32) -> Option<u64> {
        self.operator.get(&drone).copied()
    }

    /// Takes one global step; returns its JSON (tracks with trails and the count).
    pub fn global(&mut self, g: &GlobalTracks) -> Value {
        self.contributors.clear();
        let mut seen = Vec::with_capacity(g.tracks.len());
        let mut tracks = Vec::with_capacity(g.tracks.len());
        for k in g
            .tracks
            .iter()
            .filter(|k| k.x.is_finite() && k.y.is_finite())
        {
            seen.push(k.global_id);
            let trail = self.trails.entry(k.global_id).or_default();
            trail.push_back([r2(k.x), r2(k.y)]);
            while trail.len() > self.trail_len.max(1) {
                trail.pop_front();
            }
            let contributors: Vec<(u32, u64)> = k
                .contributors
                .iter()
                .map(|c| (c.drone, c.track_id))
                .collect();
            tracks.push(json!({
                "id": k.global_id,
                "x": r2(k.x),
                "y": r2(k.y),
                "s": state_name(k.state),
                "drones": contributors.iter().map(|c| c.0).collect::<Vec<_>>(),
                "trail": trail,
            }));
            self.contributors.insert(k.global_id, contributors);
        }
        self.trails.retain(|id, _| seen.contains(id));
        json!({
            "t": "global",
            "step": g.step,
            "count": g.count,
            "drones_mask": g.drones_mask,
            "tracks": tracks,
        })
    }
}

/// Latency since capture at the stages the console sees, averaged over a window; a stage
/// without a message in the last window keeps its previous mean (a slow detector reports
/// less often than the health strip is sent).
#[derive(Debug, Default)]
pub struct Latency {
    sums: BTreeMap<&'static str, (f64, u64)>,
    last: BTreeMap<&'static str, Value>,
}

/// The stages whose stamps the console reads, in pipeline order.
pub const LATENCY_STAGES: [Stage; 7] = [
    Stage::IngestSend,
    Stage::DetectorRecv,
    Stage::DetectorSend,
    Stage::TrackerSend,
    Stage::LocalizerSend,
    Stage::GuidanceSend,
    Stage::GlobalSend,
];

impl Latency {
    /// Adds each stamped stage of `trace` (those in [`LATENCY_STAGES`] and in `stages`),
    /// measured from `capture_ns`.
    pub fn add(&mut self, trace: &Trace, capture_ns: u64, stages: &[Stage]) {
        if capture_ns == 0 {
            return;
        }
        for &s in stages {
            if let Some(t) = trace.get(s)
                && t >= capture_ns
            {
                let e = self.sums.entry(s.name()).or_default();
                e.0 += (t - capture_ns) as f64 / 1e6;
                e.1 += 1;
            }
        }
    }

    /// Mean ms since capture per stage over the window (or the last window that had one),
    /// and a new window.
    pub fn take(&mut self) -> Value {
        for (stage, (sum, n)) in std::mem::take(&mut self.sums) {
            let ms = (sum / n.max(1) as f64 * 10.0).round() / 10.0;
            self.last
                .insert(stage, json!({"stage": stage, "ms": ms, "n": n}));
        }
        let out = LATENCY_STAGES
            .iter()
            .filter_map(|s| self.last.get(s.name()).cloned());
        Value::Array(out.collect())
    }
}

/// Counters that count something lost (a drop, a gap, a timeout).
pub fn is_drop_counter(name: &str) -> bool {
    [
        "gap", "drop", "skipped", "stale", "missed", "timeout", "overflow",
    ]
    .iter()
    .any(|k| name.contains(k))
}

fn is_in_counter(name: &str) -> bool {
    name == "messages_in" || name == "frames_in" || name.ends_with("_received")
}

fn is_out_counter(name: &str) -> bool {
    name.ends_with("_out") || name == "frames_sent"
}

#[derive(Debug)]
struct Unit {
    last: Option<Health>,
    /// Local monotonic ns when the last heartbeat arrived.
    heard_ns: u64,
    restarts: u32,
    /// Counter sums of the heartbeat the rates were last taken from: (in, out, drops, its
    /// `now_ns`).
    prev: Option<(u64, u64, u64, u64)>,
    /// Rates between the last two heartbeats: (in, out, drops) per s. A report that finds
    /// no new heartbeat shows these again (reports come faster than heartbeats).
    rates: (f64, f64, f64),
}

/// Each watched service's health: up or down by heartbeat age, restarts (a new pid or start
/// time on its health topic), rates of its input and output counters, drops.
#[derive(Debug)]
pub struct HealthBoard {
    units: Vec<(String, Unit)>,
    down_after_ns: u64,
}

impl HealthBoard {
    pub fn new(units: &[String], down_after_ms: u64) -> Self {
        Self {
            units: units
                .iter()
                .map(|u| {
                    (
                        u.clone(),
                        Unit {
                            last: None,
                            heard_ns: 0,
                            restarts: 0,
                            prev: None,
                            rates: (0.0, 0.0, 0.0),
                        },
                    )
                })
                .collect(),
            down_after_ns: down_after_ms * 1_000_000,
        }
    }

    /// A heartbeat of unit number `i` heard at `now_ns`.
    pub fn heard(&mut self, i: usize, h: &Health, now_ns: u64) {
        let Some((_, u)) = self.units.get_mut(i) else {
            return;
        };
        if let Some(prev) = &u.last
            && (prev.pid != h.pid || prev.started_ns != h.started_ns)
        {
            u.restarts += 1;
            u.prev = None;
            u.rates = (0.0, 0.0, 0.0);
        }
        u.last = Some(*h);
        u.heard_ns = now_ns;
    }

    /// The strip as the page shows it, with the rates between its last two heartbeats.
    pub fn report(&mut self, now_ns: u64) -> Value {
        let down_after = self.down_after_ns;
        let services: Vec<Value> = self
            .units
            .iter_mut()
            .map(|(name, u)| {
                let Some(h) = &u.last else {
                    return json!({"name": name, "up": false, "seen": false, "restarts": 0});
                };
                let sum = |f: fn(&str) -> bool| -> u64 {
                    h.counters
                        .iter()
                        .filter(|c| f(c.name.as_str()))
                        .map(|c| c.value)
                        .sum()
                };
                let (cin, cout, drops) = (
                    sum(is_in_counter),
                    sum(is_out_counter),
                    sum(is_drop_counter),
                );
                let rate = |a: u64, b: u64, dt: u64| {
                    ((a.saturating_sub(b)) as f64 / (dt as f64 / 1e9) * 10.0).round() / 10.0
                };
                // Rates between heartbeats, by the heartbeats' own clock.
                let at = h.now_ns;
                match u.prev {
                    Some((pin, pout, pdrop, p_at)) if at > p_at => {
                        u.rates = (
                            rate(cin, pin, at - p_at),
                            rate(cout, pout, at - p_at),
                            rate(drops, pdrop, at - p_at),
                        );
                        u.prev = Some((cin, cout, drops, at));
                    }
                    Some(_) => {}
                    None => u.prev = Some((cin, cout, drops, at)),
                }
                let (rin, rout, rdrop) = u.rates;
                let up = now_ns.saturating_sub(u.heard_ns) <= down_after;
                json!({
                    "name": name,
                    "up": up,
                    "seen": true,
                    "pid": h.pid,
                    "restarts": u.restarts,
                    "uptime_s": (h.now_ns.saturating_sub(h.started_ns)) / 1_000_000_000,
                    "in_per_s": rin,
                    "out_per_s": rout,
                    "drops": drops,
                    "drops_per_s": rdrop,
                })
            })
            .collect();
        json!({"t": "health", "services": services})
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::fixed::FixedStr;
    use ipc_types::messages::{Contributor, Counter, GlobalTrack, Origin, Track};

    fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
        Pose {
            x,
            y,
            z,
            roll: 0.0,
            pitch: 0.0,
            yaw,
        }
    }

    #[test]
    fn footprint_is_a_trapezoid_ahead_of_the_drone_and_cut_at_range() {
        let cam = CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 53.2392f64.to_radians());
        // Facing east (+x) from 15 m: the footprint lies ahead (x > 0), the far edge wider.
        let f = footprint(&cam, &pose(0.0, 0.0, 15.0, 0.0), 0.0).unwrap();
        let (tl, tr, br, bl) = (f[0], f[1], f[2], f[3]);
        assert!(
            bl[0] > 0.0 && br[0] > 0.0 && tl[0] > bl[0] && tr[0] > br[0],
            "{f:?}"
        );
        // Image right is the drone's right: south (negative y) when facing east.
        assert!(br[1] < 0.0 && bl[1] > 0.0, "{f:?}");
        assert!(
            (tr[1] - tl[1]).abs() > (br[1] - bl[1]).abs(),
            "far edge wider: {f:?}"
        );
        for p in f {
            assert!((p[0].powi(2) + p[1].powi(2)).sqrt() <= FOOTPRINT_MAX_M + 0.01);
        }
        // Looking at the horizon: the top edge is cut back, the bottom still meets the ground.
        let cam = CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 85f64.to_radians());
        let f = footprint(&cam, &pose(0.0, 0.0, 15.0, 0.0), 0.0).unwrap();
        assert!(f[0][0] <= FOOTPRINT_MAX_M && f[0][0] > f[3][0], "{f:?}");
        // Below the ground plane: no footprint.
        assert!(footprint(&cam, &pose(0.0, 0.0, -1.0, 0.0), 0.0).is_none());
    }

    fn cmd(mode: GuidanceMode, target: u64) -> GuidanceCommand {
        GuidanceCommand {
            mode: mode as u32,
            target_id: target,
            ..Default::default()
        }
    }

    #[test]
    fn guidance_state_tells_the_operators_choice_from_headless() {
        assert_eq!(
            guidance_state(&cmd(GuidanceMode::Follow, 4), Some(4)),
            "following"
        );
        assert_eq!(
            guidance_state(&cmd(GuidanceMode::Follow, 4), None),
            "headless"
        );
        // A selection the tracker did not take (a restarted tracker ignores old ones).
        assert_eq!(
            guidance_state(&cmd(GuidanceMode::Follow, 4), Some(9)),
            "headless"
        );
        assert_eq!(
            guidance_state(&cmd(GuidanceMode::Hold, 0), Some(9)),
            "holding"
        );
        assert_eq!(
            guidance_state(&cmd(GuidanceMode::Search, 0), None),
            "searching"
        );
        let mut bad = cmd(GuidanceMode::Follow, 1);
        bad.mode = 77;
        assert_eq!(guidance_state(&bad, None), "invalid");
    }

    #[test]
    fn best_view_is_the_largest_box_among_the_contributors() {
        let mut latest = HashMap::new();
        latest.insert(0, HashMap::from([(5, BoxPx::new(0.0, 0.0, 10.0, 20.0))]));
        latest.insert(2, HashMap::from([(7, BoxPx::new(0.0, 0.0, 30.0, 60.0))]));
        assert_eq!(best_view(&[(0, 5), (2, 7)], &latest), Some((2, 7)));
        // Drone 2's track is gone from its latest tracks: drone 0.
        assert_eq!(best_view(&[(0, 5), (2, 8)], &latest), Some((0, 5)));
        assert_eq!(best_view(&[(3, 1)], &latest), Some((3, 1)));
        assert_eq!(best_view(&[], &latest), None);
    }

    #[test]
    fn trails_grow_to_their_length_and_go_with_their_track() {
        let mut p = Picture::new(3);
        let step = |p: &mut Picture, ids: &[u64], x: f64| {
            let mut g = GlobalTracks::default();
            for &id in ids {
                let mut k = GlobalTrack {
                    global_id: id,
                    x,
                    y: 1.0,
                    state: TrackState::Confirmed as u32,
                    ..Default::default()
                };
                k.contributors.push(Contributor {
                    drone: 1,
                    _reserved: 0,
                    track_id: id + 10,
                });
                g.tracks.push(k);
            }
            g.count = ids.len() as u32;
            p.global(&g)
        };
        for x in 0..5 {
            step(&mut p, &[1, 2], x as f64);
        }
        let v = step(&mut p, &[2], 5.0);
        assert_eq!(v["count"], 1);
        assert_eq!(
            v["tracks"][0]["trail"],
            json!([[3.0, 1.0], [4.0, 1.0], [5.0, 1.0]])
        );
        assert_eq!(p.contributors.get(&2), Some(&vec![(1, 12)]));
        assert!(!p.contributors.contains_key(&1));
        let v = step(&mut p, &[1], 6.0);
        assert_eq!(
            v["tracks"][0]["trail"],
            json!([[6.0, 1.0]]),
            "a new trail for id 1"
        );
    }

    fn health(pid: u32, started: u64, now: u64, messages_in: u64, gap: u64) -> Health {
        let mut h = Health {
            service: FixedStr::new("tracker-0"),
            pid,
            started_ns: started,
            now_ns: now,
            ..Default::default()
        };
        for (n, v) in [
            ("messages_in", messages_in),
            ("tracks_out", messages_in),
            ("messages_gap", gap),
        ] {
            h.counters.push(Counter {
                name: FixedStr::new(n),
                value: v,
            });
        }
        h
    }

    #[test]
    fn health_board_shows_rates_restarts_and_down() {
        let s = 1_000_000_000u64;
        let mut b = HealthBoard::new(&["tracker-0".into(), "ingest".into()], 1500);
        b.heard(0, &health(10, 1, s, 0, 0), s);
        let r = b.report(s);
        assert_eq!(r["services"][0]["up"], true);
        assert_eq!(r["services"][1]["seen"], false);
        b.heard(0, &health(10, 1, 3 * s, 60, 2), 3 * s);
        let r = b.report(3 * s);
        assert_eq!(r["services"][0]["in_per_s"], 30.0);
        assert_eq!(r["services"][0]["out_per_s"], 30.0);
        assert_eq!(r["services"][0]["drops"], 2);
        assert_eq!(r["services"][0]["restarts"], 0);
        // A report before the next heartbeat shows the same rates, not 0/s.
        let r = b.report(3 * s + s / 4);
        assert_eq!(r["services"][0]["in_per_s"], 30.0);
        // Silent for 2 s: down. Then a new pid: one restart, up again.
        assert_eq!(b.report(5 * s)["services"][0]["up"], false);
        b.heard(0, &health(11, 6 * s, 6 * s, 3, 0), 6 * s);
        let r = b.report(6 * s);
        assert_eq!(r["services"][0]["up"], true);
        assert_eq!(r["services"][0]["restarts"], 1);
        assert_eq!(r["services"][0]["pid"], 11);
    }

    #[test]
    fn latency_averages_each_stage_since_capture() {
        let mut l = Latency::default();
        for d in [10u64, 30] {
            let mut t = Trace::default();
            t.stamp(Stage::Capture, 1_000);
            t.stamp(Stage::TrackerSend, 1_000 + d * 1_000_000);
            l.add(&t, 1_000, &[Stage::TrackerSend, Stage::GuidanceSend]);
        }
        let tracker = json!({"stage": "tracker.send", "ms": 20.0, "n": 2});
        assert_eq!(l.take(), json!([tracker]));
        // No message this window: the last mean stays; a new stage joins in pipeline order.
        assert_eq!(l.take(), json!([tracker]));
        let mut t = Trace::default();
        t.stamp(Stage::GuidanceSend, 1_000 + 5_000_000);
        l.add(&t, 1_000, &[Stage::GuidanceSend]);
        let guidance = json!({"stage": "guidance.send", "ms": 5.0, "n": 1});
        assert_eq!(l.take(), json!([tracker, guidance]));
    }

    #[test]
    fn tracks_json_carries_boxes_follow_state_and_footprint() {
        let mut t = Tracks {
            origin: Origin {
                drone: 3,
                seq: 8,
                pose: pose(1.0, 2.0, 15.0, 0.5),
                camera: CameraInfo::from_hfov(640, 360, 1.5, 0.9),
                ..Default::default()
            },
            ..Default::default()
        };
        t.follow.status = FollowStatus::Following as u32;
        t.follow.followed_id = 4;
        t.tracks.push(Track {
            id: 4,
            bbox: BoxPx::new(10.0, 20.0, 30.5, 80.25),
            state: TrackState::Confirmed as u32,
            ..Default::default()
        });
        t.tracks.push(Track {
            id: 5,
            bbox: BoxPx::new(f32::NAN, 0.0, 1.0, 1.0),
            ..Default::default()
        });
        for (id, state) in [(6, TrackState::Lost), (4, TrackState::Lost)] {
            t.tracks.push(Track {
                id,
                bbox: BoxPx::new(1.0, 1.0, 5.0, 9.0),
                state: state as u32,
                ..Default::default()
            });
        }
        let v = tracks_json(&t, 0.0);
        assert_eq!(v["drone"], 3);
        // The NaN box and the coasting 6 are left out; the followed 4, coasting, stays.
        let ids: Vec<_> = v["tracks"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|k| k["id"].clone())
            .collect();
        assert_eq!(ids, vec![json!(4), json!(4)], "{v}");
        assert_eq!(v["tracks"][0]["b"], json!([10.0, 20.0, 30.5, 80.3]));
        assert_eq!(v["follow"]["followed"], 4);
        assert_eq!(v["follow"]["status"], "following");
        assert!(v["footprint"].is_array());
    }
}
