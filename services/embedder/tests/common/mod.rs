//! Simulated four-drone steps with identity-labelled boxes, for the tests and the bench.
#![allow(dead_code)]

use std::path::PathBuf;

use embedder::{EmbedderConfig, FrameRef, StepFrame};
use ipc_types::{DeploymentConfig, Detection};
use sim::simulator::Simulator;

/// ONNX Runtime as the detector loads it.
pub fn env() -> &'static ort::environment::Environment {
    detector::model::environment().expect("ONNX Runtime (cargo xtask setup)")
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The bundled model's config (`[embedder] model`'s default) with `cap` crops per step.
pub fn config(cap: usize) -> EmbedderConfig {
    model_config(&EmbedderConfig::default().model, cap)
}

/// The config of the model at `model` (relative to the repository) with `cap` crops per step.
pub fn model_config(model: &std::path::Path, cap: usize) -> EmbedderConfig {
    EmbedderConfig {
        enabled: true,
        model: repo().join(model),
        max_crops_per_step: cap,
        ..EmbedderConfig::default()
    }
}

/// One rendered step: each drone's frame, its boxes as detections and their actor ids.
pub struct Step {
    pub width: u32,
    pub height: u32,
    pub frames: Vec<Vec<u8>>,
    pub detections: Vec<Vec<Detection>>,
    pub actors: Vec<Vec<u32>>,
}

impl Step {
    pub fn frames(&self) -> Vec<StepFrame<'_>> {
        self.frames
            .iter()
            .zip(&self.detections)
            .map(|(px, d)| StepFrame {
                frame: FrameRef {
                    width: self.width,
                    height: self.height,
                    stride: self.width as usize * 3,
                    pixels: px,
                },
                detections: d,
            })
            .collect()
    }

    pub fn boxes(&self) -> usize {
        self.detections.iter().map(Vec::len).sum()
    }
}

/// The default deployment's simulator with `actors` people.
pub fn simulator(actors: usize) -> Simulator {
    let cfg = DeploymentConfig::load(&repo().join("configs/default.toml")).expect("config");
    let mut s = cfg.section::<sim::SimConfig>().expect("[sim]");
    s.actors = actors;
    Simulator::with_settings(&cfg, &s).expect("simulator")
}

/// Steps the simulator `frames` frames at 30 Hz, then renders every drone with its
/// truth boxes (at least 60 % visible and 10 px high) as detections.
pub fn render(sim: &mut Simulator, frames: usize) -> Step {
    for _ in 0..frames {
        sim.step(1.0 / 30.0);
    }
    let c = sim.camera(0);
    let (w, h) = (c.width, c.height);
    let mut step = Step {
        width: w,
        height: h,
        frames: Vec::new(),
        detections: Vec::new(),
        actors: Vec::new(),
    };
    for i in 0..sim.drone_count() {
        let mut px = vec![0u8; w as usize * h as usize * 3];
        sim.render_into(i, &mut px, w as usize * 3).expect("render");
        let boxes = sim.truth_boxes(i).expect("truth");
        let kept: Vec<_> = boxes
            .iter()
            .filter(|b| b.visible_fraction >= 0.6 && b.bbox.y2 - b.bbox.y1 >= 10.0)
            .copied()
            .collect();
        step.detections.push(
            kept.iter()
                .map(|b| Detection {
                    bbox: b.bbox,
                    score: 0.9,
                    class_id: 0,
                })
                .collect(),
        );
        step.actors.push(kept.iter().map(|b| b.actor_id).collect());
        step.frames.push(px);
    }
    step
}
