//! Per-drone localization, free of IPC so the service shell, the JSONL file mode and the
//! evaluation share it:
//! - [`settings`]: the `[localizer]` section of the deployment config, read straight into
//!   the [`Settings`] the geometry uses;
//! - [`geometry`]: one pixel (the foot point of a box) to a ground point in ENU with its 2x2
//!   first-order covariance, or a counted reason why not (horizon, grazing);
//! - [`service`]: one `tracks` message to one `targets` message, written in place, with the
//!   input checks the service counts;
//! - [`jsonl`]: the file mode's line format (`skyweave-localizer --jsonl`);
//! - [`file_mode`]: the file mode itself (its arguments, settings and run).
//!
//! The camera model is [`ipc_types::CameraInfo`], the one the simulator renders with: this
//! crate never projects or unprojects on its own.

pub mod file_mode;
pub mod geometry;
pub mod jsonl;
pub mod service;
pub mod settings;

pub use geometry::{GroundFix, Refusal, foot_pixel, localize_pixel};
pub use service::{Localizer, Processed, Rejected};
pub use settings::{FootPoint, Settings};
