//! The autopilot's pose at a frame's capture time: the recent `drone/{d}/pose` messages of one
//! drone, position interpolated linearly and attitude by slerp between the two samples around
//! the capture time. Position and attitude are kept apart, each with its own receive time
//! (`position_ns`, `attitude_ns`), as the MAVLink bridge stamps them.
//!
//! A frame is given a pose only when samples lie within `max_age` of its capture time: both
//! neighbours within it are interpolated, else the one neighbour within it is held (never
//! extrapolated); with none, the frame has no pose and is published flagged so.

use std::collections::VecDeque;

use ipc_types::Pose;
use ipc_types::messages::{DronePose, pose_valid};
use nalgebra::{UnitQuaternion, Vector3};

/// How many samples of each part are kept (at 50 Hz, a few seconds).
pub const KEEP: usize = 256;

/// Why a pose message was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PoseRefused {
    #[error("pose of drone {got} on drone {want}'s topic")]
    WrongDrone { got: u32, want: u32 },
    #[error("pose of drone {0} with a non-finite number")]
    NotFinite(u32),
}

/// One drone's recent poses.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    drone: u32,
    positions: VecDeque<(u64, Vector3<f64>)>,
    attitudes: VecDeque<(u64, UnitQuaternion<f64>)>,
}

/// Pushes `(t, v)` unless it is not newer than the newest kept (a repeated message, or one
/// part of a message whose other part changed).
fn push<T>(q: &mut VecDeque<(u64, T)>, t: u64, v: T) {
    if q.back().is_some_and(|(last, _)| *last >= t) {
        return;
    }
    if q.len() == KEEP {
        q.pop_front();
    }
    q.push_back((t, v));
}

/// A timed sample.
type Sample<T> = (u64, T);

/// The samples at or before `t` and at or after `t` (either may be missing).
fn around<T>(q: &VecDeque<Sample<T>>, t: u64) -> (Option<&Sample<T>>, Option<&Sample<T>>) {
    let i = q.partition_point(|(s, _)| *s <= t);
    let before = i.checked_sub(1).and_then(|j| q.get(j));
    let after = match before {
        Some((s, _)) if *s == t => before,
        _ => q.get(i),
    };
    (before, after)
}

/// The value at `t` from its neighbours within `max_age`: `mix(a, b, f)` between two, the
/// one alone otherwise.
fn at<T: Copy>(
    q: &VecDeque<(u64, T)>,
    t: u64,
    max_age: u64,
    mix: impl Fn(&T, &T, f64) -> T,
) -> Option<T> {
    let (before, after) = around(q, t);
    let before = before.filter(|(s, _)| t - s <= max_age);
    let after = after.filter(|(s, _)| s - t <= max_age);
    match (before, after) {
        (Some((ta, a)), Some((tb, b))) if tb > ta => {
            let f = (t - ta) as f64 / (tb - ta) as f64;
            Some(mix(a, b, f))
        }
        (Some((_, a)), _) => Some(*a),
        (None, Some((_, b))) => Some(*b),
        (None, None) => None,
    }
}

impl PoseHistory {
    pub fn new(drone: u32) -> Self {
        Self {
            drone,
            positions: VecDeque::with_capacity(KEEP),
            attitudes: VecDeque::with_capacity(KEEP),
        }
    }

    /// Takes a received pose: the parts its `valid` bits name, at their receive times.
    pub fn offer(&mut self, p: &DronePose) -> Result<(), PoseRefused> {
        if p.drone != self.drone {
            return Err(PoseRefused::WrongDrone {
                got: p.drone,
                want: self.drone,
            });
        }
        if !p.pose.is_finite() {
            return Err(PoseRefused::NotFinite(p.drone));
        }
        let q = &p.pose;
        if p.valid & pose_valid::POSITION != 0 && p.position_ns > 0 {
            push(
                &mut self.positions,
                p.position_ns,
                Vector3::new(q.x, q.y, q.z),
            );
        }
        if p.valid & pose_valid::ATTITUDE != 0 && p.attitude_ns > 0 {
            push(
                &mut self.attitudes,
                p.attitude_ns,
                UnitQuaternion::from_euler_angles(q.roll, q.pitch, q.yaw),
            );
        }
        Ok(())
    }

    /// The pose at `capture_ns`, when both position and attitude have samples within
    /// `max_age_ns` of it; `None` = no pose.
    pub fn at(&self, capture_ns: u64, max_age_ns: u64) -> Option<Pose> {
        let p = at(&self.positions, capture_ns, max_age_ns, |a, b, f| {
            a.lerp(b, f)
        })?;
        let r = at(&self.attitudes, capture_ns, max_age_ns, |a, b, f| {
            // Opposite hemispheres: the short way round (slerp of q and -q is the same turn).
            a.try_slerp(b, f, 1e-12).unwrap_or(*a)
        })?;
        let (roll, pitch, yaw) = r.euler_angles();
        Some(Pose {
            x: p.x,
            y: p.y,
            z: p.z,
            roll,
            pitch,
            yaw,
        })
    }

    /// The newest sample's time of either part (0 = none yet).
    pub fn newest_ns(&self) -> u64 {
        let p = self.positions.back().map_or(0, |s| s.0);
        let a = self.attitudes.back().map_or(0, |s| s.0);
        p.min(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn pose(drone: u32, t: u64, p: [f64; 3], rpy: [f64; 3]) -> DronePose {
        DronePose {
            drone,
            valid: pose_valid::POSITION | pose_valid::ATTITUDE,
            time_ns: t,
            position_ns: t,
            attitude_ns: t,
            pose: Pose {
                x: p[0],
                y: p[1],
                z: p[2],
                roll: rpy[0],
                pitch: rpy[1],
                yaw: rpy[2],
            },
            ..DronePose::default()
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn position_is_linear_and_a_pure_turn_is_linear_in_its_angle() {
        let mut h = PoseHistory::new(1);
        h.offer(&pose(1, 1000 * MS, [0.0, 10.0, 20.0], [0.0, 0.0, 0.1]))
            .unwrap();
        h.offer(&pose(1, 1100 * MS, [4.0, 10.0, 22.0], [0.0, 0.0, 0.5]))
            .unwrap();
        let q = h.at(1025 * MS, 200 * MS).expect("between two samples");
        assert!(
            close(q.x, 1.0) && close(q.y, 10.0) && close(q.z, 20.5),
            "{q:?}"
        );
        assert!(
            close(q.yaw, 0.2) && close(q.roll, 0.0) && close(q.pitch, 0.0),
            "{q:?}"
        );
        // On a sample: that sample exactly.
        let q = h.at(1100 * MS, 200 * MS).unwrap();
        assert!(close(q.x, 4.0) && close(q.yaw, 0.5), "{q:?}");
    }

    #[test]
    fn attitude_takes_the_short_way_across_the_wrap() {
        let mut h = PoseHistory::new(0);
        let pi = std::f64::consts::PI;
        h.offer(&pose(0, 100 * MS, [0.0; 3], [0.0, 0.0, pi - 0.1]))
            .unwrap();
        h.offer(&pose(0, 200 * MS, [0.0; 3], [0.0, 0.0, -pi + 0.1]))
            .unwrap();
        let q = h.at(150 * MS, 200 * MS).unwrap();
        // Halfway is +-pi (facing west), not 0 as a linear mix of the numbers gives.
        assert!(close(q.yaw.abs(), pi), "{q:?}");
        let q = h.at(125 * MS, 200 * MS).unwrap();
        assert!(close(q.yaw, pi - 0.05), "{q:?}");
    }

    #[test]
    fn slerp_of_roll_pitch_and_yaw_matches_the_rotation_halfway() {
        let mut h = PoseHistory::new(0);
        let (a, b) = ([0.1, -0.2, 1.0], [-0.1, 0.3, 1.6]);
        h.offer(&pose(0, MS, [0.0; 3], a)).unwrap();
        h.offer(&pose(0, 41 * MS, [0.0; 3], b)).unwrap();
        let q = h.at(11 * MS, 100 * MS).unwrap();
        let ra = UnitQuaternion::from_euler_angles(a[0], a[1], a[2]);
        let rb = UnitQuaternion::from_euler_angles(b[0], b[1], b[2]);
        let want = ra.slerp(&rb, 0.25);
        let got = UnitQuaternion::from_euler_angles(q.roll, q.pitch, q.yaw);
        assert!(got.angle_to(&want) < 1e-9, "{q:?}");
        // The interpolated rotation is a quarter of the way in angle.
        assert!((ra.angle_to(&got) - 0.25 * ra.angle_to(&rb)).abs() < 1e-9);
    }

    #[test]
    fn position_and_attitude_keep_their_own_times() {
        let mut h = PoseHistory::new(0);
        let mut p = pose(0, 0, [0.0; 3], [0.0, 0.0, 0.0]);
        (p.position_ns, p.attitude_ns) = (100 * MS, 180 * MS);
        h.offer(&p).unwrap();
        let mut p = pose(0, 0, [10.0, 0.0, 0.0], [0.0, 0.0, 0.4]);
        (p.position_ns, p.attitude_ns) = (200 * MS, 220 * MS);
        h.offer(&p).unwrap();
        let q = h.at(190 * MS, 100 * MS).unwrap();
        assert!(close(q.x, 9.0), "position 90 % of the way: {q:?}");
        assert!(close(q.yaw, 0.1), "attitude 25 % of the way: {q:?}");
    }

    #[test]
    fn no_pose_when_the_poses_stop_and_never_a_stale_one() {
        let mut h = PoseHistory::new(0);
        assert_eq!(h.at(5 * MS, 200 * MS), None, "no pose yet");
        for i in 0..10u64 {
            let t = 1000 * MS + i * 20 * MS;
            h.offer(&pose(0, t, [i as f64, 0.0, 20.0], [0.0, 0.0, 0.0]))
                .unwrap();
        }
        // The newest sample came at 1180 ms: held up to max_age after it, not extrapolated.
        let q = h.at(1300 * MS, 200 * MS).unwrap();
        assert!(close(q.x, 9.0), "{q:?}");
        assert_eq!(
            h.at(1381 * MS, 200 * MS),
            None,
            "poses stopped 201 ms before"
        );
        // Before the first sample: only within max_age of it.
        assert!(h.at(900 * MS, 200 * MS).is_some());
        assert_eq!(h.at(799 * MS, 200 * MS), None);
        // Poses resume after a gap: a frame inside the gap, far from both, has none.
        h.offer(&pose(0, 3000 * MS, [50.0, 0.0, 20.0], [0.0; 3]))
            .unwrap();
        assert_eq!(h.at(2000 * MS, 200 * MS), None);
        // Near one end of the gap: that end, held (not mixed with the far one).
        let q = h.at(2900 * MS, 200 * MS).unwrap();
        assert!(close(q.x, 50.0), "{q:?}");
    }

    #[test]
    fn another_drones_pose_a_non_finite_one_and_an_old_repeat_are_not_taken() {
        let mut h = PoseHistory::new(2);
        assert_eq!(
            h.offer(&pose(3, MS, [0.0; 3], [0.0; 3])),
            Err(PoseRefused::WrongDrone { got: 3, want: 2 })
        );
        assert_eq!(
            h.offer(&pose(2, MS, [f64::NAN, 0.0, 0.0], [0.0; 3])),
            Err(PoseRefused::NotFinite(2))
        );
        assert_eq!(h.at(MS, 10 * MS), None);
        h.offer(&pose(2, 10 * MS, [1.0, 0.0, 0.0], [0.0; 3]))
            .unwrap();
        // Older than the newest (a late repeat): not taken, the history stays in order.
        h.offer(&pose(2, 5 * MS, [7.0, 0.0, 0.0], [0.0; 3]))
            .unwrap();
        assert!(close(h.at(5 * MS, 10 * MS).unwrap().x, 1.0));
        // Only the parts its bits name: a position-only message leaves the attitude alone.
        let mut p = pose(2, 20 * MS, [3.0, 0.0, 0.0], [0.0, 0.0, 1.0]);
        p.valid = pose_valid::POSITION;
        h.offer(&p).unwrap();
        let q = h.at(20 * MS, 15 * MS).unwrap();
        assert!(close(q.x, 3.0) && close(q.yaw, 0.0), "{q:?}");
        assert_eq!(h.newest_ns(), 10 * MS);
    }
}
