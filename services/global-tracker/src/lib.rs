//! The global tracker, free of IPC so the service shell, the offline evaluation
//! (`skyweave-eval global`) and the benchmarks share it:
//! - [`settings`]: the `[global]` section of the deployment config ([`GlobalConfig`]),
//!   what the fusion, the world SORT and the service's timesteps run on;
//! - [`algorithm1`]: the paper's Algorithm 1, one timestep's detections of all drones to
//!   the unique ones (cluster radius configurable);
//! - [`world_sort`]: SORT in world coordinates (constant-velocity Kalman filter in x, y,
//!   Euclidean or Mahalanobis gating, optimal assignment, `max_age`, `min_hits`) with the
//!   options beyond the paper;
//! - [`appearance`]: the per-drone tracks' re-id embeddings as an extra cost (an option);
//! - [`evidence`]: multi-view evidence, one camera's still object inside other cameras'
//!   footprints held back from the count (an option);
//! - [`fusion`]: one step from every drone's targets to the `global/tracks` message;
//! - [`timestep`]: which drones' messages form a timestep, in the service;
//! - [`service`]: the service's logic (input checks, timesteps, fusion, health counters).

pub mod algorithm1;
pub mod appearance;
pub mod evidence;
pub mod fusion;
pub mod service;
pub mod settings;
pub mod timestep;
pub mod world_sort;

pub use fusion::{DroneInput, Fusion, StepReport};
pub use service::{GlobalService, ServiceSettings, Step};
pub use settings::{GlobalConfig, GlobalCount, GlobalFusion, GlobalGating};
pub use timestep::{Assembler, Pending};
pub use world_sort::WorldSort;
