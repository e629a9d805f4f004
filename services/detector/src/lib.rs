//! The batched detector, without IPC: how the drones' frames are laid into the model input
//! ([`plan`]), written there from shared memory ([`preprocess`]), run through ONNX Runtime
//! ([`model`]), decoded ([`decode`]), optionally fused with the mirrored view ([`flip`]) and
//! mapped back per drone ([`pipeline`]), when a batch goes out ([`batch`]), and all of it as
//! the service runs it, frame checks and counters included ([`service`]); all of it set by
//! the `[detector]` section of the config ([`settings`]); the re-id embedder on its own
//! thread beside it ([`embed`]). The process shell: [`serve`] (frame intake, publishing, the
//! embedder's end of the loop) and `main.rs` (its ports and its handler).

pub mod batch;
pub mod decode;
pub mod embed;
pub mod flip;
pub mod model;
pub mod pipeline;
pub mod plan;
pub mod preprocess;
pub mod serve;
pub mod service;
pub mod settings;

pub use decode::{Layout, ModelMeta};
pub use model::{Model, ModelError, ort_dylib_path};
pub use pipeline::{Pipeline, PipelineError};
pub use plan::InputPlan;
pub use preprocess::FrameView;
pub use service::{Detector, Slot};
pub use settings::{DetectorConfig, DetectorMode, ExecutionProviderKind, OutputLayout};
