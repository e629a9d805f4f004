//! Frame sources of the ingest service: the deterministic drone simulator (world, flight,
//! ground, renderer, ground truth), the recorded-image source and the dataset exporter.
//! No IPC here; `main.rs` publishes what these produce.

pub mod dataset;
pub mod flight;
pub mod ground;
pub mod images;
pub mod mot_export;
pub mod render;
pub mod sim;
pub mod world;

pub use render::{RenderError, RenderStyle, key_colour};
pub use sim::{SimError, Simulator};
