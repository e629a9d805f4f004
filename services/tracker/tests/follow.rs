//! The paper's re-acquisition on scripted detections through the real tracker (paper
//! preset: max_age 60, min_hits 7): a followed target is occluded while a neighbour is near.

use ipc_types::geometry::BoxPx;
use ipc_types::messages::{Detection, FollowState, FollowStatus};
use tracker::follow::{Follower, FollowerConfig, closest, within_tolerance};
use tracker::{Preset, Tracker};

const W: f32 = 640.0;
const H: f32 = 480.0;
const MAX_AGE: u32 = 60;

fn det(x: f32, y: f32) -> Detection {
    Detection {
        bbox: BoxPx::new(x, y, x + 40.0, y + 100.0),
        score: 0.9,
        class_id: 0,
    }
}

struct Scene {
    tracker: Tracker,
    follower: Follower,
    frame: u32,
}

impl Scene {
    fn new() -> Self {
        Self {
            tracker: Tracker::from_preset(Preset::Paper),
            follower: Follower::new(FollowerConfig::default()),
            frame: 0,
        }
    }

    /// Target at (200 + frame, 200) unless hidden; neighbour at `nx`, still, if given.
    fn step(&mut self, target_visible: bool, neighbour_x: Option<f32>) -> FollowState {
        self.frame += 1;
        let mut dets = Vec::new();
        if target_visible {
            dets.push(det(200.0 + self.frame as f32, 200.0));
        }
        if let Some(nx) = neighbour_x {
            dets.push(det(nx, 205.0));
        }
        self.tracker.update(&dets, 1.0 / 30.0);
        self.follower.update(self.tracker.live(), W, H)
    }

    /// Ids of the tracks reported last, nearest first to x.
    fn id_near(&self, x: f32) -> u64 {
        self.tracker
            .live()
            .iter()
            .min_by(|a, b| (a.bbox.x1 - x).abs().total_cmp(&(b.bbox.x1 - x).abs()))
            .map(|t| t.id)
            .unwrap()
    }
}

fn status(s: &FollowState) -> FollowStatus {
    FollowStatus::from_wire(s.status).unwrap()
}

/// Ten frames of both people visible, then follow the target.
fn warmed_up(neighbour_x: f32) -> (Scene, u64, u64) {
    let mut sc = Scene::new();
    for _ in 0..10 {
        sc.step(true, Some(neighbour_x));
    }
    let target = sc.id_near(210.0);
    let neighbour = sc.id_near(neighbour_x);
    assert_ne!(target, neighbour);
    sc.follower.follow(target);
    let s = sc.step(true, Some(neighbour_x));
    assert_eq!(status(&s), FollowStatus::Following);
    assert_eq!(s.followed_id, target);
    (sc, target, neighbour)
}

#[test]
fn reacquired_by_the_original_track() {
    // Neighbour 55 px to the left: within 10 % of the frame width (64 px).
    let (mut sc, target, neighbour) = warmed_up(156.0);
    for k in 1..=20 {
        let s = sc.step(false, Some(156.0));
        assert_eq!(status(&s), FollowStatus::Reacquiring);
        assert_eq!(s.frames_missing, k);
        assert_eq!(s.candidate_id, neighbour, "closest() picks the neighbour");
        assert_eq!(s.followed_id, target);
    }
    // The target walks out from behind the occluder where the filter expects it.
    let s = sc.step(true, Some(156.0));
    assert_eq!(status(&s), FollowStatus::Following);
    assert_eq!(
        s.followed_id, target,
        "same track id: re-acquired by the tracker"
    );
    assert_eq!(s.candidate_id, 0);
    assert_eq!(s.frames_missing, 0);
    assert_eq!(s.switches, 0);
}

#[test]
fn switched_to_the_candidate_after_max_age() {
    let (mut sc, target, neighbour) = warmed_up(156.0);
    for k in 1..MAX_AGE {
        let s = sc.step(false, Some(156.0));
        assert_eq!(status(&s), FollowStatus::Reacquiring, "frame {k}");
        assert_eq!(s.candidate_id, neighbour);
    }
    // The conclusion of max_age frames: the candidate was never missed, switch.
    let s = sc.step(false, Some(156.0));
    assert_eq!(status(&s), FollowStatus::Following);
    assert_eq!(s.followed_id, neighbour);
    assert_eq!(s.switches, 1, "counted as an identity switch");
    assert_ne!(s.followed_id, target);
    // And it is followed from now on.
    let s = sc.step(false, Some(156.0));
    assert_eq!(status(&s), FollowStatus::Following);
    assert_eq!(s.followed_id, neighbour);
}

#[test]
fn lost_when_nothing_similar_is_near() {
    // Neighbour 150 px away: more than 10 % of the frame width off.
    let (mut sc, target, _) = warmed_up(60.0);
    for k in 1..MAX_AGE {
        let s = sc.step(false, Some(60.0));
        assert_eq!(status(&s), FollowStatus::Reacquiring, "frame {k}");
        assert_eq!(s.candidate_id, 0);
    }
    let s = sc.step(false, Some(60.0));
    assert_eq!(status(&s), FollowStatus::Lost);
    assert_eq!(s.followed_id, target);
    assert_eq!(s.frames_missing, MAX_AGE);
    assert_eq!(s.switches, 0);
    // Lost stays lost even if someone walks by, until the operator picks again.
    let s = sc.step(true, Some(60.0));
    assert_eq!(status(&s), FollowStatus::Lost);
    sc.follower.clear();
    assert_eq!(status(&sc.follower.state()), FollowStatus::Idle);
}

#[test]
fn a_candidate_that_is_missed_starts_over() {
    let (mut sc, _, neighbour) = warmed_up(156.0);
    for _ in 0..30 {
        sc.step(false, Some(156.0));
    }
    // The neighbour drops out for one frame: no candidate, count starts over.
    let s = sc.step(false, None);
    assert_eq!(s.candidate_id, 0);
    let mut last = s;
    for _ in 0..(MAX_AGE - 31) {
        last = sc.step(false, Some(156.0));
    }
    // max_age frames missing, but the candidate has not been seen for max_age in a row:
    // still re-acquiring, not lost (a candidate is being counted), and not switched.
    assert_eq!(last.frames_missing, MAX_AGE);
    assert_eq!(status(&last), FollowStatus::Reacquiring);
    assert_eq!(last.switches, 0);
    // The neighbour track is the same id through its one-frame gap (max_age 60).
    assert_eq!(last.candidate_id, neighbour);
}

#[test]
fn tolerance_is_ten_percent_of_the_frame_per_axis() {
    let a = BoxPx::new(100.0, 100.0, 140.0, 200.0);
    let b = BoxPx::new(164.0, 148.0, 204.0, 248.0); // centre off by (64, 48)
    assert!(within_tolerance(&a, &b, W, H, 0.1));
    let c = BoxPx::new(164.5, 100.0, 204.5, 200.0);
    assert!(!within_tolerance(&a, &c, W, H, 0.1));
    let d = BoxPx::new(100.0, 148.5, 140.0, 248.5);
    assert!(!within_tolerance(&a, &d, W, H, 0.1));
    let tracks = [
        ipc_types::messages::Track {
            id: 3,
            bbox: b,
            ..Default::default()
        },
        ipc_types::messages::Track {
            id: 4,
            bbox: BoxPx::new(110.0, 100.0, 150.0, 200.0),
            ..Default::default()
        },
    ];
    assert_eq!(closest(&tracks, &a, 0, W, H, 0.1).map(|t| t.id), Some(4));
    assert_eq!(closest(&tracks, &a, 4, W, H, 0.1).map(|t| t.id), Some(3));
}
