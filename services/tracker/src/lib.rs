//! Per-drone multi-object tracking.
