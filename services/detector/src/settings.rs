//! The `[detector]` section of the deployment config, owned here: what the model is opened
//! with ([`crate::Model::open`]) and how the pipeline runs it ([`crate::Pipeline::new`]),
//! deserialised straight into those settings (no copy of its own), and its range checks.

use std::path::PathBuf;

use ipc_types::messages::MAX_DETECTIONS;
use ipc_types::{DeploymentConfig, Section};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::decode::DecodeParams;

/// How the detector arranges the drones' frames into model inputs.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum DetectorMode {
    /// Four drones' frames in one 2x2 mosaic, letterboxed into one input (the paper's way).
    #[default]
    Mosaic,
    /// Up to four drones' frames in one image, in the grid that gives them the largest scale
    /// (four 16:9 frames: the 2x2 mosaic; one frame: the whole input; two or three:
    /// stacked); more than four drones share their images evenly (six: three and three).
    Grid,
    /// One letterboxed image per drone in an N x 3 x H x W input (a dynamic batch axis).
    Batch,
    /// One drone's image per inference.
    Single,
}

/// Output layout of the detector model.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum OutputLayout {
    /// From the output shape and the ONNX metadata.
    #[default]
    Auto,
    /// `[B, 4+nc, A]`: cx, cy, w, h, class scores (YOLOv8 / v11).
    Yolov8,
    /// `[B, A, 5+nc]`: cx, cy, w, h, objectness, class scores (YOLOv5 / v7).
    Yolov5,
    /// `[B, N, 6]`: x1, y1, x2, y2, score, class (NMS inside the model).
    End2end,
    /// `[N, 7]`: batch id, x1, y1, x2, y2, class, score (YOLOv7 `--end2end`).
    Yolov7End2end,
}

/// Where the detector runs its model.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum ExecutionProviderKind {
    /// ONNX Runtime's CPU provider.
    #[default]
    Cpu,
    /// Needs the `cuda` cargo feature and an ONNX Runtime built with CUDA.
    Cuda,
    /// Needs the `tensorrt` cargo feature and an ONNX Runtime built with TensorRT.
    Tensorrt,
}

/// The batched detector (one process for every drone): `[detector]`.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// ONNX model; a relative path is taken from the working directory.
    pub model: PathBuf,
    /// How the drones' frames are arranged into model inputs.
    pub mode: DetectorMode,
    /// Output layout of the model.
    pub layout: OutputLayout,
    /// Where the model runs.
    pub execution_provider: ExecutionProviderKind,
    /// ONNX Runtime intra-op threads (0 = its default).
    #[schemars(range(max = 256))]
    pub intra_threads: usize,
    /// Whether ONNX Runtime's intra-op threads spin-wait for work after a run (ONNX
    /// Runtime's own default) or sleep at once (`session.intra_op.allow_spinning`; off by
    /// default): on two cores spinning took 0.7 of a core the trackers, the embedder and
    /// the rest need, and made the soak's p99 worse (docs/src/performance.md, "Soak").
    pub intra_spinning: bool,
    /// A batch goes out this long after its first frame arrived, even if a drone is missing,
    /// ms.
    #[schemars(range(min = 1, max = 10_000))]
    pub batch_timeout_ms: u64,
    /// Square model input side for models with dynamic height and width, pixels: 0 = from
    /// the model (832 when the model does not say), else 32 to 8192.
    #[schemars(range(max = 8192))]
    pub input_size: u32,
    /// Smallest score kept. The default (0.55) is the bundled model's operating point
    /// (its best F1 on the held-out set is at 0.537 in one run, 0.493 with flip TTA,
    /// models/README.md); Ultralytics exports are usually run at 0.25.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub conf_threshold: f32,
    /// IoU above which class-aware NMS drops the lower-scored box.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub iou_threshold: f32,
    /// Class ids to keep (empty = all).
    pub classes: Vec<u32>,
    /// Most detections reported per frame (at most 256, the message's capacity).
    #[schemars(range(min = 1, max = 256))]
    pub max_detections: usize,
    /// Horizontal-flip test-time augmentation: each input also runs mirrored and the two
    /// views' boxes are fused (score-weighted mean, mean score). Two inferences a batch;
    /// more accurate boxes on small people (models/README.md).
    pub flip_tta: bool,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            model: PathBuf::from("models/person-832.onnx"),
            mode: DetectorMode::Mosaic,
            layout: OutputLayout::Auto,
            execution_provider: ExecutionProviderKind::Cpu,
            intra_threads: 2,
            intra_spinning: false,
            batch_timeout_ms: 50,
            input_size: 0,
            conf_threshold: 0.55,
            iou_threshold: 0.45,
            classes: Vec::new(),
            max_detections: MAX_DETECTIONS,
            flip_tta: false,
        }
    }
}

impl DetectorConfig {
    /// The decoding of one view: the thresholds and class filter, with the decoder's own
    /// limit of boxes into NMS.
    pub fn decode_params(&self) -> DecodeParams {
        DecodeParams {
            conf_threshold: self.conf_threshold,
            iou_threshold: self.iou_threshold,
            classes: self.classes.clone(),
            ..DecodeParams::default()
        }
    }
}

impl Section for DetectorConfig {
    const NAME: &'static str = "detector";

    fn validate(&self, _: &DeploymentConfig) -> Result<(), (String, String)> {
        if self.model.as_os_str().is_empty() {
            return Err(("model".into(), "must not be empty".into()));
        }
        // The schema's range of `max_detections` is MAX_DETECTIONS written out.
        const _: () = assert!(MAX_DETECTIONS == 256);
        if self.input_size != 0 && self.input_size < 32 {
            return Err((
                "input_size".into(),
                format!(
                    "{} is neither 0 (from the model) nor 32 to 8192",
                    self.input_size
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn section(text: &str) -> Result<DetectorConfig, ipc_types::config::ConfigError> {
        DeploymentConfig::parse(text, "t.toml")?.section::<DetectorConfig>()
    }

    #[test]
    fn detector_section_defaults_and_ranges() {
        let d = section(MINIMAL).unwrap();
        assert_eq!(d.mode, DetectorMode::Mosaic);
        assert_eq!(d.batch_timeout_ms, 50);
        let text = format!(
            "[detector]\nlayout = \"yolov7_end2end\"\nexecution_provider = \"tensorrt\"\n{MINIMAL}"
        );
        let d = section(&text).unwrap();
        assert_eq!(d.layout, OutputLayout::Yolov7End2end);
        assert_eq!(d.execution_provider, ExecutionProviderKind::Tensorrt);
        let text = format!("[detector]\niou_threshold = 1.5\n{MINIMAL}");
        let e = section(&text).unwrap_err();
        assert_eq!(e.key, "detector.iou_threshold");
        let text = format!("[detector]\nmodle = \"x.onnx\"\n{MINIMAL}");
        let e = section(&text).unwrap_err();
        assert!(e.to_string().starts_with("t.toml:2:"), "{e}");
        assert!(e.to_string().contains("modle"), "{e}");
    }

    #[test]
    fn every_range_check_names_its_key() {
        for (line, key) in [
            ("model = \"\"", "detector.model"),
            ("intra_threads = 257", "detector.intra_threads"),
            ("batch_timeout_ms = 0", "detector.batch_timeout_ms"),
            ("input_size = 16", "detector.input_size"),
            ("conf_threshold = -0.1", "detector.conf_threshold"),
            ("max_detections = 0", "detector.max_detections"),
        ] {
            let text = format!("[detector]\n{line}\n{MINIMAL}");
            let e = section(&text).unwrap_err();
            assert_eq!(e.key, key, "{line}");
        }
        let text = format!("[detector]\ninput_size = 0\n{MINIMAL}");
        assert_eq!(section(&text).map(|d| d.input_size).ok(), Some(0));
    }

    #[test]
    fn decode_params_are_the_sections_thresholds_and_classes() {
        let d = DetectorConfig {
            conf_threshold: 0.3,
            iou_threshold: 0.6,
            classes: vec![0, 2],
            ..DetectorConfig::default()
        };
        let p = d.decode_params();
        assert_eq!(
            (p.conf_threshold, p.iou_threshold, p.classes),
            (0.3, 0.6, vec![0, 2])
        );
        assert_eq!(p.max_candidates, DecodeParams::default().max_candidates);
    }
}
