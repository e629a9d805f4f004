//! The contract every skyweave process shares: message types, service names, trace stamps,
//! the deployment config and its loader, the camera model, the checks every receiver makes
//! of a message's origin, and the one place that opens iceoryx2 ports. The event loop around
//! them is the `runtime` crate.

pub mod camera;
pub mod checks;
pub mod clock;
pub mod config;
pub mod fixed;
pub mod geometry;
pub mod health;
pub mod layout;
pub mod messages;
pub mod names;
pub mod ports;
pub mod section;
pub mod shm;
pub mod wire;

pub use camera::{CameraInfo, CameraMount, Pose};
pub use checks::Rejected;
pub use clock::monotonic_ns;
pub use config::DeploymentConfig;
pub use fixed::{FixedList, FixedStr};
pub use geometry::BoxPx;
pub use health::{CounterId, Counters, SeqGaps};
pub use messages::*;
pub use names::{Topic, TopicId, TopicVisitor, topic};
pub use section::Section;
