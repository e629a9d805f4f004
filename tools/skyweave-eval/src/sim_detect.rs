//! Detection metrics of the configured detector on the simulator's own frames, in process:
//! every step each drone's frame is rendered (and with `--h264-bitrate`, passed through
//! H.264 first, as a receiving ingest would see it), the detector runs on it as the service
//! does, and its boxes are scored against the drone's truth boxes labelled as the dataset
//! export labels them ([`sim::dataset::labelled`]: class 0, person).

use ipc_types::SimTruth;
use ipc_types::config::DeploymentConfig;
use sim::Simulator;

use crate::detect::{GtBox, PredBox};
use crate::localize::FrameDetector;

/// Ground truth and predictions of a simulated run, one image a drone and step
/// (`"{step}-{drone}"`).
#[derive(Debug, Clone, Default)]
pub struct SimDetections {
    pub images: usize,
    pub gt: Vec<GtBox>,
    pub preds: Vec<PredBox>,
}

#[derive(Debug, thiserror::Error)]
pub enum SimDetectError {
    #[error(transparent)]
    Sim(#[from] sim::SimError),
    #[error("step {step}: {detail}")]
    Detector { step: u64, detail: String },
}

/// Runs `steps` steps of `dt_s` of `cfg`'s simulator and `detector` on every frame.
pub fn run(
    cfg: &DeploymentConfig,
    steps: u64,
    dt_s: f64,
    detector: &mut dyn FrameDetector,
) -> Result<SimDetections, SimDetectError> {
    let mut sim = Simulator::new(cfg)?;
    let mut truth: Box<SimTruth> = Box::default();
    let mut out = SimDetections::default();
    for step in 0..steps {
        sim.step(dt_s);
        let dets = detector
            .detect(&mut sim)
            .map_err(|detail| SimDetectError::Detector { step, detail })?;
        sim.fill_truth(&mut truth);
        for (i, dets) in dets.iter().enumerate() {
            let drone = sim.drone_id(i);
            let image = format!("{step}-{drone}");
            out.images += 1;
            if let Some(t) = truth.drones.iter().find(|d| d.drone == drone) {
                out.gt.extend(
                    t.boxes
                        .iter()
                        .filter(|b| sim::dataset::labelled(b))
                        .map(|b| GtBox {
                            image: image.clone(),
                            class: 0,
                            bbox: b.bbox,
                        }),
                );
            }
            out.preds.extend(dets.iter().map(|d| PredBox {
                image: image.clone(),
                class: d.class_id,
                bbox: d.bbox,
                score: d.score,
            }));
        }
    }
    Ok(out)
}
