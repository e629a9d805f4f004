//! The ingest service's parts besides the simulator (the `sim` crate): its `[ingest]`
//! section, the recorded-image source, and what the live modes do between receiving and
//! publishing. No IPC here; `main.rs` publishes what the sources produce.

pub mod images;
pub mod modes;
pub mod settings;

pub use settings::{IngestConfig, Pacing, RtspTransport, SourceKind, VideoStream, VideoTime};
