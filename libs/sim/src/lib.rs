//! The deterministic drone simulator: the world (ground area, actors, trees), drone flight,
//! the ground texture and the renderer with its exact ground truth ([`Simulator`]), and the
//! exports made from it: a detection dataset ([`dataset`]: images, YOLO labels, COCO JSON)
//! and MOTChallenge sequences ([`mot_export`]). No IPC here: the ingest service publishes
//! what this produces, the evaluation tools run it in process.

pub mod dataset;
pub mod flight;
pub mod ground;
pub mod mot_export;
pub mod render;
pub mod settings;
pub mod simulator;
pub mod world;

pub use render::{RenderError, RenderStyle, key_colour};
pub use settings::{ActorPattern, DynamicsConfig, GroundStyle, SimConfig};
pub use simulator::{SimError, Simulator};
