//! Bad input never crashes anything (issue 12, section 4).
//!
//! - Property tests of every service's input handler (tracker, localizer, guidance, global
//!   tracker) on streams of messages with faults injected: NaN and infinite poses, bad
//!   cameras, boxes inverted or outside the frame, list lengths over capacity, stale and
//!   repeated sequence numbers. Each fault is refused with its `Rejected` kind or dropped
//!   and counted; nothing panics; what passes comes out finite.
//! - The config loader and every service's section on arbitrary text and on the shipped
//!   configs with one value replaced: never a panic, and every error names `file:line` or
//!   `section.key`.
//! - Real processes: a `/dev/shm` too small (a 2 MiB tmpfs in a private mount namespace),
//!   a model file missing, truncated or of the wrong shape, and a config edited to a bad
//!   value under a running `skyweave up`.
//!
//! Property tests run from a fixed seed unless `PROPTEST_RNG_SEED` is set ([`prop_config`]).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use ipc_types::messages::{Detection, FollowStatus, MAX_TRACKS};
use ipc_types::{
    BoxPx, CameraInfo, DeploymentConfig, Detections, FixedList, Origin, Pose, Rejected, Target,
    TargetSelection, Targets, Track, TrackState, Tracks,
};
use proptest::prelude::*;
use proptest::test_runner::{RngSeed, TestCaseError, TestRunner};
use skyweave_tests::fabric::{Exit, command, run_to_exit};
use skyweave_tests::proc::{Namespace, Proc, bin, repo};

// ---------------------------------------------------------------------------------------
// Shared strategies

/// The seed every run uses unless `PROPTEST_RNG_SEED` says otherwise.
const SEED: u64 = 0x0012_0004;

/// `cases` cases from a fixed seed (or `PROPTEST_RNG_SEED`), no failure files.
fn prop_config(cases: u32) -> ProptestConfig {
    let default = ProptestConfig::default();
    ProptestConfig {
        cases,
        rng_seed: match default.rng_seed {
            RngSeed::Random => RngSeed::Fixed(SEED),
            fixed => fixed,
        },
        failure_persistence: None,
        ..default
    }
}

const W: u32 = 640;
const H: u32 = 360;

fn camera() -> CameraInfo {
    CameraInfo::from_hfov(W, H, 90f64.to_radians(), 53.2392f64.to_radians())
}

/// A value that is not a finite number.
fn non_finite() -> impl Strategy<Value = f64> {
    prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)]
}

/// A drone somewhere over the scene, looking at the ground.
fn good_pose() -> impl Strategy<Value = Pose> {
    (-50.0f64..50.0, -50.0f64..50.0, 5.0f64..60.0, -3.2f64..3.2).prop_map(|(x, y, z, yaw)| Pose {
        x,
        y,
        z,
        yaw,
        ..Pose::default()
    })
}

/// A box wholly inside the 640x360 frame.
fn box_inside() -> impl Strategy<Value = BoxPx> {
    (0.0f32..600.0, 0.0f32..320.0, 4.0f32..40.0, 4.0f32..40.0)
        .prop_map(|(x, y, w, h)| BoxPx::new(x, y, x + w, y + h))
}

/// A box that is not finite or is inverted.
fn box_invalid() -> impl Strategy<Value = BoxPx> {
    (box_inside(), 0usize..5).prop_map(|(b, how)| match how {
        0 => BoxPx::new(f32::NAN, b.y1, b.x2, b.y2),
        1 => BoxPx::new(b.x1, b.y1, f32::INFINITY, b.y2),
        2 => BoxPx::new(b.x2, b.y1, b.x1, b.y2),
        3 => BoxPx::new(b.x1, b.y2, b.x2, b.y1),
        _ => BoxPx::new(b.x1, b.y1, b.x1, b.y2),
    })
}

/// A box wholly outside the frame, or absurdly far beyond it.
fn box_outside() -> impl Strategy<Value = BoxPx> {
    (box_inside(), 0usize..5).prop_map(|(b, how)| match how {
        0 => BoxPx::new(b.x1 + 700.0, b.y1, b.x2 + 700.0, b.y2),
        1 => BoxPx::new(b.x1 - 700.0, b.y1, b.x2 - 700.0, b.y2),
        2 => BoxPx::new(b.x1, b.y1 + 400.0, b.x2, b.y2 + 400.0),
        3 => BoxPx::new(b.x1, -1e9, b.x2, -1e8),
        _ => BoxPx::new(-3e38, b.y1, 3e38, b.y2),
    })
}

/// Writes `len` into the length field of `list`, as a corrupt sender could.
fn set_raw_len<T: Copy, const N: usize>(list: &mut FixedList<T, N>, len: u32) {
    // SAFETY: `FixedList` is `#[repr(C)]` with its `u32` length first; any value is a valid
    // length field (reads clamp it to the capacity).
    unsafe { std::ptr::write((list as *mut FixedList<T, N>).cast::<u32>(), len) }
}

/// What one message of a fuzzed stream carries.
#[derive(Debug, Clone)]
enum Fault {
    /// A good message.
    None,
    /// From another drone.
    WrongDrone(u32),
    /// A list length over capacity.
    CorruptLen(u32),
    /// The last message's sequence number and capture time again.
    Repeat,
    /// A sequence number and capture time before the last one's.
    Stale(u64),
    /// One number of the pose is not finite.
    BadPose(usize, f64),
    /// A camera with a bad intrinsic (or no frame size).
    BadCamera(usize),
    /// Some boxes not finite or inverted (dropped and counted, the rest used).
    BadBoxes(Vec<BoxPx>),
    /// Some boxes outside the frame (dropped and counted).
    OutsideBoxes(Vec<BoxPx>),
}

fn fault() -> impl Strategy<Value = Fault> {
    prop_oneof![
        6 => Just(Fault::None),
        1 => (0u32..1000).prop_filter("another drone", |d| *d != 1).prop_map(Fault::WrongDrone),
        1 => prop_oneof![Just(u32::MAX), 257u32..100_000].prop_map(Fault::CorruptLen),
        1 => Just(Fault::Repeat),
        1 => (1u64..1000).prop_map(Fault::Stale),
        1 => (0usize..6, non_finite()).prop_map(|(i, v)| Fault::BadPose(i, v)),
        1 => (0usize..5).prop_map(Fault::BadCamera),
        1 => prop::collection::vec(box_invalid(), 1..4).prop_map(Fault::BadBoxes),
        1 => prop::collection::vec(box_outside(), 1..4).prop_map(Fault::OutsideBoxes),
    ]
}

/// One step of a fuzzed stream: its fault, the drone's pose and the good boxes.
fn steps() -> impl Strategy<Value = Vec<(Fault, Pose, Vec<BoxPx>)>> {
    prop::collection::vec(
        (
            fault(),
            good_pose(),
            prop::collection::vec(box_inside(), 0..6),
        ),
        1..30,
    )
}

/// The origin of message `i` of drone 1 (seq and capture time advancing), as `fault` makes
/// it; `last` is the previous good `(seq, capture_ns)`.
fn origin(fault: &Fault, pose: Pose, seq: u64, last: (u64, u64)) -> Origin {
    let mut o = Origin {
        drone: 1,
        seq,
        capture_ns: 1_000_000_000 + seq * 33_000_000,
        pose,
        camera: camera(),
        ..Origin::default()
    };
    match *fault {
        Fault::WrongDrone(d) => o.drone = d,
        Fault::Repeat => (o.seq, o.capture_ns) = last,
        Fault::Stale(k) => {
            o.seq = last.0.saturating_sub(k);
            o.capture_ns = last.1.saturating_sub(k * 33_000_000);
        }
        Fault::BadPose(i, v) => {
            let f = [
                &mut o.pose.x,
                &mut o.pose.y,
                &mut o.pose.z,
                &mut o.pose.roll,
                &mut o.pose.pitch,
                &mut o.pose.yaw,
            ];
            *f.into_iter().nth(i).expect("six numbers") = v;
        }
        Fault::BadCamera(i) => match i {
            0 => o.camera.fx = f64::NAN,
            1 => o.camera.fy = -1.0,
            2 => o.camera.cx = f64::INFINITY,
            3 => o.camera.mount = 99,
            _ => (o.camera.width, o.camera.height) = (0, 0),
        },
        _ => {}
    }
    o
}

fn boxes_of(fault: &Fault, good: &[BoxPx]) -> (Vec<BoxPx>, usize, usize) {
    let mut all = good.to_vec();
    let (mut invalid, mut outside) = (0, 0);
    match fault {
        Fault::BadBoxes(b) => {
            invalid = b.len();
            all.extend(b);
        }
        Fault::OutsideBoxes(b) => {
            outside = b.len();
            all.extend(b);
        }
        _ => {}
    }
    (all, invalid, outside)
}

fn check_err(got: &Rejected, kinds: &[&str]) -> Result<(), TestCaseError> {
    prop_assert!(
        kinds.contains(&got.kind()),
        "refused as {} ({got}), expected one of {kinds:?}",
        got.kind()
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The tracker

fn drone_tracker() -> tracker::DroneTracker {
    tracker::DroneTracker::new(tracker::ServiceSettings {
        drone: 1,
        preset: tracker::Preset::Paper,
        follow: tracker::FollowMode::First,
        nominal_dt_s: 1.0 / 30.0,
        frame_w: W,
        frame_h: H,
        started_ns: 1_000,
    })
}

proptest! {
    #![proptest_config(prop_config(128))]

    /// A stream of detections with faults: each fault is refused with its kind (wrong
    /// drone, corrupt list, duplicate, out of order) or its boxes dropped and counted;
    /// good messages pass; every published track box is finite.
    #[test]
    fn the_tracker_refuses_or_drops_every_fault_and_takes_the_rest(steps in steps()) {
        let mut t = drone_tracker();
        let mut out = Box::<Tracks>::default();
        let mut last: Option<(u64, u64)> = None;
        let mut counters = ipc_types::Counters::default();
        let mut want_counted = (0u64, 0u64);
        for (i, (fault, pose, good)) in steps.iter().enumerate() {
            let seq = 10 + i as u64;
            let mut det = Box::<Detections>::default();
            det.origin = origin(fault, *pose, seq, last.unwrap_or((seq, 0)));
            let (boxes, invalid, outside) = boxes_of(fault, good);
            for b in &boxes {
                det.detections.push(Detection { bbox: *b, score: 0.9, class_id: 0 });
            }
            if let Fault::CorruptLen(n) = fault {
                set_raw_len(&mut det.detections, *n);
            }
            let r = t.process(&det, &mut out);
            match (fault, last) {
                (Fault::WrongDrone(_), _) => check_err(&r.unwrap_err(), &["wrong_drone"])?,
                (Fault::CorruptLen(_), _) => check_err(&r.unwrap_err(), &["corrupt_list"])?,
                (Fault::Repeat, Some(_)) => check_err(&r.unwrap_err(), &["duplicate_seq"])?,
                (Fault::Stale(_), Some(_)) => {
                    check_err(&r.unwrap_err(), &["out_of_order", "duplicate_seq"])?
                }
                _ => {
                    // The tracker neither needs the pose nor the intrinsics (the localizer
                    // refuses those): the frame is taken, its bad boxes counted.
                    let p = r.map_err(|e| TestCaseError::fail(format!("refused {fault:?}: {e}")))?;
                    // (A message without a frame size is judged by the config's, the same.)
                    prop_assert_eq!(p.invalid_boxes, invalid, "{:?}", fault);
                    prop_assert_eq!(p.outside_frame, outside, "{:?}", fault);
                    p.count(&mut counters);
                    want_counted.0 += invalid as u64;
                    want_counted.1 += outside as u64;
                    last = Some((det.origin.seq, det.origin.capture_ns));
                    prop_assert!(out.tracks.len() <= MAX_TRACKS);
                    for tr in out.tracks.iter() {
                        prop_assert!(tr.bbox.is_finite(), "track {tr:?}");
                        prop_assert!(tr.vx.is_finite() && tr.vy.is_finite(), "track {tr:?}");
                    }
                }
            }
        }
        // Every dropped box is in the health counters, under its kind.
        let counted = |k| counters.value(k).unwrap_or(0);
        prop_assert_eq!((counted("invalid_box"), counted("box_outside_frame")), want_counted);
    }

    /// Selections of another drone or made before the tracker started are refused; the
    /// rest are taken.
    #[test]
    fn the_tracker_refuses_foreign_and_stale_selections(
        drone in prop_oneof![Just(1u32), any::<u32>()],
        time_ns in prop_oneof![0u64..1_000, 1_000u64..u64::MAX],
        track_id in any::<u64>(),
    ) {
        let mut t = drone_tracker();
        let r = t.select(&TargetSelection { drone, track_id, time_ns, ..Default::default() });
        match r {
            Ok(()) => prop_assert!(drone == 1 && time_ns >= 1_000),
            Err(e) if drone != 1 => check_err(&e, &["select_wrong_drone"])?,
            Err(e) => {
                prop_assert!(time_ns < 1_000);
                check_err(&e, &["select_stale"])?
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The localizer

fn tracks_message(o: Origin, boxes: &[BoxPx]) -> Box<Tracks> {
    let mut m = Box::<Tracks>::default();
    m.origin = o;
    for (i, b) in boxes.iter().enumerate() {
        m.tracks.push(Track {
            id: i as u64 + 1,
            bbox: *b,
            state: TrackState::Confirmed as u32,
            frames_since_update: 0,
            ..Track::default()
        });
    }
    m
}

proptest! {
    #![proptest_config(prop_config(128))]

    /// Tracks with faults: a bad pose, camera, drone or list refuses the message; bad and
    /// outside boxes are dropped and counted; every track of a taken message is accounted
    /// for (a target, or a counted refusal) and every target is finite.
    #[test]
    fn the_localizer_refuses_or_drops_every_fault(steps in steps()) {
        let loc = localizer::Localizer::new(1, localizer::Settings::default());
        let mut out = Box::<Targets>::default();
        for (i, (fault, pose, good)) in steps.iter().enumerate() {
            let seq = 10 + i as u64;
            let (boxes, invalid, outside) = boxes_of(fault, good);
            let mut m = tracks_message(origin(fault, *pose, seq, (seq, 0)), &boxes);
            if let Fault::CorruptLen(n) = fault {
                set_raw_len(&mut m.tracks, *n);
            }
            let r = loc.process(&m, &mut out);
            match fault {
                Fault::WrongDrone(_) => check_err(&r.unwrap_err(), &["wrong_drone"])?,
                Fault::CorruptLen(_) => check_err(&r.unwrap_err(), &["corrupt_list"])?,
                Fault::BadPose(..) => check_err(&r.unwrap_err(), &["invalid_pose"])?,
                Fault::BadCamera(_) => check_err(&r.unwrap_err(), &["invalid_camera"])?,
                _ => {
                    // Sequence numbers are not the localizer's to judge (it keeps no state).
                    let p = r.map_err(|e| TestCaseError::fail(format!("refused {fault:?}: {e}")))?;
                    // Boxes outside the frame are coasting predictions to the localizer:
                    // localized, or refused as beyond the horizon or grazing, or invalid
                    // when their foot point is not a number.
                    prop_assert!(p.invalid_boxes >= invalid);
                    prop_assert!(p.invalid_boxes <= invalid + outside);
                    let accounted = p.targets + p.horizon as usize + p.grazing as usize
                        + p.invalid_boxes + p.not_above_ground + p.overflow;
                    prop_assert_eq!(accounted, boxes.len());
                    for t in out.targets.iter() {
                        prop_assert!(
                            [t.x, t.y, t.z].iter().chain(&t.cov).all(|v| v.is_finite()),
                            "target {t:?}"
                        );
                    }
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Guidance

proptest! {
    #![proptest_config(prop_config(128))]

    /// Tracks with faults: refused with their kind (wrong drone, corrupt list, bad pose,
    /// no frame size, unknown follow status, a capture not after the last one); the rest
    /// give finite commands.
    #[test]
    fn guidance_refuses_every_fault_and_commands_stay_finite(
        steps in steps(),
        status in prop::collection::vec(prop_oneof![8 => 0u32..4, 1 => 4u32..u32::MAX], 30),
        followed in prop::collection::vec(0u64..4, 30),
    ) {
        let cfg = guidance::GuidanceConfig::default();
        let mut g = guidance::Guidance::new(1, &cfg);
        let mut out = ipc_types::GuidanceCommand::default();
        let mut last: Option<(u64, u64)> = None;
        for (i, (fault, pose, good)) in steps.iter().enumerate() {
            let seq = 10 + i as u64;
            let (boxes, _, _) = boxes_of(fault, good);
            let mut m = tracks_message(origin(fault, *pose, seq, last.unwrap_or((seq, 0))), &boxes);
            m.follow.status = status[i];
            m.follow.followed_id = followed[i];
            if let Some(b) = boxes.get(followed[i].saturating_sub(1) as usize) {
                m.follow.last_box = *b;
            }
            if let Fault::CorruptLen(n) = fault {
                set_raw_len(&mut m.tracks, *n);
            }
            let r = g.process(&m, &mut out);
            match (fault, last) {
                (Fault::WrongDrone(_), _) => check_err(&r.unwrap_err(), &["wrong_drone"])?,
                (Fault::CorruptLen(_), _) => check_err(&r.unwrap_err(), &["corrupt_list"])?,
                (Fault::BadPose(..), _) => check_err(&r.unwrap_err(), &["invalid_pose"])?,
                (Fault::BadCamera(4), _) => check_err(&r.unwrap_err(), &["invalid_camera"])?,
                _ if FollowStatus::from_wire(status[i]).is_none() => {
                    check_err(&r.unwrap_err(), &["invalid_follow_status"])?
                }
                (Fault::Repeat | Fault::Stale(_), Some(_)) => {
                    check_err(&r.unwrap_err(), &["not_newer"])?
                }
                _ => {
                    r.map_err(|e| TestCaseError::fail(format!("refused {fault:?}: {e}")))?;
                    last = Some((m.origin.seq, m.origin.capture_ns));
                    prop_assert!(
                        [out.vx, out.vy, out.vz, out.yaw_rate].iter().all(|v| v.is_finite()),
                        "command {out:?} from {fault:?}"
                    );
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The global tracker

proptest! {
    #![proptest_config(prop_config(96))]

    /// Targets of two drones with faults: another drone's, a corrupt list or a bad pose is
    /// refused with its kind; non-finite targets are skipped and counted; the published
    /// world tracks stay finite.
    #[test]
    fn the_global_tracker_refuses_every_fault_and_stays_finite(
        steps in steps(),
        slots in prop::collection::vec(0usize..2, 30),
        xy in prop::collection::vec((-20.0f64..20.0, -20.0f64..20.0), 30),
        bad_target in prop::collection::vec(prop_oneof![4 => Just(None), 1 => non_finite().prop_map(Some)], 30),
    ) {
        let cfg = DeploymentConfig::parse(
            "[[drone]]\nid = 1\nstart = [0.0, 0.0, 10.0]\n[[drone]]\nid = 2\nstart = [5.0, 0.0, 10.0]\n",
            "fuzz.toml",
        ).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let settings = global_tracker::ServiceSettings::from_config(&cfg)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let mut c = ipc_types::Counters::default();
        let mut g = global_tracker::GlobalService::new(settings, &mut c);
        let mut finite = true;
        let mut publish = |s: &global_tracker::Step, c: &mut ipc_types::Counters| {
            let mut out = Box::<ipc_types::GlobalTracks>::default();
            s.write(&mut out, c);
            finite &= out.tracks.iter().all(|t| {
                [t.x, t.y, t.vx, t.vy].iter().chain(&t.cov).all(|v| v.is_finite())
            });
        };
        let mut skipped_want = 0u64;
        for (i, (fault, pose, _)) in steps.iter().enumerate() {
            let slot = slots[i];
            let seq = 10 + i as u64;
            let mut m = Box::<Targets>::default();
            m.origin = origin(fault, *pose, seq, (seq, 0));
            if !matches!(fault, Fault::WrongDrone(_)) {
                m.origin.drone = slot as u32 + 1;
            }
            let (x, y) = xy[i];
            let v = bad_target[i];
            m.targets.push(Target {
                track_id: 1,
                x: v.unwrap_or(x),
                y,
                cov: [0.04, 0.0, 0.0, 0.04],
                track_state: TrackState::Confirmed as u32,
                ..Target::default()
            });
            if let Fault::CorruptLen(n) = fault {
                set_raw_len(&mut m.targets, *n);
            }
            let now = 1_000_000_000 + i as u64 * 40_000_000;
            let r = g.on_targets(slot, &m, now, &mut c, &mut publish);
            match fault {
                Fault::WrongDrone(d) if *d != slot as u32 + 1 => {
                    check_err(&r.unwrap_err(), &["wrong_drone"])?
                }
                Fault::CorruptLen(_) => check_err(&r.unwrap_err(), &["corrupt_list"])?,
                Fault::BadPose(..) => check_err(&r.unwrap_err(), &["invalid_pose"])?,
                _ => {
                    r.map_err(|e| TestCaseError::fail(format!("refused {fault:?}: {e}")))?;
                    skipped_want += v.is_some() as u64;
                }
            }
            g.on_tick(now + 20_000_000, &mut c, &mut publish);
        }
        g.on_tick(u64::MAX / 2, &mut c, &mut publish);
        prop_assert!(finite, "a published world track is not finite");
        // A stored message can be replaced before its step fuses: at most the sent ones.
        prop_assert!(c.value("targets_skipped").unwrap_or(0) <= skipped_want);
    }
}

// ---------------------------------------------------------------------------------------
// The config loader and every section

/// The shipped deployments: `configs/` and its scenarios, and the tests' configs.
fn shipped_configs() -> Vec<PathBuf> {
    let mut out = Vec::new();
    for dir in ["configs", "configs/scenarios", "tests/configs"] {
        if let Ok(rd) = std::fs::read_dir(repo().join(dir)) {
            for e in rd.flatten() {
                let p = e.path();
                if p.extension().is_some_and(|x| x == "toml") {
                    out.push(p);
                }
            }
        }
    }
    out.sort();
    assert!(out.len() >= 3, "shipped configs not found: {out:?}");
    out
}

/// Every section of `cfg`, as `skyweave check` reads them.
fn all_sections(cfg: &DeploymentConfig) -> Result<(), ipc_types::config::ConfigError> {
    cfg.section::<detector::DetectorConfig>()?;
    cfg.section::<localizer::Settings>()?;
    cfg.section::<guidance::GuidanceConfig>()?;
    cfg.section::<global_tracker::GlobalConfig>()?;
    cfg.section::<ingest::IngestConfig>()?;
    cfg.section::<sim::SimConfig>()?;
    Ok(())
}

/// The error names the file with its line (what does not parse, an unknown key, a wrong
/// type) or the file and a `section.key` (what a range check refuses).
fn names_where(e: &ipc_types::config::ConfigError, file: &str) -> Result<(), TestCaseError> {
    let text = e.to_string();
    prop_assert!(text.starts_with(file), "{text}");
    if let Some(at) = e.file.strip_prefix(file).and_then(|r| r.strip_prefix(':')) {
        let line = at.split(':').next().and_then(|l| l.parse::<usize>().ok());
        prop_assert!(line.is_some_and(|l| l >= 1), "no line in {text:?}");
    } else {
        prop_assert_eq!(&e.file, file);
        let key_ok = !e.key.is_empty()
            && e.key
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_.[]".contains(c))
            && e.key.chars().next().is_some_and(|c| c.is_ascii_lowercase());
        prop_assert!(key_ok, "no section.key in {text:?}");
    }
    prop_assert!(!e.problem.is_empty(), "{text}");
    Ok(())
}

/// A replacement for one value of a config.
fn bad_value() -> impl Strategy<Value = toml::Value> {
    use toml::Value;
    prop_oneof![
        Just(Value::Float(f64::NAN)),
        Just(Value::Float(f64::INFINITY)),
        Just(Value::Float(f64::NEG_INFINITY)),
        Just(Value::Float(-1.0)),
        Just(Value::Integer(-1)),
        Just(Value::Integer(0)),
        Just(Value::Integer(i64::MAX)),
        Just(Value::Integer(i64::MIN)),
        (-1e12f64..1e12).prop_map(Value::Float),
        any::<i64>().prop_map(Value::Integer),
        "[a-z/._ -]{0,12}".prop_map(Value::String),
        any::<bool>().prop_map(Value::Boolean),
        Just(Value::Array(vec![])),
        Just(Value::Table(toml::Table::new())),
    ]
}

/// Paths of every leaf value of `v` (table keys and array indices).
fn leaves(v: &toml::Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                path.push(k.clone());
                leaves(x, path, out);
                path.pop();
            }
        }
        toml::Value::Array(a) if !a.is_empty() => {
            for (i, x) in a.iter().enumerate() {
                path.push(i.to_string());
                leaves(x, path, out);
                path.pop();
            }
        }
        _ => out.push(path.clone()),
    }
}

fn replace(v: &mut toml::Value, path: &[String], with: toml::Value) {
    let Some((first, rest)) = path.split_first() else {
        *v = with;
        return;
    };
    let next = match v {
        toml::Value::Table(t) => t.get_mut(first),
        toml::Value::Array(a) => first.parse::<usize>().ok().and_then(|i| a.get_mut(i)),
        _ => None,
    };
    if let Some(n) = next {
        replace(n, rest, with);
    }
}

/// Parses `text` as file `file` and reads every section; any error must say where.
fn load_everything(text: &str, file: &str) -> Result<(), TestCaseError> {
    match DeploymentConfig::parse(text, file) {
        Ok(cfg) => match all_sections(&cfg) {
            Ok(()) => Ok(()),
            Err(e) => names_where(&e, file),
        },
        Err(e) => names_where(&e, file),
    }
}

#[test]
fn every_shipped_config_loads_with_every_section() {
    for p in shipped_configs() {
        let cfg = DeploymentConfig::load(&p).unwrap_or_else(|e| panic!("{e}"));
        all_sections(&cfg).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn the_shipped_configs_with_one_value_replaced_never_panic_and_name_the_key() {
    let configs: Vec<(String, toml::Value)> = shipped_configs()
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).expect("read config");
            let v: toml::Value = toml::from_str(&text).expect("shipped config parses");
            (p.display().to_string(), v)
        })
        .collect();
    let mut runner = TestRunner::new(prop_config(400));
    let strategy = (0..configs.len(), any::<prop::sample::Index>(), bad_value());
    runner
        .run(&strategy, |(which, leaf, with)| {
            let (file, doc) = &configs[which];
            let mut all = Vec::new();
            leaves(doc, &mut Vec::new(), &mut all);
            let path = leaf.get(&all).clone();
            let mut doc = doc.clone();
            replace(&mut doc, &path, with.clone());
            let Ok(text) = toml::to_string(&doc) else {
                return Ok(()); // not expressible as TOML (e.g. a table inside an array)
            };
            let r = DeploymentConfig::parse(&text, file)
                .and_then(|cfg| all_sections(&cfg).map(|()| cfg));
            match r {
                Ok(_) => Ok(()),
                Err(e) => names_where(&e, file)
                    .map_err(|f| TestCaseError::fail(format!("{} = {with} : {f}", path.join(".")))),
            }
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn arbitrary_text_as_a_config_never_panics_and_names_the_line() {
    let lines = prop::collection::vec(
        prop_oneof![
            "\\PC{0,30}",
            "\\[{1,2}[a-z_.]{1,12}\\]{1,2}",
            "[a-z_]{1,16} = (-?[0-9.e]{1,8}|nan|inf|\"[^\"]{0,8}\"|\\[[0-9., ]{0,12}\\]|true)",
        ],
        0..25,
    )
    .prop_map(|l| l.join("\n"));
    let mut runner = TestRunner::new(prop_config(400));
    runner
        .run(&lines, |text| load_everything(&text, "fuzz.toml"))
        .unwrap_or_else(|e| panic!("{e}"));
    // Real headers with garbage below them: each section's own parser meets the garbage.
    let drone = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";
    let sections = [
        "detector",
        "localizer",
        "guidance",
        "global",
        "ingest",
        "sim",
    ];
    let body = (
        0..sections.len(),
        prop::collection::vec(
            "[a-z_]{1,16} = (-?[0-9.e]{1,8}|nan|-inf|\"[^\"\n]{0,8}\")",
            1..4,
        ),
    );
    runner
        .run(&body, |(s, kv)| {
            let text = format!("{drone}[{}]\n{}\n", sections[s], kv.join("\n"));
            load_everything(&text, "fuzz.toml")
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

// ---------------------------------------------------------------------------------------
// Real processes

const T: Duration = Duration::from_secs(30);

/// Four simulated drones at 640x360 (the default deployment's size), 30 Hz.
const FOUR_DRONES: &str = "[[drone]]\nid = 0\nstart = [10.0, 10.0, 15.0]\nyaw_deg = -135.0\n\
    [[drone]]\nid = 1\nstart = [-10.0, 10.0, 15.0]\nyaw_deg = -45.0\n\
    [[drone]]\nid = 2\nstart = [-10.0, -10.0, 15.0]\nyaw_deg = 45.0\n\
    [[drone]]\nid = 3\nstart = [10.0, -10.0, 15.0]\nyaw_deg = 135.0\n";

/// `program --config config` in fabric `ns`, inside a private mount namespace whose
/// `/dev/shm` is a fresh tmpfs of `size` (e.g. `2M`).
fn with_shm_of(ns: &Namespace, size: &str, program: &str, config: &Path) -> Command {
    let mut c = ns.command(PathBuf::from("unshare"));
    c.args(["--mount", "sh", "-c"])
        .arg(format!(
            "mount --make-rprivate / && mount -t tmpfs -o size={size} tmpfs /dev/shm && exec \"$0\" \"$@\""
        ))
        .arg(bin(program))
        .arg("--config")
        .arg(config);
    c
}

/// Why this kernel refuses a private mount namespace with a tmpfs on `/dev/shm`, if it does.
fn mount_namespace_refused() -> Option<String> {
    let out = Command::new("unshare")
        .args(["--mount", "sh", "-c"])
        .arg("mount --make-rprivate / && mount -t tmpfs -o size=1M tmpfs /dev/shm")
        .output();
    match out {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(String::from_utf8_lossy(&o.stderr).trim().to_string()),
        Err(e) => Some(format!("cannot run unshare: {e}")),
    }
}

#[test]
fn a_dev_shm_too_small_stops_a_service_at_start_and_one_big_enough_runs() {
    if let Some(why) = mount_namespace_refused() {
        // The one case this test cannot run: say so, loudly.
        eprintln!("SKIPPED (77): no private mount namespace here: {why}");
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("four.toml");
    std::fs::write(&config, FOUR_DRONES).expect("write config");

    let ns = Namespace::new();
    let out = run_to_exit(with_shm_of(&ns, "2M", "skyweave-ingest", &config));
    assert_eq!(
        out.code,
        Some(2),
        "exit 2 at start (not SIGBUS): {}",
        out.stderr
    );
    let l = out.error_line();
    assert!(
        l.contains("/dev/shm holds 2.0 MiB")
            && l.contains("4 drones")
            && l.contains("fabric.frame_buffer"),
        "{l}"
    );
    assert!(
        !out.stdout.contains("ingest ready"),
        "it must refuse before it is ready: {}",
        out.stdout
    );

    // A /dev/shm of the budget's size (64 MiB): it starts, publishes four drones' frames
    // for two seconds without a SIGBUS, and ends cleanly on SIGTERM.
    let ns = Namespace::new();
    let mut p = Proc::spawn(
        "ingest",
        with_shm_of(&ns, "64M", "skyweave-ingest", &config),
    );
    p.expect_ready("ingest", T);
    std::thread::sleep(Duration::from_secs(2));
    p.signal(libc::SIGTERM);
    let status = p.wait(T);
    assert_eq!(status.code(), Some(0), "{status:?}");
}

/// The detector started on `model` (with extra `[detector]` lines), to its end.
fn detector_with(dir: &Path, model: &Path, extra: &str) -> Exit {
    let config = dir.join("detector.toml");
    std::fs::write(
        &config,
        format!(
            "{FOUR_DRONES}[detector]\nmodel = \"{}\"\nintra_threads = 1\n{extra}\n",
            model.display()
        ),
    )
    .expect("write config");
    let ns = Namespace::new();
    run_to_exit(command(
        &ns,
        "skyweave-detector",
        &config.display().to_string(),
        &[],
    ))
}

#[test]
fn a_model_file_missing_truncated_or_of_another_shape_stops_the_detector_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bundled = repo().join("models/person-832.onnx");
    let bytes = std::fs::read(&bundled).expect("the bundled model");

    let missing = dir.path().join("gone.onnx");
    let out = detector_with(dir.path(), &missing, "");
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    let l = out.error_line();
    assert!(
        l.contains(&missing.display().to_string()) && l.contains("does not exist"),
        "{l}"
    );

    for (name, keep) in [("half.onnx", bytes.len() / 2), ("empty.onnx", 0)] {
        let cut = dir.path().join(name);
        std::fs::write(&cut, &bytes[..keep]).expect("write the cut model");
        let out = detector_with(dir.path(), &cut, "");
        assert_eq!(out.code, Some(2), "{name}: {}", out.stderr);
        let l = out.error_line();
        assert!(
            l.contains(&format!("model file {}", cut.display()))
                && l.contains("cannot be loaded")
                && l.contains("truncated")
                && l.contains("detector.model"),
            "{l}"
        );
    }

    // A model of another input size than the config asks for: the 64x64 fixture where
    // detector.input_size says 832.
    let small = repo().join("services/detector/tests/fixtures/yolov8.onnx");
    let out = detector_with(dir.path(), &small, "input_size = 832");
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    let l = out.error_line();
    assert!(
        l.contains(&format!("model file {}", small.display()))
            && l.contains("fixed at 64")
            && l.contains("detector.input_size says 832"),
        "{l}"
    );
}

/// A unit's heartbeat as `skyweave status` shows it.
#[derive(Debug, Clone, Copy)]
struct Beat {
    pid: u32,
    up_s: f64,
    age_ms: f64,
}

/// The heartbeats `skyweave status CONFIG` shows in fabric `ns`, by unit.
fn status(ns: &Namespace, config: &Path) -> std::collections::BTreeMap<String, Beat> {
    let mut c = ns.command(bin("skyweave"));
    c.arg("status").arg("--config").arg(config);
    let out = run_to_exit(c);
    assert_eq!(out.code, Some(0), "skyweave status: {}", out.stderr);
    let mut beats = std::collections::BTreeMap::new();
    let health = out.stdout.split("health:").nth(1).unwrap_or("");
    for l in health.lines() {
        // "  unit  pid P up U s, heartbeat A ms ago"
        let w: Vec<&str> = l.split_whitespace().collect();
        if let [
            unit,
            "pid",
            pid,
            "up",
            up,
            "s,",
            "heartbeat",
            age,
            "ms",
            "ago",
        ] = w[..]
            && let (Ok(pid), Ok(up_s), Ok(age_ms)) = (pid.parse(), up.parse(), age.parse())
        {
            beats.insert(unit.to_string(), Beat { pid, up_s, age_ms });
        }
    }
    beats
}

/// `skyweave up`, its stdout and stderr lines (each intact) in one stream; SIGTERMed when
/// dropped, so that its children end with it when a check fails.
struct Up {
    child: Option<std::process::Child>,
    lines: std::sync::mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl Up {
    fn start(ns: &Namespace, config: &Path) -> Up {
        use std::io::BufRead;
        let mut c = ns.command(bin("skyweave"));
        c.arg("up")
            .arg(config)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        let mut child = c.spawn().expect("start skyweave up");
        let (tx, rx) = std::sync::mpsc::channel();
        let out: Box<dyn std::io::Read + Send> = Box::new(child.stdout.take().expect("stdout"));
        let err: Box<dyn std::io::Read + Send> = Box::new(child.stderr.take().expect("stderr"));
        for stream in [out, err] {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for l in std::io::BufReader::new(stream)
                    .lines()
                    .map_while(Result::ok)
                {
                    if tx.send(l).is_err() {
                        break;
                    }
                }
            });
        }
        Up {
            child: Some(child),
            lines: rx,
            seen: Vec::new(),
        }
    }

    /// Waits for a line matching `pred`; panics with the last lines on timeout.
    fn expect(&mut self, what: &str, pred: impl Fn(&str) -> bool) -> String {
        let deadline = std::time::Instant::now() + T;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) => {
                    self.seen.push(l.clone());
                    if pred(&l) {
                        return l;
                    }
                }
                Err(_) => panic!(
                    "skyweave up: no line {what} within {T:?}; last lines: {:#?}",
                    self.seen.iter().rev().take(15).collect::<Vec<_>>()
                ),
            }
        }
    }

    /// SIGTERM, then its exit status.
    fn stop(mut self) -> std::process::ExitStatus {
        let mut child = self.child.take().expect("running");
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let deadline = std::time::Instant::now() + T;
        loop {
            if let Ok(Some(s)) = child.try_wait() {
                return s;
            }
            assert!(std::time::Instant::now() < deadline, "up did not end");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            // SAFETY: kill(2) on our own child, not yet reaped.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
            for _ in 0..400 {
                if let Ok(Some(_)) = child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

#[test]
fn a_service_restarted_on_a_bad_config_refuses_with_file_key_and_reason_and_the_rest_run_on() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let good_text =
        std::fs::read_to_string(repo().join("tests/configs/restart.toml")).expect("config");
    // `skyweave status` reads a copy that stays good; `up` and its children read `live`.
    let good = dir.path().join("good.toml");
    let live = dir.path().join("live.toml");
    std::fs::write(&good, &good_text).expect("write");
    std::fs::write(&live, &good_text).expect("write");
    let write_live = |text: &str| {
        let tmp = dir.path().join("live.toml.new");
        std::fs::write(&tmp, text).expect("write");
        std::fs::rename(&tmp, &live).expect("replace the config");
    };

    let mut up = Up::start(&ns, &live);
    let mut ready = std::collections::BTreeSet::new();
    while ready.len() < 3 {
        let l = up.expect("the three units ready", |l| {
            ["ingest", "tracker-0", "localizer-0"]
                .iter()
                .any(|u| l == format!("[{u}] {u} ready"))
        });
        ready.insert(l);
    }
    let before = status(&ns, &good);
    let loc = before
        .get("localizer-0")
        .copied()
        .expect("localizer heartbeat");

    let bad_text = good_text.replace("max_incidence_deg = 80.0", "max_incidence_deg = 95.0");
    assert_ne!(bad_text, good_text);
    write_live(&bad_text);
    // SAFETY: kill(2) on the localizer of this test's fabric.
    unsafe { libc::kill(loc.pid as i32, libc::SIGKILL) };
    let live_name = live.display().to_string();
    let refusal = up.expect("the localizer's refusal", |l| {
        l.starts_with("[localizer-0] error:")
    });
    assert!(
        refusal.contains(&live_name)
            && refusal.contains("localizer.max_incidence_deg")
            && refusal.contains("95 is out of range"),
        "{refusal}"
    );
    eprintln!("refusal under skyweave up: {refusal}");
    up.expect("the localizer's exit status 2", |l| {
        l.contains("localizer-0") && l.contains("Code(2)")
    });
    // It keeps refusing while the file is bad; the others run on, beating.
    up.expect("a second refusal", |l| {
        l.starts_with("[localizer-0] error:")
    });
    let during = status(&ns, &good);
    for unit in ["ingest", "tracker-0"] {
        let (b, d) = (before[unit], during.get(unit).copied().expect(unit));
        assert_eq!(b.pid, d.pid, "{unit} was restarted");
        assert!(
            d.up_s > b.up_s && d.age_ms < 1000.0,
            "{unit}: {b:?} then {d:?}"
        );
    }

    write_live(&good_text);
    up.expect("the localizer back", |l| {
        l == "[localizer-0] localizer-0 ready"
    });
    let after = status(&ns, &good);
    let back = after
        .get("localizer-0")
        .copied()
        .expect("localizer heartbeat");
    assert_ne!(back.pid, loc.pid);
    assert!(back.age_ms < 1000.0, "{back:?}");
    for unit in ["ingest", "tracker-0"] {
        assert_eq!(after[unit].pid, before[unit].pid, "{unit} was restarted");
    }
    let status = up.stop();
    assert_eq!(status.code(), Some(0), "{status:?}");
}
