//! What ingest's two live modes do between receiving and publishing, without IPC: the
//! simulator taking guidance commands, and the image source keeping the autopilot's pose.

use ipc_types::health::Counters;
use ipc_types::messages::{DronePose, GuidanceCommand, GuidanceMode, Origin};
use ipc_types::{Pose, Stage, monotonic_ns};
use sim::Simulator;

/// The health counters every live mode publishes, registered at 0 in this order.
pub fn register(c: &mut Counters) {
    c.register_all(&[
        "steps",
        "frames_sent",
        "render_us",
        "consumer_timeouts",
        "commands_applied",
        "command_latency_us",
        "command_apply_us",
    ]);
}

/// Applies drone `i`'s guidance command to the simulator at its current time. A command
/// with a non-finite velocity or an unknown mode is refused (`commands_invalid`). An
/// applied one counts as `commands_applied`, and `command_latency_us` is set to the age of
/// the frame it reacts to (hold commands sent without a frame carry no capture time), and
/// `command_apply_us` to the time since guidance sent it (its `guidance.send` stamp).
pub fn apply_command(sim: &mut Simulator, i: usize, c: &GuidanceCommand, counters: &mut Counters) {
    let drone = sim.drone_id(i);
    let finite = [c.vx, c.vy, c.vz, c.yaw_rate].iter().all(|v| v.is_finite());
    if !finite || GuidanceMode::from_wire(c.mode).is_none() {
        counters.problem("commands_invalid", format!("drone {drone}: {c:?}"));
        return;
    }
    let now = sim.sim_time();
    match sim.apply_command(drone, c.vx, c.vy, c.vz, c.yaw_rate, now) {
        Ok(()) => {
            counters.add_to("commands_applied", 1);
            let now = monotonic_ns();
            if c.origin.capture_ns > 0 {
                let age = now.saturating_sub(c.origin.capture_ns);
                counters.set_to("command_latency_us", age / 1000);
            }
            if let Some(sent) = c.trace.get(Stage::GuidanceSend) {
                counters.set_to("command_apply_us", now.saturating_sub(sent) / 1000);
            }
        }
        Err(e) => counters.problem("commands_invalid", e),
    }
}

/// The origin of drone `i`'s next frame (capture time and pose are set when it is sent)
/// and its size.
pub fn sim_origin(sim: &Simulator, i: usize) -> (Origin, (u32, u32)) {
    let camera = sim.camera(i);
    let origin = Origin {
        drone: sim.drone_id(i),
        seq: sim.seq(),
        camera,
        ..Origin::default()
    };
    (origin, (camera.width, camera.height))
}

/// The image source's view of the autopilot: the newest `drone/{d}/pose`, used in a frame
/// while it is fresh.
#[derive(Debug, Clone)]
pub struct LivePose {
    drone: u32,
    max_age_ns: u64,
    newest: Option<DronePose>,
}

impl LivePose {
    pub fn new(drone: u32, max_age_ms: u64) -> Self {
        Self {
            drone,
            max_age_ns: max_age_ms.saturating_mul(1_000_000),
            newest: None,
        }
    }

    /// Takes a received pose; one of another drone is refused (`pose_wrong_drone`).
    pub fn offer(&mut self, p: &DronePose, counters: &mut Counters) {
        if p.drone == self.drone {
            self.newest = Some(*p);
        } else {
            counters.problem(
                "pose_wrong_drone",
                format_args!("pose of drone {} on drone {}'s topic", p.drone, self.drone),
            );
        }
    }

    /// The pose for a frame captured now, if a fresh one came (`pose_live`), else `None`
    /// (`pose_stale`: the frame keeps its CSV pose).
    pub fn current(&self, counters: &mut Counters) -> Option<Pose> {
        let live = self
            .newest
            .filter(|p| p.is_fresh(monotonic_ns(), self.max_age_ns))
            .map(|p| p.pose);
        counters.add_to(
            if live.is_some() {
                "pose_live"
            } else {
                "pose_stale"
            },
            1,
        );
        live
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::messages::pose_valid;

    #[test]
    fn a_live_pose_is_used_while_fresh_and_another_drones_is_refused() {
        let mut c = Counters::default();
        let mut live = LivePose::new(2, 500);
        assert_eq!(live.current(&mut c), None);
        let mut p = DronePose {
            drone: 3,
            valid: pose_valid::POSITION | pose_valid::ATTITUDE,
            position_ns: monotonic_ns(),
            attitude_ns: monotonic_ns(),
            ..DronePose::default()
        };
        p.pose.z = 12.0;
        live.offer(&p, &mut c);
        assert_eq!(c.value("pose_wrong_drone"), Some(1));
        p.drone = 2;
        live.offer(&p, &mut c);
        assert_eq!(live.current(&mut c).map(|q| q.z), Some(12.0));
        assert_eq!(
            (c.value("pose_live"), c.value("pose_stale")),
            (Some(1), Some(1))
        );
    }
}
