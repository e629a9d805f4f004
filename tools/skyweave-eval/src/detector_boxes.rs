//! The bundled (or any configured) detector as a box source for in-process evaluations:
//! renders every simulated drone's frame, runs them through [`detector::Pipeline`] exactly
//! as the service does (same plan, preprocessing, model, decoding, per-drone mapping), and
//! hands back each drone's detections. With [`DetectorBoxes::with_h264`] each frame goes
//! through H.264 first (x264enc zerolatency at a bitrate, then avdec_h264, in process: what
//! `skyweave-sim-camera` sends and a receiving ingest decodes).

use detector::{DetectorConfig, FrameView, Model, Pipeline};
use ipc_types::Detection;
use ipc_types::config::DeploymentConfig;
use sim::Simulator;
use sim_camera::codec::{EncoderSettings, Roundtrip};

use crate::localize::FrameDetector;

#[derive(Debug, thiserror::Error)]
pub enum DetectorBoxesError {
    // The inner error is the source (shown after this by `{:#}`), not repeated here.
    #[error("detector")]
    Pipeline(#[from] detector::PipelineError),
    #[error("detector")]
    Model(#[from] detector::ModelError),
    #[error("detector: the config has {config} drones, the simulator {sim}")]
    Drones { config: usize, sim: usize },
    #[error("H.264 at {kbps} kbit/s")]
    H264 {
        kbps: u32,
        #[source]
        source: sim_camera::codec::CodecError,
    },
}

/// The `[detector]` of a deployment over its simulated drones.
pub struct DetectorBoxes {
    pipeline: Pipeline,
    frames: Vec<Vec<u8>>,
    sizes: Vec<(u32, u32)>,
    out: Vec<Vec<Detection>>,
    /// One H.264 roundtrip a drone, with [`with_h264`](Self::with_h264).
    h264: Vec<Roundtrip>,
}

impl DetectorBoxes {
    /// Opens the model of `d`, the `[detector]` section of `cfg` (its path relative to the
    /// working directory) for the cameras of `cfg`'s drones, in config order (the
    /// simulator's order too).
    pub fn new(cfg: &DeploymentConfig, d: &DetectorConfig) -> Result<Self, DetectorBoxesError> {
        let sizes: Vec<(u32, u32)> = cfg
            .drones
            .iter()
            .map(|d| {
                let c = cfg.camera_of(d);
                (c.width, c.height)
            })
            .collect();
        let model = Model::open(d)?;
        let pipeline = Pipeline::new(model, &sizes, d)?;
        let frames = sizes
            .iter()
            .map(|&(w, h)| vec![0u8; w as usize * h as usize * 3])
            .collect();
        Ok(Self {
            pipeline,
            frames,
            sizes,
            out: Vec::new(),
            h264: Vec::new(),
        })
    }

    /// Passes every frame through H.264 at `kbps` kbit/s (a stream per drone, frames at
    /// `rate_hz`, a key frame every 30) before the detector sees it.
    pub fn with_h264(mut self, kbps: u32, rate_hz: f64) -> Result<Self, DetectorBoxesError> {
        let settings = EncoderSettings {
            bitrate_kbps: kbps,
            ..EncoderSettings::default()
        };
        self.h264 = self
            .sizes
            .iter()
            .map(|&(w, h)| Roundtrip::new(w, h, rate_hz, &settings))
            .collect::<Result<_, _>>()
            .map_err(|source| DetectorBoxesError::H264 { kbps, source })?;
        Ok(self)
    }
}

impl FrameDetector for DetectorBoxes {
    fn detect(&mut self, sim: &mut Simulator) -> Result<Vec<Vec<Detection>>, String> {
        if sim.drone_count() != self.sizes.len() {
            return Err(DetectorBoxesError::Drones {
                config: self.sizes.len(),
                sim: sim.drone_count(),
            }
            .to_string());
        }
        for (i, &(w, h)) in self.sizes.iter().enumerate() {
            let stride = w as usize * 3;
            sim.render_into(i, &mut self.frames[i], stride)
                .map_err(|e| format!("drone index {i}: render: {e}"))?;
            if let Some(rt) = self.h264.get_mut(i) {
                rt.process(&mut self.frames[i])
                    .map_err(|e| format!("drone index {i}: H.264: {e}"))?;
            }
            let view = FrameView {
                width: w,
                height: h,
                stride,
                pixels: &self.frames[i],
            };
            self.pipeline
                .write(i, Some(&view))
                .map_err(|e| format!("drone index {i}: preprocess: {e}"))?;
        }
        let present = vec![true; self.sizes.len()];
        self.pipeline
            .infer(&present, &mut self.out)
            .map_err(|e| e.to_string())?;
        Ok(self.out.clone())
    }
}

impl DetectorBoxes {
    /// [`FrameDetector::detect`] as boxes and scores, the form
    /// [`sim::mot_export::export_mot_detected`] writes.
    pub fn detect_boxes(
        &mut self,
        sim: &mut Simulator,
    ) -> Result<Vec<sim::mot_export::DetectedBoxes>, String> {
        Ok(self
            .detect(sim)?
            .into_iter()
            .map(|d| d.into_iter().map(|d| (d.bbox, d.score)).collect())
            .collect())
    }
}
