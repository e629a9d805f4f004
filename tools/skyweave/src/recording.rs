//! Flight recordings, the parts without IPC: the wire encoding of every topic's payload
//! (bincode 2 of the skyweave type, field by field), its schema record (name, version,
//! layout), the topics of a fabric and the `--topics` / `--frames` choices, and reading a
//! recording back, a torn one (a SIGKILLed recorder's) included.
//!
//! `skyweave record` writes one MCAP channel per topic (`skyweave/drone/0/tracks`, ...):
//! message encoding [`MESSAGE_ENCODING`], a schema named after the type
//! (`skyweave.Tracks`, ...) with encoding [`SCHEMA_ENCODING`] whose data is the layout text
//! (every struct and its fields, in wire order), and channel metadata `schema_version`.
//! A message is the bincode 2 (`config::standard()`: varint integers, little-endian floats)
//! encoding of its fields in declaration order; a fixed-capacity list or array is its
//! length, then its items (a list then its overflow count), so a longer capacity in a later
//! build still reads an older file. A frame is its [`FrameHeader`] then its pixels as one
//! byte string.
//!
//! Which topic carries which type comes from [`TopicId::visit`] alone; which type has which
//! wire codec from [`codec_of`] (a type the visitor hands over without a codec is an error
//! at open, and a test visits every topic).

use std::any::{Any, TypeId};
use std::path::Path;

use ipc_types::{
    DeploymentConfig, Detections, DronePose, Embeddings, FrameHeader, GlobalTracks,
    GuidanceCommand, SimTruth, TargetSelection, Targets, TopicId, TrackEmbeddings, Tracks,
};

/// The message encoding of every skyweave channel.
pub const MESSAGE_ENCODING: &str = "skyweave-bincode2";
/// The schema encoding: the data is the layout text (see [`Codec::layout`]).
pub const SCHEMA_ENCODING: &str = "skyweave-layout";
/// The wire format's version, in every channel's metadata as `schema_version`: raised when
/// the encoding rules change; a replay refuses a recording of another version.
pub const SCHEMA_VERSION: u32 = 1;
/// Name of the schema of frame topics.
pub const FRAME_SCHEMA: &str = "skyweave.Frame";
/// Name of the recording's metadata record.
pub const METADATA_NAME: &str = "skyweave.recording";

pub use ipc_types::wire::{
    Wire, WireError, decode_frame, decode_into, encode_frame, encode_into, layout_of,
};

/// The wire codec of one message type, chosen once when its topic is opened.
#[derive(Clone, Copy)]
pub struct Codec {
    /// Schema name, e.g. `skyweave.Tracks`.
    pub schema: &'static str,
    /// The schema's data: [`layout_of`] the type.
    pub layout: fn() -> String,
    encode: fn(&dyn Any, &mut Vec<u8>) -> Result<(), WireError>,
    decode: fn(&[u8], &mut dyn Any) -> Result<(), WireError>,
}

impl Codec {
    /// Appends the wire form of `v` (of this codec's type) to `out`.
    pub fn encode(&self, v: &dyn Any, out: &mut Vec<u8>) -> Result<(), WireError> {
        (self.encode)(v, out)
    }

    /// Decodes `bytes` into `v` (of this codec's type), in place.
    pub fn decode(&self, bytes: &[u8], v: &mut dyn Any) -> Result<(), WireError> {
        (self.decode)(bytes, v)
    }
}

macro_rules! codecs {
    ($($t:ident),* $(,)?) => {
        /// The codec of message type `T`, if it has one.
        pub fn codec_of<T: 'static>() -> Option<Codec> {
            $(
                if TypeId::of::<T>() == TypeId::of::<$t>() {
                    return Some(Codec {
                        schema: concat!("skyweave.", stringify!($t)),
                        layout: layout_of::<$t>,
                        encode: |v, out| {
                            let v = v.downcast_ref::<$t>().ok_or(WireError::Type {
                                expected: stringify!($t),
                            })?;
                            encode_into(v, out)
                        },
                        decode: |bytes, v| {
                            let v = v.downcast_mut::<$t>().ok_or(WireError::Type {
                                expected: stringify!($t),
                            })?;
                            decode_into(bytes, v)
                        },
                    });
                }
            )*
            None
        }
    };
}
codecs!(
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
);

/// Schema name and layout of a topic (through [`TopicId::visit`]); `None` for a type with no
/// codec.
pub fn schema_of(topic: TopicId) -> Option<(&'static str, String)> {
    struct Schema;
    impl ipc_types::TopicVisitor for Schema {
        type Output = Option<(&'static str, String)>;
        fn frame(self, _: ipc_types::Topic<ipc_types::Frame>) -> Self::Output {
            Some((FRAME_SCHEMA, layout_of::<FrameHeader>()))
        }
        fn traced<T: ipc_types::Message + ipc_types::Traced>(
            self,
            _: ipc_types::Topic<T>,
        ) -> Self::Output {
            codec_of::<T>().map(|c| (c.schema, (c.layout)()))
        }
        fn plain<T: ipc_types::Message>(self, _: ipc_types::Topic<T>) -> Self::Output {
            codec_of::<T>().map(|c| (c.schema, (c.layout)()))
        }
    }
    topic.visit(Schema)
}

/// Every topic of the fabric of `cfg`: each drone's eight (its detections' embeddings among
/// them), the global tracks and the simulator's truth.
pub fn fabric_topics(cfg: &DeploymentConfig) -> Vec<TopicId> {
    let mut out = Vec::new();
    for d in cfg.drones.iter().map(|d| d.id) {
        out.extend([
            TopicId::Frame(d),
            TopicId::Detections(d),
            TopicId::Embeddings(d),
            TopicId::Tracks(d),
            TopicId::Targets(d),
            TopicId::Command(d),
            TopicId::Select(d),
            TopicId::Pose(d),
        ]);
    }
    out.extend([TopicId::GlobalTracks, TopicId::SimTruth]);
    out
}

/// `--topics GLOB,...`: which topics to take. Globs are matched against the name with and
/// without its `skyweave/` prefix (`drone/*/detections`, `skyweave/global/*`); `*` crosses
/// `/`. Empty = every topic.
#[derive(Debug, Clone, Default)]
pub struct TopicFilter(Vec<glob::Pattern>);

impl TopicFilter {
    /// Parses comma-separated globs.
    pub fn parse(s: &str) -> Result<Self, String> {
        s.split(',')
            .map(str::trim)
            .filter(|g| !g.is_empty())
            .map(|g| glob::Pattern::new(g).map_err(|e| format!("bad topic glob {g:?}: {e}")))
            .collect::<Result<Vec<_>, _>>()
            .map(Self)
    }

    /// Every topic.
    pub fn all() -> Self {
        Self(Vec::new())
    }

    pub fn matches(&self, topic: &str) -> bool {
        let short = topic.strip_prefix("skyweave/").unwrap_or(topic);
        self.0.is_empty() || self.0.iter().any(|p| p.matches(topic) || p.matches(short))
    }
}

/// `--frames all|every:N|none`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FramePolicy {
    All,
    /// Every Nth frame a drone's receiver takes.
    Every(u64),
    None,
}

impl std::str::FromStr for FramePolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "all" => Ok(Self::All),
            "none" => Ok(Self::None),
            _ => match s.strip_prefix("every:").map(str::parse::<u64>) {
                Some(Ok(0)) | Some(Err(_)) | None => Err(format!(
                    "{s:?}: want all, none or every:N (N a whole number above 0)"
                )),
                Some(Ok(1)) => Ok(Self::All),
                Some(Ok(n)) => Ok(Self::Every(n)),
            },
        }
    }
}

impl FramePolicy {
    /// Whether the `i`-th frame taken (from 0) is kept.
    pub fn keeps(&self, i: u64) -> bool {
        match *self {
            Self::All => true,
            Self::Every(n) => i.is_multiple_of(n),
            Self::None => false,
        }
    }
}

/// What one `skyweave record` run says about itself (the MCAP metadata record
/// [`METADATA_NAME`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordingInfo {
    /// `CLOCK_REALTIME - CLOCK_MONOTONIC` at the start, ns: a log time (monotonic) plus this
    /// is wall-clock time since the epoch.
    pub unix_offset_ns: i128,
    pub entries: std::collections::BTreeMap<String, String>,
}

impl RecordingInfo {
    pub fn to_metadata(&self) -> std::collections::BTreeMap<String, String> {
        let mut m = self.entries.clone();
        m.insert("unix_offset_ns".into(), self.unix_offset_ns.to_string());
        m
    }

    pub fn from_metadata(m: &std::collections::BTreeMap<String, String>) -> Self {
        Self {
            unix_offset_ns: m
                .get("unix_offset_ns")
                .and_then(|v| v.parse().ok())
                .unwrap_or(0),
            entries: m.clone(),
        }
    }
}

/// A recording opened for reading: the file mapped into memory.
pub struct Recording {
    pub path: std::path::PathBuf,
    map: memmap2::Mmap,
}

/// Why a recording cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP recording: {source}")]
    NotMcap {
        path: String,
        source: mcap::McapError,
    },
}

/// One message of a recording.
pub struct Entry {
    pub channel: std::sync::Arc<mcap::Channel<'static>>,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// What a linear read found at the end.
#[derive(Debug, Default)]
pub struct Tail {
    /// Messages read.
    pub messages: u64,
    /// The error that ended the read early: the torn tail of a recorder killed mid-chunk.
    pub torn: Option<String>,
}

impl Recording {
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let io = |source| ReadError::Io {
            path: path.display().to_string(),
            source,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        // SAFETY: the map is read-only; a recording is not written while it is read (a
        // recorder still writing only appends past what a reader has seen).
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
        if map.len() < 8 || &map[..8] != mcap::MAGIC {
            return Err(ReadError::NotMcap {
                path: path.display().to_string(),
                source: mcap::McapError::BadMagic,
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            map,
        })
    }

    pub fn bytes(&self) -> &[u8] {
        &self.map
    }

    /// The summary, when the file was finished (a killed recorder's file has none).
    pub fn summary(&self) -> Option<mcap::Summary> {
        mcap::Summary::read(&self.map).ok().flatten()
    }

    /// The recorder's metadata record, if the file has one where it can be found.
    pub fn info(&self) -> RecordingInfo {
        for rec in mcap::read::LinearReader::new_with_options(
            &self.map,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .into_iter()
        .flatten()
        {
            match rec {
                Ok(mcap::records::Record::Metadata(m)) if m.name == METADATA_NAME => {
                    return RecordingInfo::from_metadata(&m.metadata);
                }
                Ok(mcap::records::Record::Chunk { .. }) | Err(_) => break,
                Ok(_) => {}
            }
        }
        RecordingInfo::default()
    }

    /// Calls `f` with every message in file order, up to the end or the first record that
    /// cannot be read (a torn tail), which is returned in [`Tail::torn`], not as an error.
    /// `f` may stop the read by returning `false`.
    pub fn for_each(&self, mut f: impl FnMut(Entry) -> bool) -> Tail {
        let mut tail = Tail::default();
        let stream = match mcap::MessageStream::new_with_options(
            &self.map,
            mcap::read::Options::IgnoreEndMagic.into(),
        ) {
            Ok(s) => s,
            Err(e) => {
                tail.torn = Some(e.to_string());
                return tail;
            }
        };
        for m in stream {
            match m {
                Ok(m) => {
                    tail.messages += 1;
                    let go = f(Entry {
                        channel: m.channel,
                        sequence: m.sequence,
                        log_time: m.log_time,
                        publish_time: m.publish_time,
                        data: m.data.into_owned(),
                    });
                    if !go {
                        break;
                    }
                }
                Err(e) => {
                    tail.torn = Some(e.to_string());
                    break;
                }
            }
        }
        tail
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::camera::{CameraInfo, Pose};
    use ipc_types::geometry::BoxPx;
    use ipc_types::messages::{MAX_DETECTIONS, MAX_TARGETS};
    use ipc_types::*;

    fn origin(i: u64) -> Origin {
        Origin {
            drone: 2,
            seq: i,
            capture_ns: 1_000 + i,
            pose: Pose {
                x: 1.5,
                y: -2.0,
                z: 15.0,
                roll: 0.0,
                pitch: 0.1,
                yaw: -0.7,
            },
            camera: CameraInfo::from_hfov(640, 360, 1.5, 0.9),
            ..Default::default()
        }
    }

    #[test]
    fn every_message_type_round_trips() {
        let mut t = Tracks {
            origin: origin(7),
            ..Default::default()
        };
        t.trace.stamp(ipc_types::Stage::TrackerSend, 99);
        for k in 0..3 {
            t.tracks.push(Track {
                id: k + 1,
                bbox: BoxPx::new(1.0, 2.0, 30.5, 40.25),
                score: 0.5,
                ..Default::default()
            });
        }
        let mut buf = Vec::new();
        encode_into(&t, &mut buf).unwrap();
        let mut back = Tracks::default();
        decode_into(&buf, &mut back).unwrap();
        assert_eq!(back, t);
        // The encoding is compact: three tracks, not 256 slots.
        assert!(buf.len() < 600, "{} bytes", buf.len());

        let mut g = GlobalTracks {
            step: 4,
            count: 1,
            ..Default::default()
        };
        let mut gt = GlobalTrack {
            global_id: 9,
            x: 1.0,
            ..Default::default()
        };
        gt.contributors.push(Contributor {
            drone: 1,
            _reserved: 0,
            track_id: 3,
        });
        g.tracks.push(gt);
        let c = codec_of::<GlobalTracks>().unwrap();
        let mut buf = Vec::new();
        c.encode(&g, &mut buf).unwrap();
        let mut back = GlobalTracks::default();
        c.decode(&buf, &mut back).unwrap();
        assert_eq!(back, g);
        assert!(c.decode(&buf, &mut Tracks::default()).is_err());
    }

    #[test]
    fn a_full_list_keeps_its_overflow_count() {
        let mut d = Detections::default();
        for _ in 0..MAX_DETECTIONS + 5 {
            d.detections.push(Detection::default());
        }
        assert_eq!(d.detections.overflow(), 5);
        let mut buf = Vec::new();
        encode_into(&d, &mut buf).unwrap();
        let mut back = Detections::default();
        decode_into(&buf, &mut back).unwrap();
        assert_eq!(back.detections.overflow(), 5);
        assert_eq!(back, d);
    }

    #[test]
    fn bad_bytes_are_refused_not_trusted() {
        let d = Detections {
            origin: origin(1),
            ..Default::default()
        };
        let mut buf = Vec::new();
        encode_into(&d, &mut buf).unwrap();
        let mut back = Detections::default();
        // Cut short.
        assert!(decode_into(&buf[..buf.len() - 1], &mut back).is_err());
        // One byte too many.
        let mut long = buf.clone();
        long.push(0);
        assert!(matches!(
            decode_into(&long, &mut back),
            Err(WireError::Trailing(1))
        ));
        // A list longer than its capacity: encode a Tracks' worth of items as Detections.
        let mut t = Targets::default();
        for _ in 0..MAX_TARGETS {
            t.targets.push(Target::default());
        }
        let mut buf = Vec::new();
        encode_into(&t, &mut buf).unwrap();
        assert!(decode_into(&buf, &mut Detections::default()).is_err());
    }

    #[test]
    fn frames_round_trip_with_their_pixels() {
        let h = FrameHeader {
            origin: origin(3),
            width: 4,
            height: 2,
            stride: 12,
            pixel_format: 1,
            payload_len: 24,
            ..Default::default()
        };
        let px: Vec<u8> = (0..24).collect();
        let mut buf = Vec::new();
        encode_frame(&h, &px, &mut buf).unwrap();
        let (h2, px2) = decode_frame(&buf).unwrap();
        assert_eq!(h2, h);
        assert_eq!(px2, &px[..]);
        assert!(decode_frame(&buf[..buf.len() - 3]).is_err());
    }

    #[test]
    fn every_topic_has_a_schema() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.toml");
        let cfg = DeploymentConfig::load(&path).unwrap();
        let topics = fabric_topics(&cfg);
        assert_eq!(topics.len(), cfg.drones.len() * 8 + 2);
        assert!(topics.contains(&TopicId::Embeddings(0)), "{topics:?}");
        for t in topics {
            let (name, layout) = schema_of(t).unwrap_or_else(|| panic!("{t} has no codec"));
            assert!(name.starts_with("skyweave."), "{name}");
            assert!(!layout.is_empty());
        }
        let (name, layout) = schema_of(TopicId::Tracks(0)).unwrap();
        assert_eq!(name, "skyweave.Tracks");
        assert!(layout.starts_with("Tracks { origin: Origin,"), "{layout}");
        assert!(layout.contains("\nTrack { id: u64,"), "{layout}");
    }

    #[test]
    fn topic_globs_and_frame_policies() {
        let f = TopicFilter::parse("drone/*/detections").unwrap();
        assert!(f.matches("skyweave/drone/3/detections"));
        assert!(!f.matches("skyweave/drone/3/tracks"));
        let f = TopicFilter::parse("skyweave/global/*, drone/1/*").unwrap();
        assert!(f.matches("skyweave/global/tracks"));
        assert!(f.matches("skyweave/drone/1/frame"));
        assert!(!f.matches("skyweave/drone/2/frame"));
        assert!(TopicFilter::all().matches("skyweave/sim/truth"));
        assert!(TopicFilter::parse("drone/[").is_err());

        assert_eq!("all".parse(), Ok(FramePolicy::All));
        assert_eq!("none".parse(), Ok(FramePolicy::None));
        assert_eq!("every:5".parse(), Ok(FramePolicy::Every(5)));
        assert!("every:0".parse::<FramePolicy>().is_err());
        assert!("some".parse::<FramePolicy>().is_err());
        let p = FramePolicy::Every(3);
        assert_eq!(
            (0..7).filter(|&i| p.keeps(i)).collect::<Vec<_>>(),
            vec![0, 3, 6]
        );
    }
}
