//! skyweave's simulator as RTP/H.264 cameras (`skyweave-sim-camera`): the configured
//! simulated drones rendered with `sim` as ingest's sim source renders them, each drone's
//! frames encoded with x264enc (zerolatency) and sent as RTP to its UDP port on loopback,
//! and each drone's pose published on `drone/{d}/pose` as its autopilot would (the MAVLink
//! bridge's topic), stamped with the frame's capture time. Guidance commands on
//! `drone/{d}/command` fly the simulated drones, so a `source = "video"` deployment closes
//! the loop as the simulated one does.
//!
//! [`codec`] is H.264 in process (the evaluation's roundtrip, the decode benchmark);
//! [`rtp`] the sender and its time base.

pub mod codec;
pub mod rtp;

use ipc_types::Pose;
use ipc_types::messages::{DronePose, pose_valid};
use sim::Simulator;

/// Drone index `i`'s pose as its autopilot would report it, known at `capture_ns`
/// (position, velocity and attitude of the same instant).
pub fn drone_pose(sim: &Simulator, i: usize, capture_ns: u64) -> DronePose {
    let pose: Pose = sim.drone_pose(i);
    let [vx, vy, vz] = sim.drone_velocity(i);
    DronePose {
        drone: sim.drone_id(i),
        valid: pose_valid::POSITION | pose_valid::ATTITUDE,
        time_ns: capture_ns,
        position_ns: capture_ns,
        attitude_ns: capture_ns,
        pose,
        vx,
        vy,
        vz,
        rel_alt_m: pose.z,
        boot_ms: (sim.sim_time() * 1000.0) as u32,
        system_id: sim.drone_id(i) + 1,
        ..DronePose::default()
    }
}

/// Why the list of destinations is refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DestinationError {
    #[error("--ports: {given} port(s) for {drones} drone(s): give one a drone, in [[drone]] order")]
    Count { given: usize, drones: usize },
    #[error("--ports: port {0} is given twice")]
    Twice(u16),
    #[error("--ports: port {0} is another drone's RTCP port (its RTP port + 1)")]
    RtcpPort(u16),
    #[error("--host must be a loopback or local address, not empty")]
    Host,
}

/// One destination a drone, in drone order: `host:ports[i]`.
pub fn destinations(
    host: &str,
    ports: &[u16],
    drones: usize,
) -> Result<Vec<rtp::Destination>, DestinationError> {
    if host.trim().is_empty() {
        return Err(DestinationError::Host);
    }
    if ports.len() != drones {
        return Err(DestinationError::Count {
            given: ports.len(),
            drones,
        });
    }
    for (i, p) in ports.iter().enumerate() {
        if ports[..i].contains(p) {
            return Err(DestinationError::Twice(*p));
        }
        if ports.iter().any(|&q| q.checked_add(1) == Some(*p)) {
            return Err(DestinationError::RtcpPort(*p));
        }
    }
    Ok(ports
        .iter()
        .map(|&port| rtp::Destination {
            host: host.to_string(),
            port,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn destinations_one_a_drone_and_distinct() {
        let d = destinations("127.0.0.1", &[5600, 5602], 2).expect("two");
        assert_eq!(d[1].port, 5602);
        assert_eq!(
            destinations("127.0.0.1", &[5600, 5601], 2),
            Err(DestinationError::RtcpPort(5601))
        );
        assert_eq!(
            destinations("127.0.0.1", &[5600], 2),
            Err(DestinationError::Count {
                given: 1,
                drones: 2
            })
        );
        assert_eq!(
            destinations("127.0.0.1", &[5600, 5600], 2),
            Err(DestinationError::Twice(5600))
        );
        assert_eq!(destinations(" ", &[1], 1), Err(DestinationError::Host));
    }

    #[test]
    fn the_pose_is_the_simulators_at_the_capture_time() {
        let text = "[[drone]]\nid = 3\nstart = [1.0, 2.0, 15.0]\nyaw_deg = 90.0\n";
        let cfg = ipc_types::DeploymentConfig::parse(text, "t.toml").expect("config");
        let mut sim = Simulator::new(&cfg).expect("sim");
        sim.step(1.0 / 30.0);
        let p = drone_pose(&sim, 0, 777);
        assert_eq!((p.drone, p.position_ns, p.attitude_ns), (3, 777, 777));
        assert!(p.is_fresh(777, 1));
        assert_eq!(p.pose, sim.drone_pose(0));
        assert!((p.pose.z - 15.0).abs() < 0.5, "{:?}", p.pose);
    }
}
