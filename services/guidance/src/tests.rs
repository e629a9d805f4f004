use super::*;
use ipc_types::{CameraInfo, FollowState, Pose};
use nalgebra::Point3;

const W: u32 = 640;
const H: u32 = 360;

fn camera() -> CameraInfo {
    CameraInfo::from_hfov(W, H, 90f64.to_radians(), 53.2392f64.to_radians())
}

fn unsmoothed() -> GuidanceConfig {
    GuidanceConfig {
        smoothing: GuidanceSmoothing::None,
        altitude_m: Some(15.0),
        ..GuidanceConfig::default()
    }
}

/// A `tracks` message of drone 0 at `t_s` with the drone at `pose`.
fn tracks_at(t_s: f64, pose: Pose) -> Tracks {
    Tracks {
        origin: Origin {
            drone: 0,
            seq: (t_s * 30.0) as u64 + 1,
            capture_ns: (1e9 + t_s * 1e9) as u64,
            pose,
            camera: camera(),
            ..Origin::default()
        },
        ..Tracks::default()
    }
}

fn pose(yaw: f64) -> Pose {
    Pose {
        x: 0.0,
        y: 0.0,
        z: 15.0,
        yaw,
        ..Pose::default()
    }
}

fn track(id: u64, b: BoxPx, state: TrackState, frames_since_update: u32) -> Track {
    Track {
        id,
        bbox: b,
        state: state as u32,
        frames_since_update,
        ..Track::default()
    }
}

/// A 20 x 40 px box centred at `(u, v)`.
fn box_at(u: f32, v: f32) -> BoxPx {
    BoxPx::new(u - 10.0, v - 20.0, u + 10.0, v + 20.0)
}

/// Tracks in which track 1 is followed and seen at `(u, v)`.
fn following(t_s: f64, pose: Pose, u: f32, v: f32) -> Tracks {
    let mut m = tracks_at(t_s, pose);
    let b = box_at(u, v);
    m.tracks.push(track(1, b, TrackState::Confirmed, 0));
    m.follow = FollowState {
        status: FollowStatus::Following as u32,
        followed_id: 1,
        last_box: b,
        ..FollowState::default()
    };
    m
}

fn run(g: &mut Guidance, m: &Tracks) -> (GuidanceCommand, Step) {
    let mut out = GuidanceCommand::default();
    let step = g.process(m, &mut out).expect("accepted");
    (out, step)
}

#[test]
fn eq13_offset_is_normalised_by_the_half_frame() {
    assert_eq!(box_offset(&box_at(320.0, 180.0), W, H), (0.0, 0.0));
    assert_eq!(box_offset(&box_at(640.0, 0.0), W, H), (1.0, -1.0));
    assert_eq!(box_offset(&box_at(160.0, 270.0), W, H), (-0.5, 0.5));
}

/// In each quadrant of the image, at two headings: the command's signs, and (through the
/// shared camera model) that flying it for a moment moves the target's image toward the
/// centre on both axes.
#[test]
fn command_signs_in_each_image_quadrant_bring_the_target_to_the_centre() {
    let cam = camera();
    for yaw in [0.0, 1.2, -2.5] {
        for (u, v) in [(480.0, 90.0), (480.0, 270.0), (160.0, 90.0), (160.0, 270.0)] {
            let p = pose(yaw);
            let mut g = Guidance::new(0, &unsmoothed());
            let (c, step) = run(&mut g, &following(0.0, p, u, v));
            assert_eq!(step.mode, GuidanceMode::Follow);
            assert_eq!(step.aim, Aim::Followed);
            let right = u > 320.0;
            let below = v > 180.0;
            // Right of centre: turn clockwise (negative CCW rate) and move right.
            assert_eq!(c.yaw_rate < 0.0, right, "{u},{v} yaw {yaw}: {c:?}");
            let [fwd, left] = enu_to_body(c.vx, c.vy, yaw);
            assert_eq!(left < 0.0, right, "{u},{v} yaw {yaw}: left {left}");
            // Below centre: nearer than the aim point, back off.
            assert_eq!(fwd < 0.0, below, "{u},{v} yaw {yaw}: forward {fwd}");
            assert!(c.vz.abs() < 1e-12, "at the held altitude: {}", c.vz);

            // The ground point seen at the box centre, seen again after flying (part of)
            // the command for 0.2 s.
            let ground = cam
                .ground_point(&p, u as f64, v as f64, 0.0)
                .expect("below the horizon");
            let world = Point3::new(ground.x, ground.y, 0.0);
            let after = |forward: f64, left: f64, yaw_rate: f64| {
                let dt = 0.2;
                let [e, n] = body_to_enu(forward, left, yaw);
                let moved = Pose {
                    x: p.x + e * dt,
                    y: p.y + n * dt,
                    yaw: p.yaw + yaw_rate * dt,
                    ..p
                };
                let (u2, v2, _) = cam.project(&moved, &world).expect("in front");
                ((u2 - 320.0).abs(), (v2 - 180.0).abs())
            };
            let (du, dv) = ((u as f64 - 320.0).abs(), (v as f64 - 180.0).abs());
            let at = format!("{u},{v} yaw {yaw}");
            // Each axis of eq. 13 corrects its own image axis...
            assert!(after(fwd, 0.0, 0.0).1 < dv, "{at}: forward");
            assert!(after(0.0, left, 0.0).0 < du, "{at}: lateral");
            assert!(after(0.0, 0.0, c.yaw_rate).0 < du, "{at}: yaw");
            // ...and the whole command brings the target nearer the centre.
            let (u2, v2) = after(fwd, left, c.yaw_rate);
            assert!(u2.hypot(v2) < du.hypot(dv), "{at}: {du},{dv} -> {u2},{v2}");
        }
    }
}

#[test]
fn a_centred_target_gives_no_horizontal_command() {
    let mut g = Guidance::new(0, &unsmoothed());
    let (c, _) = run(&mut g, &following(0.0, pose(0.3), 320.0, 180.0));
    assert!(c.vx.abs() < 1e-12 && c.vy.abs() < 1e-12 && c.yaw_rate.abs() < 1e-12);
}

#[test]
fn exponential_smoothing_follows_a_step_with_its_time_constant() {
    let cfg = GuidanceConfig {
        smoothing: GuidanceSmoothing::Exponential,
        smoothing_tau_s: 0.5,
        ..unsmoothed()
    };
    let mut raw = Guidance::new(0, &unsmoothed());
    let (target, _) = run(&mut raw, &following(0.0, pose(0.0), 480.0, 180.0));
    let mut g = Guidance::new(0, &cfg);
    let mut last = 0.0;
    let mut at_tau = None;
    for k in 0..=60 {
        let t = k as f64 / 30.0;
        let (c, _) = run(&mut g, &following(t, pose(0.0), 480.0, 180.0));
        assert!(c.yaw_rate.abs() >= last, "monotone approach");
        assert!(c.yaw_rate.abs() <= target.yaw_rate.abs() + 1e-12);
        last = c.yaw_rate.abs();
        if k == 15 {
            at_tau = Some(c.yaw_rate / target.yaw_rate);
        }
    }
    // One nominal frame before t = 0, then 0.5 s: 1 - exp(-(0.5 + 1/30) / 0.5).
    let want = 1.0 - (-(0.5 + 1.0 / 30.0) / 0.5f64).exp();
    let got = at_tau.expect("k = 15");
    assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    assert!(last / target.yaw_rate.abs() > 0.98);
}

#[test]
fn moving_average_is_the_mean_of_the_last_window_commands() {
    let cfg = GuidanceConfig {
        smoothing: GuidanceSmoothing::MovingAverage,
        smoothing_window: 4,
        ..unsmoothed()
    };
    let mut raw = Guidance::new(0, &unsmoothed());
    let (full, _) = run(&mut raw, &following(0.0, pose(0.0), 480.0, 180.0));
    let mut g = Guidance::new(0, &cfg);
    for k in 1..=6 {
        let (c, _) = run(&mut g, &following(k as f64 * 0.1, pose(0.0), 480.0, 180.0));
        assert!((c.yaw_rate - full.yaw_rate).abs() < 1e-12, "{k}");
    }
    // Centred now: the window empties of the old command one step at a time.
    for k in 1..=4 {
        let (c, _) = run(
            &mut g,
            &following(1.0 + k as f64 * 0.1, pose(0.0), 320.0, 180.0),
        );
        let share = (4 - k) as f64 / 4.0;
        assert!((c.yaw_rate - full.yaw_rate * share).abs() < 1e-12, "{k}");
    }
}

#[test]
fn limits_cut_speed_climb_and_yaw_rate() {
    let cfg = GuidanceConfig {
        gain_forward: 50.0,
        gain_lateral: 50.0,
        gain_yaw: 10.0,
        max_speed: 3.0,
        max_climb: 0.5,
        max_yaw_rate: 0.4,
        altitude_gain: 5.0,
        ..unsmoothed()
    };
    let mut g = Guidance::new(0, &cfg);
    let mut p = pose(0.7);
    p.z = 5.0;
    let (c, step) = run(&mut g, &following(0.0, p, 600.0, 340.0));
    assert!(step.limited);
    assert!((c.vx.hypot(c.vy) - 3.0).abs() < 1e-9, "{c:?}");
    assert_eq!(c.vz, 0.5);
    assert_eq!(c.yaw_rate, -0.4);
    // The direction survives the cut: still backwards and to the right.
    let [fwd, left] = enu_to_body(c.vx, c.vy, 0.7);
    assert!(fwd < 0.0 && left < 0.0);
    let mut g = Guidance::new(0, &unsmoothed());
    let (_, step) = run(&mut g, &following(0.0, pose(0.0), 330.0, 185.0));
    assert!(!step.limited);
}

#[test]
fn altitude_hold_climbs_or_descends_to_the_configured_altitude() {
    let mut g = Guidance::new(0, &unsmoothed());
    let mut p = pose(0.0);
    p.z = 13.0;
    let (c, _) = run(&mut g, &following(0.0, p, 320.0, 180.0));
    assert!((c.vz - 0.5 * 2.0).abs() < 1e-12, "{}", c.vz);
    p.z = 16.0;
    let (c, _) = run(&mut g, &following(0.1, p, 320.0, 180.0));
    assert!((c.vz + 0.5).abs() < 1e-12, "{}", c.vz);
    // Without a configured altitude, the first pose's is held.
    let mut g = Guidance::new(
        0,
        &GuidanceConfig {
            altitude_m: None,
            ..unsmoothed()
        },
    );
    p.z = 22.0;
    let (c, _) = run(&mut g, &following(0.0, p, 320.0, 180.0));
    assert_eq!(c.vz, 0.0);
    assert_eq!(g.altitude(), Some(22.0));
    p.z = 21.0;
    let (c, _) = run(&mut g, &following(0.1, p, 320.0, 180.0));
    assert!(c.vz > 0.0);
}

#[test]
fn reacquiring_steers_on_the_candidate_else_the_coasting_track_else_the_last_box() {
    let mut g = Guidance::new(0, &unsmoothed());
    let last = box_at(400.0, 180.0);
    let mut m = tracks_at(0.0, pose(0.0));
    m.follow = FollowState {
        status: FollowStatus::Reacquiring as u32,
        frames_missing: 3,
        followed_id: 1,
        candidate_id: 2,
        last_box: last,
        ..FollowState::default()
    };
    m.tracks
        .push(track(1, box_at(420.0, 180.0), TrackState::Lost, 3));
    m.tracks
        .push(track(2, box_at(200.0, 180.0), TrackState::Confirmed, 0));
    let (c, step) = run(&mut g, &m);
    assert_eq!(
        (step.mode, step.aim, step.target_id),
        (GuidanceMode::Follow, Aim::Candidate, 2)
    );
    assert_eq!(c.target_id, 2);
    assert!(c.yaw_rate > 0.0, "candidate is left of centre");

    m.origin.capture_ns += 1;
    m.follow.candidate_id = 0;
    let (_, step) = run(&mut g, &m);
    assert_eq!((step.aim, step.target_id), (Aim::Coasting, 1));
    assert!(step.offset.is_some_and(|o| (o.0 - 0.3125).abs() < 1e-6));

    m.origin.capture_ns += 1;
    m.tracks.clear();
    let (_, step) = run(&mut g, &m);
    assert_eq!((step.aim, step.target_id), (Aim::LastBox, 1));
    assert!(step.offset.is_some_and(|o| (o.0 - 0.25).abs() < 1e-6));
}

#[test]
fn lost_holds_for_hold_s_then_searches_and_a_new_target_is_followed() {
    let cfg = GuidanceConfig {
        hold_s: 2.0,
        ..unsmoothed()
    };
    let mut g = Guidance::new(0, &cfg);
    let (_, s) = run(&mut g, &following(0.0, pose(0.0), 400.0, 200.0));
    assert_eq!(s.mode, GuidanceMode::Follow);
    let lost = |t: f64| {
        let mut m = tracks_at(t, pose(0.0));
        m.follow = FollowState {
            status: FollowStatus::Lost as u32,
            followed_id: 1,
            frames_missing: 60,
            ..FollowState::default()
        };
        m
    };
    for t in [0.1, 1.0, 2.0] {
        let (c, s) = run(&mut g, &lost(t));
        assert_eq!((s.mode, s.aim), (GuidanceMode::Hold, Aim::Hold), "{t}");
        assert_eq!((c.vx, c.vy, c.yaw_rate), (0.0, 0.0, 0.0));
        assert_eq!(c.mode, GuidanceMode::Hold as u32);
    }
    let (c, s) = run(&mut g, &lost(2.2));
    assert_eq!(s.mode, GuidanceMode::Search, "hold_s over");
    assert_eq!(c.mode, GuidanceMode::Search as u32);
    assert!(matches!(s.aim, Aim::Waypoint(_)));
    assert!(c.vx.hypot(c.vy) > 0.0);
    // A target again: follow, and the search is forgotten.
    let (_, s) = run(&mut g, &following(2.3, pose(0.0), 320.0, 180.0));
    assert_eq!(s.mode, GuidanceMode::Follow);
    assert_eq!(g.waypoint(), None);
    // Lost once more: the hold starts over.
    let (_, s) = run(&mut g, &lost(2.4));
    assert_eq!(s.mode, GuidanceMode::Hold);
}

#[test]
fn idle_searches_but_holds_while_a_track_is_seen() {
    let mut g = Guidance::new(0, &unsmoothed());
    let (_, s) = run(&mut g, &tracks_at(0.0, pose(0.0)));
    assert_eq!(s.mode, GuidanceMode::Search);
    let mut m = tracks_at(0.1, pose(0.0));
    m.tracks
        .push(track(5, box_at(100.0, 100.0), TrackState::Tentative, 0));
    let (_, s) = run(&mut g, &m);
    assert_eq!(s.mode, GuidanceMode::Hold, "let the tracker confirm it");
    for state in [TrackState::Confirmed, TrackState::Lost] {
        m.origin.capture_ns += 1;
        m.tracks.clear();
        m.tracks.push(track(5, box_at(100.0, 100.0), state, 0));
        let (_, s) = run(&mut g, &m);
        let want = if state == TrackState::Confirmed {
            GuidanceMode::Hold
        } else {
            GuidanceMode::Search
        };
        assert_eq!(s.mode, want, "{state:?}");
    }
    // A coasting track (not seen this frame) is nothing to wait for.
    m.origin.capture_ns += 1;
    m.tracks.clear();
    m.tracks
        .push(track(5, box_at(100.0, 100.0), TrackState::Confirmed, 2));
    let (_, s) = run(&mut g, &m);
    assert_eq!(s.mode, GuidanceMode::Search);
}

#[test]
fn search_flies_to_seeded_waypoints_inside_its_area() {
    let cfg = GuidanceConfig {
        search_area: [-10.0, -5.0, 10.0, 5.0],
        search_speed: 3.0,
        ..unsmoothed()
    };
    let fly = |seed: u64| {
        let mut g = Guidance::new(
            0,
            &GuidanceConfig {
                seed,
                ..cfg.clone()
            },
        );
        let mut p = pose(0.0);
        p.x = 30.0; // outside the area: the waypoints bring it in
        let mut waypoints: Vec<[f64; 2]> = Vec::new();
        let dt = 0.1;
        for k in 0..1200 {
            let (c, s) = run(&mut g, &tracks_at(k as f64 * dt, p));
            assert_eq!(s.mode, GuidanceMode::Search);
            assert!(c.vx.hypot(c.vy) <= 3.0 + 1e-9);
            let Aim::Waypoint(w) = s.aim else {
                panic!("{s:?}")
            };
            if waypoints.last() != Some(&w) {
                waypoints.push(w);
            }
            p.x += c.vx * dt;
            p.y += c.vy * dt;
            p.yaw += c.yaw_rate * dt;
        }
        (waypoints, p)
    };
    let (wps, end) = fly(3);
    assert!(wps.len() >= 5, "{} waypoints in 120 s", wps.len());
    for w in &wps {
        assert!(
            (-10.0..10.0).contains(&w[0]) && (-5.0..5.0).contains(&w[1]),
            "{w:?}"
        );
    }
    assert!(end.x.abs() <= 12.5 && end.y.abs() <= 7.5, "{end:?}");
    assert_eq!(fly(3).0, wps, "seeded");
    assert_ne!(fly(4).0[..3], wps[..3], "another seed, other waypoints");
}

#[test]
fn bad_messages_are_rejected_without_changing_state() {
    let mut g = Guidance::new(0, &unsmoothed());
    let mut out = GuidanceCommand::default();
    let good = following(1.0, pose(0.0), 400.0, 180.0);
    g.process(&good, &mut out).unwrap();
    let mut other = following(2.0, pose(0.0), 400.0, 180.0);
    other.origin.drone = 3;
    assert_eq!(
        g.process(&other, &mut out),
        Err(Rejected::WrongDrone {
            what: "tracks",
            got: 3,
            want: 0
        })
    );
    assert!(matches!(
        g.process(&good, &mut out),
        Err(Rejected::NotNewer { .. })
    ));
    let mut nan = following(2.0, pose(0.0), 400.0, 180.0);
    nan.origin.pose.yaw = f64::NAN;
    assert_eq!(
        g.process(&nan, &mut out),
        Err(Rejected::InvalidPose { what: "tracks" })
    );
    let mut status = following(2.0, pose(0.0), 400.0, 180.0);
    status.follow.status = 9;
    assert_eq!(
        g.process(&status, &mut out),
        Err(Rejected::InvalidFollowStatus {
            what: "tracks",
            status: 9
        })
    );
    let mut cam = following(2.0, pose(0.0), 400.0, 180.0);
    cam.origin.camera.width = 0;
    assert!(matches!(
        g.process(&cam, &mut out),
        Err(Rejected::InvalidCamera { .. })
    ));
    let mut corrupt = following(2.0, pose(0.0), 400.0, 180.0);
    // SAFETY: `FixedList` is `#[repr(C)]` with its `u32` length first.
    unsafe { *std::ptr::from_mut(&mut corrupt.tracks).cast::<u32>() = 9999 };
    assert_eq!(
        g.process(&corrupt, &mut out),
        Err(Rejected::CorruptList { what: "tracks" })
    );
    // A non-finite box is not steered on.
    let mut m = following(2.0, pose(0.0), 400.0, 180.0);
    m.follow.last_box = BoxPx::new(f32::NAN, 0.0, 1.0, 1.0);
    m.tracks.clear();
    let (c, s) = run(&mut g, &m);
    assert_eq!(s.aim, Aim::Hold, "unusable box, nothing else known: {s:?}");
    assert!(c.vx.is_finite() && c.yaw_rate.is_finite());
}

#[test]
fn without_input_the_hold_reacts_to_no_frame() {
    let mut g = Guidance::new(0, &unsmoothed());
    run(&mut g, &following(1.0, pose(0.0), 600.0, 300.0));
    let mut out = GuidanceCommand::default();
    let s = g.hold_without_input(&mut out);
    assert_eq!((s.mode, s.aim), (GuidanceMode::Hold, Aim::NoInput));
    assert_eq!((out.vx, out.vy, out.vz, out.yaw_rate), (0.0, 0.0, 0.0, 0.0));
    assert_eq!((out.origin.drone, out.origin.seq), (0, 0));
    assert_eq!(out.origin.pose.z, 15.0);
}

#[test]
fn the_input_watch_times_out_only_after_the_timeout_without_input() {
    let cfg = GuidanceConfig {
        input_timeout_ms: 500,
        ..GuidanceConfig::default()
    };
    let mut w = InputWatch::new(&cfg, 1_000_000_000);
    assert!(!w.timed_out(1_500_000_000), "one timeout from the start");
    assert!(w.timed_out(1_500_000_001));
    w.seen(2_000_000_000);
    assert!(!w.timed_out(2_400_000_000));
    assert!(w.timed_out(2_600_000_000));
    assert!(
        !w.timed_out(0),
        "a clock before the last input is no timeout"
    );
}

#[test]
fn steps_count_their_mode_limits_and_holds_without_input() {
    let mut c = Counters::default();
    Step::register(&mut c);
    for name in [
        "mode_follow",
        "mode_hold",
        "mode_search",
        "holds_no_input",
        "limited",
        "commands_out",
    ] {
        assert_eq!(c.value(name), Some(0), "{name} published from the start");
    }
    // A yaw-rate limit the box far right of the centre exceeds.
    let cfg = GuidanceConfig {
        max_yaw_rate: 0.01,
        ..unsmoothed()
    };
    let mut g = Guidance::new(0, &cfg);
    let mut out = GuidanceCommand::default();
    let s = g.process(&following(1.0, pose(0.0), 630.0, 180.0), &mut out);
    let s = s.unwrap();
    assert!(s.limited, "{s:?}");
    s.count(&mut c);
    g.hold_without_input(&mut out).count(&mut c);
    assert_eq!(c.value("limited"), Some(1), "the hold is not limited");
    assert_eq!(c.value("mode_follow"), Some(1));
    assert_eq!(c.value("mode_hold"), Some(1));
    assert_eq!(c.value("holds_no_input"), Some(1));
    assert_eq!(c.value("mode_search"), Some(0));
}
