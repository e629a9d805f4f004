//! Topics of the fabric, each with the payload type it carries. All names start with
//! `skyweave/`; the event service that wakes a topic's receivers has the same name as the
//! topic.
//!
//! A [`Topic<T>`] is made by one of the functions of [`topic`] and carries `T`, so a
//! sender or receiver of the wrong message type does not compile. [`TopicId`] is the same
//! channel without its type (parsed from a name on a command line); [`TopicId::visit`]
//! hands it back typed, so a probe or a recorder learns each topic's type from here and
//! nowhere else.

use std::fmt;
use std::marker::PhantomData;

use crate::messages::{
    Detections, DronePose, Embeddings, Frame, GlobalTracks, GuidanceCommand, Message, SimTruth,
    TargetSelection, Targets, Traced, TrackEmbeddings, Tracks,
};

pub const PREFIX: &str = "skyweave";

/// A channel of the fabric, without its payload type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TopicId {
    Frame(u32),
    Detections(u32),
    /// Appearance embeddings of each detection (the embedder).
    Embeddings(u32),
    Tracks(u32),
    /// Appearance of each per-drone track (the tracker, with appearance).
    TrackEmbeddings(u32),
    Targets(u32),
    Command(u32),
    Select(u32),
    /// The drone's pose from its autopilot (MAVLink bridge).
    Pose(u32),
    GlobalTracks,
    SimTruth,
}

/// A topic that carries `T`.
pub struct Topic<T: ?Sized> {
    id: TopicId,
    payload: PhantomData<fn() -> Box<T>>,
}

impl<T: ?Sized> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T: ?Sized> Copy for Topic<T> {}

impl<T: ?Sized> PartialEq for Topic<T> {
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
    }
}
impl<T: ?Sized> Eq for Topic<T> {}

impl<T: ?Sized> fmt::Debug for Topic<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Topic({self})")
    }
}

impl<T: ?Sized> fmt::Display for Topic<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.id.fmt(f)
    }
}

impl<T: ?Sized> Topic<T> {
    const fn new(id: TopicId) -> Self {
        Self {
            id,
            payload: PhantomData,
        }
    }

    /// The channel without its type.
    pub fn id(&self) -> TopicId {
        self.id
    }

    /// The drone of a per-drone topic.
    pub fn drone(&self) -> Option<u32> {
        self.id.drone()
    }
}

/// The topics, by what they carry.
pub mod topic {
    use super::*;

    /// Drone `d`'s camera frames: a [`crate::FrameHeader`] and the pixels.
    pub const fn frame(d: u32) -> Topic<Frame> {
        Topic::new(TopicId::Frame(d))
    }
    /// The detector's boxes in drone `d`'s frame: class, score, pixels.
    pub const fn detections(d: u32) -> Topic<Detections> {
        Topic::new(TopicId::Detections(d))
    }
    /// One re-identification embedding per detection of drone `d`'s frame, keyed by the
    /// detections' origin.
    pub const fn embeddings(d: u32) -> Topic<Embeddings> {
        Topic::new(TopicId::Embeddings(d))
    }
    /// Drone `d`'s tracker: every track of the frame, its id, box, state and whether it is
    /// the one followed.
    pub const fn tracks(d: u32) -> Topic<Tracks> {
        Topic::new(TopicId::Tracks(d))
    }
    /// The appearance (running-mean embedding) of drone `d`'s tracks, keyed by the tracks'
    /// origin.
    pub const fn track_embeddings(d: u32) -> Topic<TrackEmbeddings> {
        Topic::new(TopicId::TrackEmbeddings(d))
    }
    /// Drone `d`'s tracks placed on the ground by the localizer: ENU position and covariance.
    pub const fn targets(d: u32) -> Topic<Targets> {
        Topic::new(TopicId::Targets(d))
    }
    /// Guidance's velocity and yaw-rate set-point for drone `d` (to the simulator or the
    /// MAVLink bridge).
    pub const fn command(d: u32) -> Topic<GuidanceCommand> {
        Topic::new(TopicId::Command(d))
    }
    /// The operator's choice of whom drone `d` follows.
    pub const fn select(d: u32) -> Topic<TargetSelection> {
        Topic::new(TopicId::Select(d))
    }
    /// Drone `d`'s pose from its autopilot.
    pub const fn pose(d: u32) -> Topic<DronePose> {
        Topic::new(TopicId::Pose(d))
    }
    /// The global tracker: every unique object of all drones, its global id, position,
    /// contributors and the live count.
    pub const fn global_tracks() -> Topic<GlobalTracks> {
        Topic::new(TopicId::GlobalTracks)
    }
    /// Simulator ground truth (evaluation only; no production service reads it).
    pub const fn sim_truth() -> Topic<SimTruth> {
        Topic::new(TopicId::SimTruth)
    }
}

/// What to do with a topic once its type is known: see [`TopicId::visit`].
pub trait TopicVisitor {
    type Output;
    /// A frame topic (pixels with a header in shared memory).
    fn frame(self, topic: Topic<Frame>) -> Self::Output;
    /// A message topic whose messages carry an origin and trace stamps.
    fn traced<T: Message + Traced>(self, topic: Topic<T>) -> Self::Output;
    /// A message topic without trace stamps (selections, poses, truth).
    fn plain<T: Message>(self, topic: Topic<T>) -> Self::Output;
}

impl TopicId {
    /// Parses the name with or without the `skyweave/` prefix (`drone/0/frame`, `global/tracks`).
    pub fn parse(s: &str) -> Option<TopicId> {
        let s = s.strip_prefix("skyweave/").unwrap_or(s);
        match s {
            "global/tracks" => return Some(TopicId::GlobalTracks),
            "sim/truth" => return Some(TopicId::SimTruth),
            _ => {}
        }
        let rest = s.strip_prefix("drone/")?;
        let (d, kind) = rest.split_once('/')?;
        let d: u32 = d.parse().ok()?;
        Some(match kind {
            "frame" => TopicId::Frame(d),
            "detections" => TopicId::Detections(d),
            "embeddings" => TopicId::Embeddings(d),
            "tracks" => TopicId::Tracks(d),
            "track_embeddings" => TopicId::TrackEmbeddings(d),
            "targets" => TopicId::Targets(d),
            "command" => TopicId::Command(d),
            "select" => TopicId::Select(d),
            "pose" => TopicId::Pose(d),
            _ => return None,
        })
    }

    pub fn drone(&self) -> Option<u32> {
        match *self {
            TopicId::Frame(d)
            | TopicId::Detections(d)
            | TopicId::Embeddings(d)
            | TopicId::Tracks(d)
            | TopicId::TrackEmbeddings(d)
            | TopicId::Targets(d)
            | TopicId::Command(d)
            | TopicId::Select(d)
            | TopicId::Pose(d) => Some(d),
            TopicId::GlobalTracks | TopicId::SimTruth => None,
        }
    }

    /// Calls the visitor with this topic, typed: the one place where a channel's name meets
    /// its payload type.
    pub fn visit<V: TopicVisitor>(self, v: V) -> V::Output {
        match self {
            TopicId::Frame(d) => v.frame(topic::frame(d)),
            TopicId::Detections(d) => v.traced(topic::detections(d)),
            TopicId::Embeddings(d) => v.traced(topic::embeddings(d)),
            TopicId::Tracks(d) => v.traced(topic::tracks(d)),
            TopicId::TrackEmbeddings(d) => v.traced(topic::track_embeddings(d)),
            TopicId::Targets(d) => v.traced(topic::targets(d)),
            TopicId::Command(d) => v.traced(topic::command(d)),
            TopicId::GlobalTracks => v.traced(topic::global_tracks()),
            TopicId::Select(d) => v.plain(topic::select(d)),
            TopicId::Pose(d) => v.plain(topic::pose(d)),
            TopicId::SimTruth => v.plain(topic::sim_truth()),
        }
    }
}

impl fmt::Display for TopicId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TopicId::Frame(d) => write!(f, "{PREFIX}/drone/{d}/frame"),
            TopicId::Detections(d) => write!(f, "{PREFIX}/drone/{d}/detections"),
            TopicId::Embeddings(d) => write!(f, "{PREFIX}/drone/{d}/embeddings"),
            TopicId::Tracks(d) => write!(f, "{PREFIX}/drone/{d}/tracks"),
            TopicId::TrackEmbeddings(d) => write!(f, "{PREFIX}/drone/{d}/track_embeddings"),
            TopicId::Targets(d) => write!(f, "{PREFIX}/drone/{d}/targets"),
            TopicId::Command(d) => write!(f, "{PREFIX}/drone/{d}/command"),
            TopicId::Select(d) => write!(f, "{PREFIX}/drone/{d}/select"),
            TopicId::Pose(d) => write!(f, "{PREFIX}/drone/{d}/pose"),
            TopicId::GlobalTracks => write!(f, "{PREFIX}/global/tracks"),
            TopicId::SimTruth => write!(f, "{PREFIX}/sim/truth"),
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
            TopicId::Frame(3),
            TopicId::Detections(0),
            TopicId::Embeddings(6),
            TopicId::Tracks(1),
            TopicId::TrackEmbeddings(7),
            TopicId::Targets(2),
            TopicId::Command(15),
            TopicId::Select(4),
            TopicId::Pose(5),
            TopicId::GlobalTracks,
            TopicId::SimTruth,
        ] {
            assert_eq!(TopicId::parse(&t.to_string()), Some(t));
        }
        assert_eq!(TopicId::parse("drone/7/frame"), Some(TopicId::Frame(7)));
        assert_eq!(
            TopicId::parse("skyweave/drone/2/pose"),
            Some(TopicId::Pose(2))
        );
        assert_eq!(TopicId::parse("drone/x/frame"), None);
        assert_eq!(TopicId::parse("drone/1/nope"), None);
    }

    /// Names each topic's payload as the visitor sees it.
    struct TypeName;
    impl TopicVisitor for TypeName {
        type Output = (String, &'static str);
        fn frame(self, t: Topic<Frame>) -> Self::Output {
            (t.to_string(), "frame")
        }
        fn traced<T: Message + Traced>(self, t: Topic<T>) -> Self::Output {
            (t.to_string(), std::any::type_name::<T>())
        }
        fn plain<T: Message>(self, t: Topic<T>) -> Self::Output {
            (t.to_string(), std::any::type_name::<T>())
        }
    }

    #[test]
    fn a_parsed_topic_comes_back_with_its_payload_type() {
        let (name, ty) = TopicId::parse("drone/3/tracks")
            .map(|t| t.visit(TypeName))
            .unzip();
        assert_eq!(name.as_deref(), Some("skyweave/drone/3/tracks"));
        assert_eq!(ty, Some(std::any::type_name::<Tracks>()));
        let (_, ty) = TopicId::Pose(1).visit(TypeName);
        assert_eq!(ty, std::any::type_name::<DronePose>());
        assert_eq!(topic::command(2).id(), TopicId::Command(2));
        assert_eq!(topic::frame(0).id().visit(TypeName).1, "frame");
    }
}
