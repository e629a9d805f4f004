//! The ingest service's parts besides the simulator (the `sim` crate): its `[ingest]`
//! section, the recorded-image source, the live video source (GStreamer) with the pose at a
//! frame's capture time, and what the live modes do between receiving and publishing. No IPC here; `main.rs` publishes what the sources produce.

pub mod images;
pub mod modes;
pub mod pose_interp;
pub mod settings;
pub mod video;

pub use settings::{IngestConfig, Pacing, RtspTransport, SourceKind, VideoStream, VideoTime};
