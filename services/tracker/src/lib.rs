//! Per-drone multi-object tracking, free of IPC so the service shell, the file mode and
//! the benchmarks share it:
//! - [`sort`]: SORT exactly as the reference `sort.py`, the paper's settings, ByteTrack-style
//!   association ([`Tracker::update`] once per frame);
//! - [`appearance`]: each frame's detections joined with its embeddings message;
//! - [`deepsort`]: Deep SORT (appearance cascade, Mahalanobis gate), the `deepsort` preset;
//! - [`follow`]: the paper's re-acquisition of the followed target ([`Follower`]);
//! - [`file_mode`]: a MOTChallenge detections file tracked into a tracks file
//!   ([`file_mode::track_file`]);
//! - [`service`]: one drone's tracker as the service runs it (input checks, frame gaps,
//!   following, the `tracks` message), without IPC;
//! - [`serve`]: the service's process shell (ports and event loops) that `main.rs` starts.
//!
//! The assignment solver, SORT's box filter and MOTChallenge files are in `algorithms`.

pub mod appearance;
pub mod deepsort;
pub mod file_mode;
pub mod follow;
pub mod serve;
pub mod service;
pub mod sort;

pub use follow::{Follower, FollowerConfig};
pub use service::{DroneTracker, FollowMode, ServiceSettings};
pub use sort::{Association, Preset, Tracker, TrackerConfig};
