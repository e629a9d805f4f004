//! Per-drone multi-object tracking, free of IPC so the service shell, the file mode and
//! the benchmarks share it:
//! - [`sort`]: SORT exactly as the reference `sort.py`, the paper's settings, ByteTrack-style
//!   association ([`Tracker::update`] once per frame);
//! - [`follow`]: the paper's re-acquisition of the followed target ([`Follower`]);
//! - [`mot`]: MOTChallenge text in and out (file mode);
//! - [`assignment`]: SciPy-compatible rectangular linear sum assignment.

pub mod assignment;
pub mod follow;
pub mod kalman;
pub mod mot;
pub mod sort;

pub use follow::{Follower, FollowerConfig};
pub use sort::{Association, Preset, Tracker, TrackerConfig};
