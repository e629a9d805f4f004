//! skyweave metrics. [`mot`]: CLEAR-MOT and identity metrics as py-motmetrics computes them.

pub mod mot;
