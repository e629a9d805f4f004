//! The wire form of every message: bincode 2 (`config::standard()`: varint integers,
//! little-endian floats) of the skyweave type, field by field in declaration order; a
//! fixed-capacity list or array is its length, then its items (a list then its overflow
//! count), so a longer capacity in a later build still reads an older encoding. A frame is its
//! [`FrameHeader`] then its pixels as one byte string.
//!
//! One encoding for whatever leaves shared memory: flight recordings (`skyweave record`) and
//! the gateway between hosts (`skyweave-gateway`, which puts its own version header before it).

use bincode::de::read::Reader;
use bincode::de::{Decoder, DecoderImpl};
use bincode::enc::Encoder;
use bincode::error::{DecodeError, EncodeError};
use bincode::{Decode, Encode};

use crate::camera::{CameraInfo, Pose};
use crate::fixed::{FixedList, FixedStr};
use crate::geometry::BoxPx;
use crate::messages::{
    ActorTruth, Contributor, Counter, Detection, Detections, DronePose, DroneTruth, EMBEDDING_DIM,
    Embedding, Embeddings, FollowState, FrameHeader, GlobalTrack, GlobalTracks, GuidanceCommand,
    Health, MAX_TRACK_EMBEDDINGS, Origin, SimTruth, Target, TargetSelection, Targets, Trace, Track,
    TrackEmbedding, TrackEmbeddings, Tracks, TruthBox,
};

/// Why a message cannot be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error("cannot encode: {0}")]
    Encode(#[from] EncodeError),
    #[error("cannot decode: {0}")]
    Decode(#[from] DecodeError),
    #[error("a list of {len} items does not fit its capacity of {cap}")]
    TooLong { len: usize, cap: usize },
    #[error("{0} bytes left over after the message")]
    Trailing(usize),
    #[error("codec of {expected} given another type")]
    Type { expected: &'static str },
}

/// A value with a wire form: bincode 2 of its fields, written and read in place (the big
/// messages are decoded straight into a loaned shared-memory sample, never onto the stack).
pub trait Wire: 'static {
    /// `Name { field: Type, ... }` (nothing for a primitive).
    const LAYOUT: &'static str;
    fn put<E: Encoder>(&self, e: &mut E) -> Result<(), EncodeError>;
    fn take<D: Decoder<Context = ()>>(&mut self, d: &mut D) -> Result<(), WireError>;
    /// Adds this type's layout and those of the types inside it, once each.
    fn describe(out: &mut Vec<&'static str>) {
        if !Self::LAYOUT.is_empty() && !out.contains(&Self::LAYOUT) {
            out.push(Self::LAYOUT);
        }
    }
}

macro_rules! wire_primitive {
    ($($t:ty),*) => {$(
        impl Wire for $t {
            const LAYOUT: &'static str = "";
            fn put<E: Encoder>(&self, e: &mut E) -> Result<(), EncodeError> {
                Encode::encode(self, e)
            }
            fn take<D: Decoder<Context = ()>>(&mut self, d: &mut D) -> Result<(), WireError> {
                *self = Decode::decode(d)?;
                Ok(())
            }
        }
    )*};
}
wire_primitive!(i8, u32, u64, f32, f64);

impl<T: Wire + Copy, const N: usize> Wire for [T; N] {
    const LAYOUT: &'static str = "";
    fn put<E: Encoder>(&self, e: &mut E) -> Result<(), EncodeError> {
        (N as u64).encode(e)?;
        self.iter().try_for_each(|x| x.put(e))
    }
    fn take<D: Decoder<Context = ()>>(&mut self, d: &mut D) -> Result<(), WireError> {
        let len = u64::decode(d)? as usize;
        if len > N {
            return Err(WireError::TooLong { len, cap: N });
        }
        for x in &mut self[..len] {
            x.take(d)?;
        }
        Ok(())
    }
    fn describe(out: &mut Vec<&'static str>) {
        T::describe(out)
    }
}

impl<T: Wire + Copy + bytemuck::Zeroable, const N: usize> Wire for FixedList<T, N> {
    const LAYOUT: &'static str = "";
    fn put<E: Encoder>(&self, e: &mut E) -> Result<(), EncodeError> {
        (self.len() as u64).encode(e)?;
        self.iter().try_for_each(|x| x.put(e))?;
        self.overflow().encode(e)
    }
    fn take<D: Decoder<Context = ()>>(&mut self, d: &mut D) -> Result<(), WireError> {
        self.clear();
        let len = u64::decode(d)? as usize;
        if len > N {
            return Err(WireError::TooLong { len, cap: N });
        }
        for _ in 0..len {
            let mut item = T::zeroed();
            item.take(d)?;
            self.push(item);
        }
        // Overflow is counted by pushes into a full list only (it is never set otherwise).
        let overflow = u32::decode(d)?;
        if overflow > 0 && len == N {
            let filler = T::zeroed();
            for _ in 0..overflow.min(1 << 20) {
                self.push(filler);
            }
        }
        Ok(())
    }
    fn describe(out: &mut Vec<&'static str>) {
        T::describe(out)
    }
}

/// A struct's wire form: its fields in declaration order. Destructuring names every
/// field, so a field added to the type without being added here does not compile.
macro_rules! wire_struct {
    ($name:ident { $($field:ident : $ty:ty),* $(,)? }) => {
        impl Wire for $name {
            const LAYOUT: &'static str = concat!(
                stringify!($name), " {", $(" ", stringify!($field), ": ", stringify!($ty), ","),* , " }"
            );
            fn put<E: Encoder>(&self, e: &mut E) -> Result<(), EncodeError> {
                let $name { $($field),* } = self;
                $( <$ty as Wire>::put($field, e)?; )*
                Ok(())
            }
            fn take<D: Decoder<Context = ()>>(&mut self, d: &mut D) -> Result<(), WireError> {
                let $name { $($field),* } = self;
                $( <$ty as Wire>::take($field, d)?; )*
                Ok(())
            }
            fn describe(out: &mut Vec<&'static str>) {
                if !out.contains(&Self::LAYOUT) {
                    out.push(Self::LAYOUT);
                }
                $( <$ty as Wire>::describe(out); )*
            }
        }
    };
}

wire_struct!(Pose {
    x: f64,
    y: f64,
    z: f64,
    roll: f64,
    pitch: f64,
    yaw: f64
});
wire_struct!(CameraInfo {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
    off_nadir: f64,
    mount: u32,
    _reserved: u32,
});
wire_struct!(BoxPx {
    x1: f32,
    y1: f32,
    x2: f32,
    y2: f32
});
wire_struct!(Trace {
    stamps_ns: [u64; MAX_STAGES]
});
wire_struct!(Origin {
    drone: u32,
    _reserved: u32,
    seq: u64,
    capture_ns: u64,
    pose: Pose,
    camera: CameraInfo,
});
wire_struct!(FrameHeader {
    origin: Origin,
    trace: Trace,
    width: u32,
    height: u32,
    stride: u32,
    pixel_format: u32,
    payload_len: u64,
});
wire_struct!(Detection {
    bbox: BoxPx,
    score: f32,
    class_id: u32
});
wire_struct!(Embedding {
    v: [f32; EMBEDDING_DIM]
});
wire_struct!(Embeddings {
    origin: Origin,
    trace: Trace,
    detections: u32,
    left_out: u32,
    step_crops: u32,
    step_us: u32,
    embeddings: FixedList<Embedding, MAX_EMBEDDINGS>,
});
wire_struct!(TrackEmbedding {
    track_id: u64,
    q: [i8; EMBEDDING_DIM]
});
wire_struct!(TrackEmbeddings {
    origin: Origin,
    trace: Trace,
    left_out: u32,
    _reserved: u32,
    tracks: FixedList<TrackEmbedding, MAX_TRACK_EMBEDDINGS>,
});
wire_struct!(Detections {
    origin: Origin,
    trace: Trace,
    detections: FixedList<Detection, MAX_DETECTIONS>,
});
wire_struct!(Track {
    id: u64,
    bbox: BoxPx,
    vx: f32,
    vy: f32,
    score: f32,
    state: u32,
    age: u32,
    hits: u32,
    frames_since_update: u32,
    class_id: u32,
});
wire_struct!(FollowState {
    status: u32,
    frames_missing: u32,
    followed_id: u64,
    candidate_id: u64,
    last_box: BoxPx,
    switches: u32,
    _reserved: u32,
});
wire_struct!(Tracks {
    origin: Origin,
    trace: Trace,
    follow: FollowState,
    tracks: FixedList<Track, MAX_TRACKS>,
});
wire_struct!(Target {
    track_id: u64,
    x: f64,
    y: f64,
    z: f64,
    cov: [f64; 4],
    bbox: BoxPx,
    track_state: u32,
    frames_since_update: u32,
});
wire_struct!(Targets {
    origin: Origin,
    trace: Trace,
    rejected_horizon: u32,
    rejected_grazing: u32,
    targets: FixedList<Target, MAX_TARGETS>,
});
wire_struct!(Contributor {
    drone: u32,
    _reserved: u32,
    track_id: u64
});
wire_struct!(GlobalTrack {
    global_id: u64,
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
    cov: [f64; 4],
    state: u32,
    age: u32,
    hits: u32,
    frames_since_update: u32,
    contributors: FixedList<Contributor, MAX_CONTRIBUTORS>,
});
wire_struct!(GlobalTracks {
    step: u64,
    time_ns: u64,
    trace: Trace,
    count: u32,
    drones_mask: u32,
    tracks: FixedList<GlobalTrack, MAX_GLOBAL_TRACKS>,
});
wire_struct!(GuidanceCommand {
    origin: Origin,
    trace: Trace,
    vx: f64,
    vy: f64,
    vz: f64,
    yaw_rate: f64,
    mode: u32,
    _reserved: u32,
    target_id: u64,
});
wire_struct!(TargetSelection {
    drone: u32,
    _reserved: u32,
    track_id: u64,
    time_ns: u64
});
wire_struct!(DronePose {
    drone: u32,
    valid: u32,
    time_ns: u64,
    position_ns: u64,
    attitude_ns: u64,
    global_ns: u64,
    pose: Pose,
    vx: f64,
    vy: f64,
    vz: f64,
    lat_deg: f64,
    lon_deg: f64,
    alt_m: f64,
    rel_alt_m: f64,
    boot_ms: u32,
    system_id: u32,
});
wire_struct!(ActorTruth {
    id: u32,
    _reserved: u32,
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
    height: f64,
    width: f64,
});
wire_struct!(TruthBox {
    actor_id: u32,
    visible_fraction: f32,
    bbox: BoxPx,
    full_bbox: BoxPx
});
wire_struct!(DroneTruth {
    drone: u32,
    _reserved: u32,
    pose: Pose,
    boxes: FixedList<TruthBox, MAX_TRUTH_BOXES>,
});
wire_struct!(SimTruth {
    seq: u64,
    capture_ns: u64,
    sim_time: f64,
    actors: FixedList<ActorTruth, MAX_ACTORS>,
    drones: FixedList<DroneTruth, MAX_DRONES>,
});

/// A fixed string is its text as one byte string (a longer one read back is cut to fit).
impl<const N: usize> Wire for FixedStr<N> {
    const LAYOUT: &'static str = "";
    fn put<E: Encoder>(&self, e: &mut E) -> Result<(), EncodeError> {
        self.as_str().as_bytes().encode(e)
    }
    fn take<D: Decoder<Context = ()>>(&mut self, d: &mut D) -> Result<(), WireError> {
        let len = u64::decode(d)? as usize;
        if len > N {
            return Err(WireError::TooLong { len, cap: N });
        }
        let mut bytes = [0u8; N];
        d.reader().read(&mut bytes[..len])?;
        let text =
            std::str::from_utf8(&bytes[..len]).map_err(|e| DecodeError::Utf8 { inner: e })?;
        *self = FixedStr::new(text);
        Ok(())
    }
}

wire_struct!(Counter {
    name: FixedStr<24>,
    value: u64
});
wire_struct!(Health {
    service: FixedStr<32>,
    pid: u32,
    _reserved: u32,
    started_ns: u64,
    now_ns: u64,
    heartbeat: u64,
    counters: FixedList<Counter, MAX_COUNTERS>,
});

use crate::messages::{
    MAX_ACTORS, MAX_CONTRIBUTORS, MAX_COUNTERS, MAX_DETECTIONS, MAX_DRONES, MAX_EMBEDDINGS,
    MAX_GLOBAL_TRACKS, MAX_STAGES, MAX_TARGETS, MAX_TRACKS, MAX_TRUTH_BOXES,
};

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// Writes into a byte vector (bincode's own `Vec` writer is private to its `alloc` path).
struct VecWriter<'a>(&'a mut Vec<u8>);

impl bincode::enc::write::Writer for VecWriter<'_> {
    fn write(&mut self, bytes: &[u8]) -> Result<(), EncodeError> {
        self.0.extend_from_slice(bytes);
        Ok(())
    }
}

/// Reads from a slice and keeps what is left (for the pixels after a frame's header).
struct Rest<'a>(&'a [u8]);

impl Reader for Rest<'_> {
    fn read(&mut self, bytes: &mut [u8]) -> Result<(), DecodeError> {
        if bytes.len() > self.0.len() {
            return Err(DecodeError::UnexpectedEnd {
                additional: bytes.len() - self.0.len(),
            });
        }
        let (head, tail) = self.0.split_at(bytes.len());
        bytes.copy_from_slice(head);
        self.0 = tail;
        Ok(())
    }
}

/// Appends the wire form of `v` to `out`.
pub fn encode_into<T: Wire>(v: &T, out: &mut Vec<u8>) -> Result<(), WireError> {
    let mut e = bincode::enc::EncoderImpl::new(VecWriter(out), config());
    v.put(&mut e)?;
    Ok(())
}

/// Decodes `bytes` into `v`, in place; `bytes` must be exactly one message.
pub fn decode_into<T: Wire>(bytes: &[u8], v: &mut T) -> Result<(), WireError> {
    let rest = decode_prefix(bytes, v)?;
    match rest.len() {
        0 => Ok(()),
        n => Err(WireError::Trailing(n)),
    }
}

/// Decodes the start of `bytes` into `v`; returns the bytes after it.
fn decode_prefix<'a, T: Wire>(bytes: &'a [u8], v: &mut T) -> Result<&'a [u8], WireError> {
    let mut d = DecoderImpl::new(Rest(bytes), config(), ());
    v.take(&mut d)?;
    Ok(d.reader().0)
}

/// A frame's wire form: its header, then its pixels as one byte string.
pub fn encode_frame(h: &FrameHeader, pixels: &[u8], out: &mut Vec<u8>) -> Result<(), WireError> {
    encode_into(h, out)?;
    let mut e = bincode::enc::EncoderImpl::new(VecWriter(out), config());
    pixels.encode(&mut e)?;
    Ok(())
}

/// A frame back from its wire form: the header and the pixels (borrowed from `bytes`).
pub fn decode_frame(bytes: &[u8]) -> Result<(FrameHeader, &[u8]), WireError> {
    let mut h = FrameHeader::default();
    let rest = decode_prefix(bytes, &mut h)?;
    let mut d = DecoderImpl::new(Rest(rest), config(), ());
    let len = u64::decode(&mut d)? as usize;
    let px = d.reader().0;
    if px.len() < len {
        return Err(DecodeError::UnexpectedEnd {
            additional: len - px.len(),
        }
        .into());
    }
    if px.len() > len {
        return Err(WireError::Trailing(px.len() - len));
    }
    Ok((h, px))
}

/// The layout text of `T` and every type inside it, one struct a line.
pub fn layout_of<T: Wire>() -> String {
    let mut parts = Vec::new();
    T::describe(&mut parts);
    parts.join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_round_trip_and_a_short_message_is_refused() {
        let mut t = Targets::default();
        t.origin.drone = 2;
        t.origin.seq = 77;
        t.trace.stamp(crate::Stage::LocalizerSend, 123_456);
        t.targets.push(Target {
            track_id: 9,
            x: 1.5,
            y: -2.25,
            cov: [0.1, 0.0, 0.0, 0.2],
            ..Default::default()
        });
        let mut bytes = Vec::new();
        encode_into(&t, &mut bytes).unwrap();
        assert!(
            bytes.len() < 400,
            "{} bytes: lists travel as their length",
            bytes.len()
        );
        let mut back = Targets::default();
        decode_into(&bytes, &mut back).unwrap();
        assert_eq!(back, t);
        let mut again = Targets::default();
        assert!(decode_into(&bytes[..bytes.len() - 3], &mut again).is_err());
    }

    #[test]
    fn health_round_trips_with_its_names() {
        let mut h = Health {
            service: FixedStr::new("localizer-3"),
            pid: 42,
            heartbeat: 7,
            ..Default::default()
        };
        h.counters.push(Counter {
            name: FixedStr::new("messages_in"),
            value: 1234,
        });
        let mut bytes = Vec::new();
        encode_into(&h, &mut bytes).unwrap();
        let mut back = Health::default();
        decode_into(&bytes, &mut back).unwrap();
        assert_eq!(back, h);
        assert_eq!(back.counter("messages_in"), Some(1234));
        // A name longer than its field is refused, not cut silently.
        let mut long = Vec::new();
        encode_into(&FixedStr::<32>::new(&"x".repeat(30)), &mut long).unwrap();
        let mut short = FixedStr::<24>::default();
        assert!(matches!(
            decode_into(&long, &mut short),
            Err(WireError::TooLong { len: 30, cap: 24 })
        ));
    }
}
