//! Per-drone multi-object tracking, free of IPC so the service shell, the file mode and
//! the benchmarks share it:
//! - [`sort`]: SORT exactly as the reference `sort.py`, the paper's settings, ByteTrack-style
//!   association ([`Tracker::update`] once per frame);
//! - [`follow`]: the paper's re-acquisition of the followed target ([`Follower`]);
//! - [`mot`]: MOTChallenge text in and out (file mode);
//! - [`service`]: one drone's tracker as the service runs it (input checks, frame gaps,
//!   following, the `tracks` message), without IPC;
//! - [`assignment`]: SciPy-compatible rectangular linear sum assignment.

pub mod assignment;
pub mod file_mode;
pub mod follow;
pub mod kalman;
pub mod mot;
pub mod service;
pub mod sort;

pub use follow::{Follower, FollowerConfig};
pub use service::{DroneTracker, FollowMode, ServiceSettings};
pub use sort::{Association, Preset, Tracker, TrackerConfig};
