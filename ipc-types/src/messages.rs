//! Message types of every topic (the book: reference/topics.md). All are `#[repr(C)]`, fixed-size and
//! `ZeroCopySend`, so they are written in place in shared memory and read without copying.
//! Enums travel as their `u32` wire value and are decoded with a checked `from_wire`.

use bytemuck::Zeroable;
use iceoryx2::prelude::ZeroCopySend;

use crate::camera::{CameraInfo, Pose};
use crate::fixed::{FixedList, FixedStr};
use crate::geometry::BoxPx;

/// Most drones one fabric serves.
pub const MAX_DRONES: usize = 16;
/// Boxes a detector may report for one frame (the paper's scenes have six people).
pub const MAX_DETECTIONS: usize = 256;
/// Tracks one drone's tracker may report at once.
pub const MAX_TRACKS: usize = 256;
/// Localized targets in one message.
pub const MAX_TARGETS: usize = 256;
/// Unique world objects the global tracker may report.
pub const MAX_GLOBAL_TRACKS: usize = 256;
/// Per-drone tracks recorded as contributing to one global object.
pub const MAX_CONTRIBUTORS: usize = 8;
/// Simulated actors in one truth message.
pub const MAX_ACTORS: usize = 128;
/// Truth boxes per drone in one truth message.
pub const MAX_TRUTH_BOXES: usize = 128;
/// Counters one health message may carry (a probe of the default deployment's 21 topics
/// publishes 8 each).
pub const MAX_COUNTERS: usize = 256;
/// Trace stamps per message, one per [`Stage`] (room for a few more).
pub const MAX_STAGES: usize = 20;
/// Floats of one re-identification embedding (the bundled `models/reid-*.onnx` gives 128).
pub const EMBEDDING_DIM: usize = 128;
/// Embeddings one `drone/{d}/embeddings` message carries: the first this many detections of
/// the frame (a step's cap on crops is at most this per drone).
pub const MAX_EMBEDDINGS: usize = 64;
/// Per-drone tracks whose appearance one `drone/{d}/track_embeddings` message carries.
pub const MAX_TRACK_EMBEDDINGS: usize = 64;

/// Pixel layout of a frame payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// 8-bit R, G, B interleaved, rows `stride` bytes apart.
    Rgb8 = 1,
}

impl PixelFormat {
    pub fn from_wire(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::Rgb8),
            _ => None,
        }
    }

    pub fn bytes_per_pixel(self) -> usize {
        match self {
            Self::Rgb8 => 3,
        }
    }
}

/// The stages a message passes; each writes its stamp into [`Trace`] at its own index (the
/// wire value; later stages keep their index when one is added, so [`Stage::ALL`] gives the
/// pipeline order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    Capture = 0,
    IngestSend = 1,
    DetectorRecv = 2,
    DetectorInferDone = 3,
    DetectorSend = 4,
    TrackerRecv = 5,
    TrackerSend = 6,
    LocalizerRecv = 7,
    LocalizerSend = 8,
    GuidanceRecv = 9,
    GuidanceSend = 10,
    GlobalRecv = 11,
    GlobalSend = 12,
    SimApply = 13,
    /// The detector took the batch the frame is in: its batching wait ends, the frames'
    /// preprocessing (letterbox into the model input) begins.
    DetectorBatch = 14,
    /// Every frame of the batch is in the model input.
    DetectorPreprocessed = 15,
    /// [`Stage::DetectorPreprocessed`] plus the time the model runs themselves took (ONNX
    /// Runtime's `run`, summed over the batch's runs); from here to
    /// [`Stage::DetectorInferDone`] is decoding, NMS and mapping boxes back to the drones.
    DetectorModelDone = 16,
    /// The embedder took the frame's detections: cropping from the frame begins.
    EmbedderRecv = 17,
    /// The frame's embeddings are published (crops, the batched re-id model, normalising).
    EmbedderSend = 18,
}

impl Stage {
    pub const ALL: [Stage; 19] = [
        Stage::Capture,
        Stage::IngestSend,
        Stage::DetectorRecv,
        Stage::DetectorBatch,
        Stage::DetectorPreprocessed,
        Stage::DetectorModelDone,
        Stage::DetectorInferDone,
        Stage::DetectorSend,
        Stage::TrackerRecv,
        Stage::TrackerSend,
        Stage::LocalizerRecv,
        Stage::LocalizerSend,
        Stage::GuidanceRecv,
        Stage::GuidanceSend,
        Stage::GlobalRecv,
        Stage::GlobalSend,
        Stage::SimApply,
        // After the detector's send, beside the tracker (listed last so that the earlier
        // stages keep their places in this list).
        Stage::EmbedderRecv,
        Stage::EmbedderSend,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Capture => "capture",
            Stage::IngestSend => "ingest.send",
            Stage::DetectorRecv => "detector.recv",
            Stage::DetectorInferDone => "detector.infer",
            Stage::DetectorSend => "detector.send",
            Stage::TrackerRecv => "tracker.recv",
            Stage::TrackerSend => "tracker.send",
            Stage::LocalizerRecv => "localizer.recv",
            Stage::LocalizerSend => "localizer.send",
            Stage::GuidanceRecv => "guidance.recv",
            Stage::GuidanceSend => "guidance.send",
            Stage::GlobalRecv => "global.recv",
            Stage::GlobalSend => "global.send",
            Stage::SimApply => "sim.apply",
            Stage::DetectorBatch => "detector.batch",
            Stage::DetectorPreprocessed => "detector.preprocessed",
            Stage::DetectorModelDone => "detector.model",
            Stage::EmbedderRecv => "embedder.recv",
            Stage::EmbedderSend => "embedder.send",
        }
    }
}

/// One `CLOCK_MONOTONIC` timestamp (ns) per stage passed; 0 = not passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Trace {
    pub stamps_ns: [u64; MAX_STAGES],
}

impl Trace {
    pub fn stamp(&mut self, stage: Stage, now_ns: u64) {
        self.stamps_ns[stage as usize] = now_ns;
    }

    pub fn get(&self, stage: Stage) -> Option<u64> {
        match self.stamps_ns[stage as usize] {
            0 => None,
            t => Some(t),
        }
    }

    /// Nanoseconds from `from` to `to`, when both were stamped in that order.
    pub fn span_ns(&self, from: Stage, to: Stage) -> Option<u64> {
        let (a, b) = (self.get(from)?, self.get(to)?);
        b.checked_sub(a)
    }

    /// The stages stamped, in pipeline order, with their times.
    pub fn stamped(&self) -> impl Iterator<Item = (Stage, u64)> + '_ {
        Stage::ALL
            .iter()
            .filter_map(|&s| self.get(s).map(|t| (s, t)))
    }
}

/// Where a message comes from: the drone, its frame, when it was captured, the drone's pose
/// and camera at that moment. Copied forward by every stage.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Origin {
    pub drone: u32,
    /// Flag bits, [`origin_flags`] (named when it was reserved, so every literal that zeroes
    /// it, "no flags", stays as it is).
    pub _reserved: u32,
    pub seq: u64,
    pub capture_ns: u64,
    pub pose: Pose,
    pub camera: CameraInfo,
}

/// Bits of [`Origin`]'s flag word.
pub mod origin_flags {
    /// The frame had no autopilot pose near its capture time (`ingest.pose_max_age_ms`):
    /// its `pose` is not where the drone was, and nothing may be placed in the world with it.
    pub const NO_POSE: u32 = 1;
}

impl Origin {
    /// Whether the frame this comes from had no pose ([`origin_flags::NO_POSE`]).
    pub fn no_pose(&self) -> bool {
        self._reserved & origin_flags::NO_POSE != 0
    }

    /// Sets or clears [`origin_flags::NO_POSE`].
    pub fn set_no_pose(&mut self, no_pose: bool) {
        if no_pose {
            self._reserved |= origin_flags::NO_POSE;
        } else {
            self._reserved &= !origin_flags::NO_POSE;
        }
    }
}

/// User header of a `drone/{d}/frame` sample; the pixels are the `[u8]` payload.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct FrameHeader {
    pub origin: Origin,
    pub trace: Trace,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: u32,
    /// [`PixelFormat`] wire value.
    pub pixel_format: u32,
    /// Bytes of pixel data the sender wrote.
    pub payload_len: u64,
}

/// Why a frame cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("unknown pixel format {0}")]
    UnknownPixelFormat(u32),
    #[error(
        "header says {width}x{height} with stride {stride}, which needs {needed} bytes, but the payload has {actual}"
    )]
    SizeMismatch {
        width: u32,
        height: u32,
        stride: u32,
        needed: u64,
        actual: u64,
    },
    #[error("stride {stride} is shorter than a row of {width} pixels")]
    StrideTooShort { width: u32, stride: u32 },
    #[error("frame of {width}x{height} is empty")]
    Empty { width: u32, height: u32 },
}

impl FrameHeader {
    /// Describes a tightly packed RGB8 frame of `width` x `height` from `origin` (the sender
    /// presets `payload_len`; the trace is left to the caller).
    pub fn set_rgb8(&mut self, origin: Origin, width: u32, height: u32) {
        self.origin = origin;
        self.width = width;
        self.height = height;
        self.stride = width * PixelFormat::Rgb8.bytes_per_pixel() as u32;
        self.pixel_format = PixelFormat::Rgb8 as u32;
    }

    /// Checks that the header describes exactly the payload that came with it.
    pub fn validate(&self, payload_len: usize) -> Result<PixelFormat, FrameError> {
        let fmt = PixelFormat::from_wire(self.pixel_format)
            .ok_or(FrameError::UnknownPixelFormat(self.pixel_format))?;
        if self.width == 0 || self.height == 0 {
            return Err(FrameError::Empty {
                width: self.width,
                height: self.height,
            });
        }
        let row = self.width as u64 * fmt.bytes_per_pixel() as u64;
        if (self.stride as u64) < row {
            return Err(FrameError::StrideTooShort {
                width: self.width,
                stride: self.stride,
            });
        }
        let needed = self.stride as u64 * self.height as u64;
        if needed != payload_len as u64 || self.payload_len != payload_len as u64 {
            return Err(FrameError::SizeMismatch {
                width: self.width,
                height: self.height,
                stride: self.stride,
                needed,
                actual: payload_len as u64,
            });
        }
        Ok(fmt)
    }
}

/// One detected object in a drone's own pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Detection {
    pub bbox: BoxPx,
    pub score: f32,
    pub class_id: u32,
}

/// `drone/{d}/detections`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Detections {
    pub origin: Origin,
    pub trace: Trace,
    pub detections: FixedList<Detection, MAX_DETECTIONS>,
}

/// One L2-normalised appearance embedding (unit length), or all zeros for a detection whose
/// crop was left out by the cap.
#[derive(Debug, Clone, Copy, PartialEq, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Embedding {
    pub v: [f32; EMBEDDING_DIM],
}

impl Default for Embedding {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl Embedding {
    /// Whether the detection has an embedding (a left-out crop's is all zeros).
    pub fn is_present(&self) -> bool {
        self.v.iter().any(|&x| x != 0.0)
    }

    /// Cosine similarity of two unit embeddings (their dot product).
    pub fn dot(&self, other: &Embedding) -> f32 {
        self.v.iter().zip(&other.v).map(|(a, b)| a * b).sum()
    }
}

/// `drone/{d}/embeddings`: the appearance of each detection of one frame, keyed by the same
/// [`Origin`] (drone, seq, capture time) as the frame's [`Detections`]. `embeddings[i]` belongs
/// to `detections[i]` of that message, in its order. A detection without an embedding (its
/// crop left out by the per-step cap, or beyond [`MAX_EMBEDDINGS`]) has an all-zero entry when
/// `i < embeddings.len()`, or none at all past it; `left_out` counts both, so
/// `detections == present + left_out`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Embeddings {
    pub origin: Origin,
    pub trace: Trace,
    /// Detections of the frame (the length of the matching [`Detections`] list).
    pub detections: u32,
    /// Detections of the frame whose crop was not embedded (the cap on crops per step).
    pub left_out: u32,
    /// Crops of the whole step (every drone) in the model's batch this frame was in.
    pub step_crops: u32,
    /// Time the step's embedding took (crops, model, normalising), microseconds.
    pub step_us: u32,
    pub embeddings: FixedList<Embedding, MAX_EMBEDDINGS>,
}

impl Embeddings {
    /// The embedding of detection `i`, if it has one.
    pub fn of(&self, i: usize) -> Option<&Embedding> {
        self.embeddings.as_slice().get(i).filter(|e| e.is_present())
    }
}

/// One per-drone track's appearance: the running mean of the embeddings of the detections it
/// matched, L2-normalised, each component quantised to `i8` (`round(127 x)`): 136 bytes, not
/// the 520 of `f32`, so that the companion topic costs little of `fabric.shm_budget_mib`. The
/// cosine of two of them is within about 0.005 of the `f32` one (a unit test checks it).
#[derive(Debug, Clone, Copy, PartialEq, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct TrackEmbedding {
    /// The per-drone track id (as in `drone/{d}/tracks` and `targets`).
    pub track_id: u64,
    pub q: [i8; EMBEDDING_DIM],
}

impl Default for TrackEmbedding {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl TrackEmbedding {
    /// Quantises the unit vector `v` (of [`EMBEDDING_DIM`] floats; `None` if it has not that
    /// length, or is not finite, or is zero).
    pub fn quantise(track_id: u64, v: &[f32]) -> Option<Self> {
        if v.len() != EMBEDDING_DIM || !v.iter().all(|x| x.is_finite()) {
            return None;
        }
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        if norm <= 0.0 {
            return None;
        }
        let mut q = [0i8; EMBEDDING_DIM];
        for (o, x) in q.iter_mut().zip(v) {
            *o = (x / norm * 127.0).round().clamp(-127.0, 127.0) as i8;
        }
        q.iter().any(|&x| x != 0).then_some(Self { track_id, q })
    }

    /// The embedding as a unit vector into `out`; false for an all-zero one.
    pub fn unit_into(&self, out: &mut [f32; EMBEDDING_DIM]) -> bool {
        let norm = self
            .q
            .iter()
            .map(|&x| (x as f32) * (x as f32))
            .sum::<f32>()
            .sqrt();
        if norm <= 0.0 {
            return false;
        }
        for (o, &x) in out.iter_mut().zip(&self.q) {
            *o = x as f32 / norm;
        }
        true
    }
}

/// `drone/{d}/track_embeddings`: the appearance of drone `d`'s tracks at one frame, keyed by
/// that frame's [`Origin`] (the same as its `tracks` message and the `targets` made from
/// it), published by the tracker beside `drone/{d}/tracks` when it has appearance (the
/// `deepsort` preset with embeddings). Tracks without an embedding have no entry; entries
/// past [`MAX_TRACK_EMBEDDINGS`] are counted in `left_out`. The global tracker joins them
/// with the targets by (drone, track id).
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct TrackEmbeddings {
    pub origin: Origin,
    pub trace: Trace,
    /// Tracks with an embedding that did not fit.
    pub left_out: u32,
    pub _reserved: u32,
    pub tracks: FixedList<TrackEmbedding, MAX_TRACK_EMBEDDINGS>,
}

impl TrackEmbeddings {
    /// The entry of per-drone track `track_id`, if it has one.
    pub fn of(&self, track_id: u64) -> Option<&TrackEmbedding> {
        self.tracks.iter().find(|t| t.track_id == track_id)
    }
}

/// Life stage of a track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackState {
    /// Seen, not yet `min_hits` times.
    Tentative = 0,
    Confirmed = 1,
    /// Not matched this frame; coasting on its prediction.
    Lost = 2,
}

impl TrackState {
    pub fn from_wire(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::Tentative),
            1 => Some(Self::Confirmed),
            2 => Some(Self::Lost),
            _ => None,
        }
    }
}

/// One per-drone track.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Track {
    pub id: u64,
    pub bbox: BoxPx,
    /// Velocity of the box centre, pixels per second.
    pub vx: f32,
    pub vy: f32,
    pub score: f32,
    /// [`TrackState`] wire value.
    pub state: u32,
    /// Frames since the track was born.
    pub age: u32,
    pub hits: u32,
    pub frames_since_update: u32,
    pub class_id: u32,
}

/// State of the target that the tracker follows for guidance (the paper's re-acquisition).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FollowStatus {
    /// Nothing is followed.
    Idle = 0,
    /// The followed track is matched.
    Following = 1,
    /// The followed track is missing; `candidate_id` (if any) is the closest() candidate.
    Reacquiring = 2,
    /// Neither the track nor a candidate survived `max_age` frames.
    Lost = 3,
}

impl FollowStatus {
    pub fn from_wire(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::Idle),
            1 => Some(Self::Following),
            2 => Some(Self::Reacquiring),
            3 => Some(Self::Lost),
            _ => None,
        }
    }
}

/// Whom the drone's tracker follows for guidance, and how that is going (part of
/// `drone/{d}/tracks`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct FollowState {
    /// [`FollowStatus`] wire value.
    pub status: u32,
    /// Frames the followed track has been missing.
    pub frames_missing: u32,
    /// 0 = none.
    pub followed_id: u64,
    /// 0 = none.
    pub candidate_id: u64,
    /// Last box of the followed track while it was seen.
    pub last_box: BoxPx,
    /// Switches to a re-acquired track so far (each is an identity switch).
    pub switches: u32,
    pub _reserved: u32,
}

/// `drone/{d}/tracks`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Tracks {
    pub origin: Origin,
    pub trace: Trace,
    pub follow: FollowState,
    pub tracks: FixedList<Track, MAX_TRACKS>,
}

/// One localized target on the ground, ENU metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Target {
    pub track_id: u64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// Row-major 2x2 covariance of (x, y), m^2.
    pub cov: [f64; 4],
    pub bbox: BoxPx,
    /// [`TrackState`] wire value of the source track.
    pub track_state: u32,
    /// Frames since the source track's last match: 0 for a target placed from this
    /// frame's detection; more for a coasting track's predicted box, whose covariance
    /// the localizer widened ([`TrackState::Lost`]).
    pub frames_since_update: u32,
}

/// `drone/{d}/targets`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Targets {
    pub origin: Origin,
    pub trace: Trace,
    /// Tracks whose ray met no ground (at or above the horizon).
    pub rejected_horizon: u32,
    /// Tracks whose ray met the ground too obliquely to trust.
    pub rejected_grazing: u32,
    pub targets: FixedList<Target, MAX_TARGETS>,
}

/// A per-drone track that contributes to a global object.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Contributor {
    pub drone: u32,
    pub _reserved: u32,
    pub track_id: u64,
}

/// One unique object in the world.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct GlobalTrack {
    pub global_id: u64,
    pub x: f64,
    pub y: f64,
    pub vx: f64,
    pub vy: f64,
    pub cov: [f64; 4],
    /// [`TrackState`] wire value.
    pub state: u32,
    pub age: u32,
    pub hits: u32,
    pub frames_since_update: u32,
    pub contributors: FixedList<Contributor, MAX_CONTRIBUTORS>,
}

/// `global/tracks`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct GlobalTracks {
    pub step: u64,
    /// Capture time the fused timestep stands for.
    pub time_ns: u64,
    pub trace: Trace,
    /// Confirmed unique objects: the live count.
    pub count: u32,
    /// Bit d set = drone d contributed to this step.
    pub drones_mask: u32,
    pub tracks: FixedList<GlobalTrack, MAX_GLOBAL_TRACKS>,
}

/// What guidance asks of the drone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuidanceMode {
    /// Hold position (target lost for good, or nothing to follow yet).
    Hold = 0,
    Follow = 1,
    /// Fly the search pattern until a target is found.
    Search = 2,
}

impl GuidanceMode {
    pub fn from_wire(v: u32) -> Option<Self> {
        match v {
            0 => Some(Self::Hold),
            1 => Some(Self::Follow),
            2 => Some(Self::Search),
            _ => None,
        }
    }
}

/// `drone/{d}/command`: velocity and yaw-rate set-point in ENU.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct GuidanceCommand {
    /// The frame this command reacts to.
    pub origin: Origin,
    pub trace: Trace,
    pub vx: f64,
    pub vy: f64,
    pub vz: f64,
    /// rad/s, counter-clockwise positive.
    pub yaw_rate: f64,
    /// [`GuidanceMode`] wire value.
    pub mode: u32,
    pub _reserved: u32,
    /// Followed track, 0 = none.
    pub target_id: u64,
}

/// `drone/{d}/select`: the operator picks a track to follow (0 = clear, back to automatic).
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct TargetSelection {
    pub drone: u32,
    pub _reserved: u32,
    pub track_id: u64,
    pub time_ns: u64,
}

/// Bits of [`DronePose::valid`]: which parts of the pose the autopilot has reported.
pub mod pose_valid {
    /// `pose.x/y/z` and `vx/vy/vz` (from LOCAL_POSITION_NED).
    pub const POSITION: u32 = 1;
    /// `pose.roll/pitch/yaw` (from ATTITUDE).
    pub const ATTITUDE: u32 = 2;
    /// `lat_deg`, `lon_deg`, `alt_m`, `rel_alt_m` (from GLOBAL_POSITION_INT).
    pub const GLOBAL: u32 = 4;
}

/// `drone/{d}/pose`: the drone's pose as its autopilot reports it (the MAVLink bridge),
/// converted to the world's conventions (ENU, yaw counter-clockwise from east). Each part
/// carries the `CLOCK_MONOTONIC` time it was received, so a reader can judge its age.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct DronePose {
    pub drone: u32,
    /// [`pose_valid`] bits of the parts received so far.
    pub valid: u32,
    /// Receive time of the newest part, ns.
    pub time_ns: u64,
    pub position_ns: u64,
    pub attitude_ns: u64,
    pub global_ns: u64,
    pub pose: Pose,
    /// Velocity, ENU m/s.
    pub vx: f64,
    pub vy: f64,
    pub vz: f64,
    /// WGS84 degrees.
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude above mean sea level, m.
    pub alt_m: f64,
    /// Altitude above home, m.
    pub rel_alt_m: f64,
    /// Autopilot's `time_boot_ms` of the newest part.
    pub boot_ms: u32,
    /// MAVLink system id of the autopilot.
    pub system_id: u32,
}

impl DronePose {
    /// Whether position and attitude are both known and the older of the two was received
    /// no more than `max_age_ns` before `now_ns`.
    pub fn is_fresh(&self, now_ns: u64, max_age_ns: u64) -> bool {
        let both = pose_valid::POSITION | pose_valid::ATTITUDE;
        self.valid & both == both
            && self.pose.is_finite()
            && now_ns.saturating_sub(self.position_ns.min(self.attitude_ns)) <= max_age_ns
    }
}

/// Truth of one simulated actor.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct ActorTruth {
    pub id: u32,
    pub _reserved: u32,
    pub x: f64,
    pub y: f64,
    pub vx: f64,
    pub vy: f64,
    pub height: f64,
    pub width: f64,
}

/// The tight box of an actor as one drone sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct TruthBox {
    pub actor_id: u32,
    /// Share of the actor's projected pixels not hidden by occluders or the frame edge.
    pub visible_fraction: f32,
    /// Tight box of the visible pixels.
    pub bbox: BoxPx,
    /// Tight box of the whole projected figure, occluded or not (clipped to the frame).
    pub full_bbox: BoxPx,
}

/// One simulated drone's truth at a step: its pose and the exact boxes of what its camera sees.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct DroneTruth {
    /// The drone's id.
    pub drone: u32,
    pub _reserved: u32,
    /// The drone's pose at the step.
    pub pose: Pose,
    /// Every person its camera sees, with the visible and the full box.
    pub boxes: FixedList<TruthBox, MAX_TRUTH_BOXES>,
}

/// `sim/truth`: evaluation only; no production service may read it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct SimTruth {
    pub seq: u64,
    pub capture_ns: u64,
    /// Simulated seconds since the start.
    pub sim_time: f64,
    pub actors: FixedList<ActorTruth, MAX_ACTORS>,
    pub drones: FixedList<DroneTruth, MAX_DRONES>,
}

/// One named counter.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Counter {
    pub name: FixedStr<24>,
    pub value: u64,
}

/// `health/{service}`: heartbeat and counters.
#[derive(Debug, Clone, Copy, PartialEq, Default, Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct Health {
    pub service: FixedStr<32>,
    pub pid: u32,
    pub _reserved: u32,
    pub started_ns: u64,
    pub now_ns: u64,
    pub heartbeat: u64,
    pub counters: FixedList<Counter, MAX_COUNTERS>,
}

impl Health {
    pub fn counter(&self, name: &str) -> Option<u64> {
        self.counters
            .iter()
            .find(|c| c.name.as_str() == name)
            .map(|c| c.value)
    }
}

/// The payload of a message topic: a fixed-size `#[repr(C)]` value that lives in shared
/// memory as it is (no serialisation), zero-initialised in place before it is written.
pub trait Message: std::fmt::Debug + ZeroCopySend + Zeroable + 'static {}

macro_rules! messages {
    ($($t:ty),*) => {$( impl Message for $t {} )*};
}
messages!(
    Detections,
    Embeddings,
    TrackEmbeddings,
    Tracks,
    Targets,
    GlobalTracks,
    GuidanceCommand,
    TargetSelection,
    DronePose,
    SimTruth,
    Health
);

/// The payload of a frame topic: pixels (`[u8]`) with a [`FrameHeader`]; a marker type, never
/// a value.
#[derive(Debug)]
pub enum Frame {}

/// Access to where a message came from and the stages it passed, whatever its type
/// (the probe and the profiler read every topic through this).
pub trait Traced {
    /// Sequence number of the frame (or fused step) the message stands for.
    fn seq(&self) -> u64;
    fn capture_ns(&self) -> u64;
    fn trace(&self) -> &Trace;
    /// Objects the message reports (boxes, tracks, targets); 0 for the rest.
    fn items(&self) -> usize {
        0
    }
    /// The capture time and the trace, to be moved onto another clock.
    fn times_mut(&mut self) -> (&mut u64, &mut Trace);
    /// Moves the capture time and every stamp by `by_ns` (a message from another host, onto
    /// this host's clock); an unset (0) time stays unset.
    fn shift_clock(&mut self, by_ns: i64) {
        let (capture, trace) = self.times_mut();
        crate::clock::shift_time(capture, by_ns);
        (trace.stamps_ns.iter_mut()).for_each(|t| crate::clock::shift_time(t, by_ns));
    }
}

macro_rules! traced_by_origin {
    ($t:ty $(, $list:ident)?) => {
        impl Traced for $t {
            fn seq(&self) -> u64 { self.origin.seq }
            fn capture_ns(&self) -> u64 { self.origin.capture_ns }
            fn trace(&self) -> &Trace { &self.trace }
            fn times_mut(&mut self) -> (&mut u64, &mut Trace) {
                (&mut self.origin.capture_ns, &mut self.trace)
            }
            $(fn items(&self) -> usize { self.$list.len() })?
        }
    };
}
traced_by_origin!(FrameHeader);
traced_by_origin!(GuidanceCommand);
traced_by_origin!(Detections, detections);
traced_by_origin!(Embeddings, embeddings);
traced_by_origin!(TrackEmbeddings, tracks);
traced_by_origin!(Tracks, tracks);
traced_by_origin!(Targets, targets);

impl Traced for GlobalTracks {
    fn items(&self) -> usize {
        self.tracks.len()
    }
    fn seq(&self) -> u64 {
        self.step
    }
    fn capture_ns(&self) -> u64 {
        self.time_ns
    }
    fn trace(&self) -> &Trace {
        &self.trace
    }
    fn times_mut(&mut self) -> (&mut u64, &mut Trace) {
        (&mut self.time_ns, &mut self.trace)
    }
}

impl Trace {
    /// The latest stamp: when the message left its publisher.
    pub fn last_stamp(&self) -> Option<u64> {
        self.stamps_ns.iter().copied().filter(|&t| t != 0).max()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(w: u32, h: u32) -> FrameHeader {
        FrameHeader {
            width: w,
            height: h,
            stride: w * 3,
            pixel_format: PixelFormat::Rgb8 as u32,
            payload_len: (w * h * 3) as u64,
            ..Default::default()
        }
    }

    #[test]
    fn frame_header_matching_payload_validates() {
        assert_eq!(header(4, 2).validate(24), Ok(PixelFormat::Rgb8));
    }

    #[test]
    fn frame_header_disagreeing_with_payload_is_refused() {
        assert!(matches!(
            header(4, 2).validate(23),
            Err(FrameError::SizeMismatch { .. })
        ));
        let mut h = header(4, 2);
        h.pixel_format = 9;
        assert_eq!(h.validate(24), Err(FrameError::UnknownPixelFormat(9)));
        let mut h = header(4, 2);
        h.stride = 5;
        assert!(matches!(
            h.validate(10),
            Err(FrameError::StrideTooShort { .. })
        ));
    }

    #[test]
    fn trace_spans() {
        let mut t = Trace::default();
        t.stamp(Stage::Capture, 100);
        t.stamp(Stage::DetectorRecv, 250);
        assert_eq!(t.span_ns(Stage::Capture, Stage::DetectorRecv), Some(150));
        assert_eq!(t.span_ns(Stage::Capture, Stage::TrackerSend), None);
        assert_eq!(t.stamped().count(), 2);
    }

    #[test]
    fn messages_fit_comfortably_in_shared_memory() {
        // Sizes matter for /dev/shm budgeting (see config::FabricConfig).
        assert!(std::mem::size_of::<Detections>() < 16 * 1024);
        assert!(std::mem::size_of::<Embeddings>() < 40 * 1024);
        assert!(std::mem::size_of::<TrackEmbeddings>() < 10 * 1024);
        assert!(std::mem::size_of::<SimTruth>() < 128 * 1024);
        assert!(std::mem::size_of::<GlobalTracks>() < 128 * 1024);
    }

    #[test]
    fn a_quantised_track_embedding_keeps_its_cosine() {
        // Two pseudo-random unit vectors with a known cosine, and the vector with itself.
        let mut seed = 7u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as f32 / (1u64 << 31) as f32) - 0.5
        };
        let unit = |v: Vec<f32>| {
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.into_iter().map(|x| x / n).collect::<Vec<f32>>()
        };
        for _ in 0..50 {
            let a = unit((0..EMBEDDING_DIM).map(|_| next()).collect());
            let b = unit((0..EMBEDDING_DIM).map(|_| next()).collect());
            let mix = unit(a.iter().zip(&b).map(|(x, y)| x + 0.5 * y).collect());
            let exact: f32 = a.iter().zip(&mix).map(|(x, y)| x * y).sum();
            let qa = TrackEmbedding::quantise(3, &a).unwrap_or_else(|| panic!("quantise"));
            let qm = TrackEmbedding::quantise(4, &mix).unwrap_or_else(|| panic!("quantise"));
            let (mut ua, mut um) = ([0.0; EMBEDDING_DIM], [0.0; EMBEDDING_DIM]);
            assert!(qa.unit_into(&mut ua) && qm.unit_into(&mut um));
            let got: f32 = ua.iter().zip(&um).map(|(x, y)| x * y).sum();
            assert!((got - exact).abs() < 0.005, "{got} vs {exact}");
            let own: f32 = ua.iter().map(|x| x * x).sum();
            assert!((own - 1.0).abs() < 1e-5);
        }
        assert_eq!(TrackEmbedding::quantise(1, &[0.0; EMBEDDING_DIM]), None);
        assert_eq!(TrackEmbedding::quantise(1, &[1.0; 3]), None);
        let mut nan = [0.1; EMBEDDING_DIM];
        nan[5] = f32::NAN;
        assert_eq!(TrackEmbedding::quantise(1, &nan), None);
        let mut m = TrackEmbeddings::default();
        let e = TrackEmbedding::quantise(9, &[1.0; EMBEDDING_DIM]).unwrap_or_else(|| panic!("q"));
        assert!(m.tracks.push(e));
        assert_eq!(m.of(9).map(|t| t.q[0]), Some(11));
        assert!(m.of(8).is_none());
    }
}
