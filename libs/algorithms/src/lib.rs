//! Algorithms more than one part of skyweave uses, free of IPC:
//! - [`assignment`]: SciPy-compatible rectangular linear sum assignment (the per-drone
//!   tracker, the global tracker's world SORT, the MOT metrics' matching);
//! - [`kalman`]: SORT's constant-velocity Kalman filter of a box;
//! - [`mot`]: MOTChallenge text files, read and written (the tracker's file mode, the
//!   simulator's MOT export, the metrics);
//! - [`stats`]: nearest-rank percentiles (the probe, the soak).

pub mod assignment;
pub mod kalman;
pub mod mot;
pub mod stats;
