//! skyweave metrics. [`mot`]: CLEAR-MOT and identity metrics as py-motmetrics computes them.
//! [`detect`]: detection counts, precision, recall, F1 and AP; [`det_files`]: reading YOLO
//! and COCO ground truth and predictions for it. [`localize`]: localization error against
//! simulator truth (stats, the paper's bins, histogram). [`global`]: the global tracker over a
//! scenario and the paper's count figure. [`plot`]: writing figures as PNG or SVG. [`soak`]:
//! the soak's series, its targets and its figure. [`sim_detect`]: the detector on the
//! simulator's frames (raw or after H.264) against their truth boxes. [`count_errors`]: what
//! a global count's error is made of; [`detection_cache`]: a run's detector boxes kept
//! for the next evaluation. [`suite`]: scenario suites drawn from distributions;
//! [`suite_run`]: each scene through the chain, true boxes against the detector's.

pub mod count_errors;
pub mod det_files;
pub mod detect;
pub mod detection_cache;
pub mod detector_boxes;
pub mod global;
pub mod global_appearance;
pub mod localize;
pub mod mot;
pub mod plot;
pub mod sim_detect;
pub mod soak;
pub mod suite;
pub mod suite_run;
