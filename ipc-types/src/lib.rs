//! The contract every skyweave process shares: message types, service names, trace stamps,
//! the deployment config and its loader, the camera model, and the one place that opens
//! iceoryx2 ports and runs a service's event loop.

pub mod camera;
pub mod clock;
pub mod config;
pub mod fixed;
pub mod geometry;
pub mod messages;
pub mod names;
pub mod ports;
pub mod runtime;

pub use camera::{CameraInfo, CameraMount, Pose};
pub use clock::monotonic_ns;
pub use config::DeploymentConfig;
pub use fixed::{FixedList, FixedStr};
pub use geometry::BoxPx;
pub use messages::*;
pub use names::Topic;
