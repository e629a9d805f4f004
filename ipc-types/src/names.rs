//! Service names of every topic. All start with `skyweave/`; the event service that wakes a
//! topic's receivers has the same name as the topic.

use std::fmt;

pub const PREFIX: &str = "skyweave";

/// A topic of the fabric.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    Frame(u32),
    Detections(u32),
    Tracks(u32),
    Targets(u32),
    Command(u32),
    Select(u32),
    /// The drone's pose from its autopilot (MAVLink bridge).
    Pose(u32),
    GlobalTracks,
    SimTruth,
}

impl Topic {
    /// Parses the name with or without the `skyweave/` prefix (`drone/0/frame`, `global/tracks`).
    pub fn parse(s: &str) -> Option<Topic> {
        let s = s.strip_prefix("skyweave/").unwrap_or(s);
        match s {
            "global/tracks" => return Some(Topic::GlobalTracks),
            "sim/truth" => return Some(Topic::SimTruth),
            _ => {}
        }
        let rest = s.strip_prefix("drone/")?;
        let (d, kind) = rest.split_once('/')?;
        let d: u32 = d.parse().ok()?;
        Some(match kind {
            "frame" => Topic::Frame(d),
            "detections" => Topic::Detections(d),
            "tracks" => Topic::Tracks(d),
            "targets" => Topic::Targets(d),
            "command" => Topic::Command(d),
            "select" => Topic::Select(d),
            "pose" => Topic::Pose(d),
            _ => return None,
        })
    }

    pub fn drone(&self) -> Option<u32> {
        match *self {
            Topic::Frame(d)
            | Topic::Detections(d)
            | Topic::Tracks(d)
            | Topic::Targets(d)
            | Topic::Command(d)
            | Topic::Select(d)
            | Topic::Pose(d) => Some(d),
            Topic::GlobalTracks | Topic::SimTruth => None,
        }
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Topic::Frame(d) => write!(f, "{PREFIX}/drone/{d}/frame"),
            Topic::Detections(d) => write!(f, "{PREFIX}/drone/{d}/detections"),
            Topic::Tracks(d) => write!(f, "{PREFIX}/drone/{d}/tracks"),
            Topic::Targets(d) => write!(f, "{PREFIX}/drone/{d}/targets"),
            Topic::Command(d) => write!(f, "{PREFIX}/drone/{d}/command"),
            Topic::Select(d) => write!(f, "{PREFIX}/drone/{d}/select"),
            Topic::Pose(d) => write!(f, "{PREFIX}/drone/{d}/pose"),
            Topic::GlobalTracks => write!(f, "{PREFIX}/global/tracks"),
            Topic::SimTruth => write!(f, "{PREFIX}/sim/truth"),
        }
    }
}

/// `skyweave/health/{service}`, where `service` is a unit name such as `ingest` or `tracker-2`.
pub fn health(service: &str) -> String {
    format!("{PREFIX}/health/{service}")
}

/// Prefix that every health service name starts with (for discovery).
pub fn health_prefix() -> String {
    format!("{PREFIX}/health/")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for t in [
            Topic::Frame(3),
            Topic::Detections(0),
            Topic::Tracks(1),
            Topic::Targets(2),
            Topic::Command(15),
            Topic::Select(4),
            Topic::Pose(5),
            Topic::GlobalTracks,
            Topic::SimTruth,
        ] {
            assert_eq!(Topic::parse(&t.to_string()), Some(t));
        }
        assert_eq!(Topic::parse("drone/7/frame"), Some(Topic::Frame(7)));
        assert_eq!(Topic::parse("skyweave/drone/2/pose"), Some(Topic::Pose(2)));
        assert_eq!(Topic::parse("drone/x/frame"), None);
        assert_eq!(Topic::parse("drone/1/nope"), None);
    }
}
