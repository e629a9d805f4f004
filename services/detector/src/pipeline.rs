//! Frames in, per-drone detections out: the plan, the preprocessor, the model, the decoder and
//! the way back into each drone's pixels, put together (no IPC: the service shell feeds it
//! frames borrowed from shared memory, tests and benchmarks feed it buffers).

use ipc_types::{Detection, monotonic_ns};

use crate::decode::{Candidate, DecodeError, DecodeParams, Decoder, Layout, detect_layout};
use crate::flip;
use crate::model::{Model, ModelError};
use crate::plan::{InputPlan, PlanError};
use crate::preprocess::{FrameView, PreprocessError, Preprocessor};
use crate::settings::{DetectorConfig, DetectorMode};

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{0}")]
    Plan(#[from] PlanError),
    #[error("model {path}: {source}")]
    Layout {
        path: String,
        #[source]
        source: DecodeError,
    },
    #[error("decoding: {0}")]
    Decode(#[from] DecodeError),
}

pub struct Pipeline {
    pre: Preprocessor,
    model: Model,
    layout: Layout,
    decoder: Decoder,
    /// The `[detector]` settings it runs with (mode, layout, thresholds, classes, most
    /// detections, flip TTA).
    settings: DetectorConfig,
    /// Images per run.
    chunk: usize,
    candidates: Vec<Vec<Candidate>>,
    /// The decoding of each run: [`DetectorConfig::decode_params`], or with flip TTA the
    /// same at the lower single-view threshold ([`flip::view_threshold`]).
    view_params: DecodeParams,
    /// With flip TTA: the mirrored input of one run, that view's candidates, the fused ones.
    mirrored: Vec<f32>,
    mirrored_candidates: Vec<Vec<Candidate>>,
    fuser: flip::Fuser,
    fused: Vec<Candidate>,
    /// Nanoseconds the model runs of the last [`Pipeline::infer`] took, decoding not counted.
    model_ns: u64,
}

impl Pipeline {
    /// Plans `frames` (width, height of each drone slot, config order) into `model`'s input,
    /// runs the warm-up inference and finds the output layout from what it returned; `settings`
    /// are the `[detector]` section (its model part is [`Model::open`]'s).
    pub fn new(
        model: Model,
        frames: &[(u32, u32)],
        settings: &DetectorConfig,
    ) -> Result<Self, PipelineError> {
        let plan = InputPlan::new(settings.mode, frames, model.input_w, model.input_h)?;
        let chunk = match settings.mode {
            DetectorMode::Single => 1,
            DetectorMode::Mosaic | DetectorMode::Grid | DetectorMode::Batch => {
                model.batch.unwrap_or(plan.images).min(plan.images)
            }
        };
        if settings.mode == DetectorMode::Batch && chunk < plan.images {
            tracing::warn!(
                "model {} has a fixed batch of {chunk}: {} images take {} runs",
                model.path().display(),
                plan.images,
                plan.images.div_ceil(chunk)
            );
        }
        let mut view_params = settings.decode_params();
        if settings.flip_tta {
            view_params.conf_threshold = flip::view_threshold(settings.conf_threshold);
        }
        let mut p = Self {
            pre: Preprocessor::new(plan),
            model,
            layout: Layout::End2end,
            decoder: Decoder::default(),
            settings: settings.clone(),
            chunk,
            candidates: Vec::new(),
            view_params,
            mirrored: Vec::new(),
            mirrored_candidates: Vec::new(),
            fuser: flip::Fuser::default(),
            fused: Vec::new(),
            model_ns: 0,
        };
        // Warm-up on the empty input; its output shape tells the layout.
        let len = p.pre.image_len() * chunk;
        let shape = p
            .model
            .run(&p.pre.tensor()[..len], chunk, |s, _| s.to_vec())?;
        let (w, h) = (p.model.input_w, p.model.input_h);
        p.layout =
            detect_layout(&shape, &p.model.meta, (w, h), p.settings.layout).map_err(|source| {
                PipelineError::Layout {
                    path: p.model.path().display().to_string(),
                    source,
                }
            })?;
        if let Some((mh, mw)) = p.model.meta.imgsz
            && (mw, mh) != (w, h)
        {
            tracing::warn!("model was exported for {mw}x{mh} and runs at {w}x{h}");
        }
        tracing::info!(
            model = %p.model.path().display(),
            layout = ?p.layout,
            input = format!("{w}x{h}"),
            images = p.pre.plan().images,
            per_run = chunk,
            "detector model ready"
        );
        Ok(p)
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    pub fn plan(&self) -> &InputPlan {
        self.pre.plan()
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Writes drone slot `slot`'s frame into the input (`None`: its place stays empty).
    pub fn write(
        &mut self,
        slot: usize,
        frame: Option<&FrameView<'_>>,
    ) -> Result<(), PreprocessError> {
        self.pre.write(slot, frame)
    }

    /// Nanoseconds the model runs of the last [`Pipeline::infer`] took (ONNX Runtime's `run`
    /// and reading its output), decoding, NMS and box mapping not counted.
    pub fn model_ns(&self) -> u64 {
        self.model_ns
    }

    /// Runs the model over the images that hold a frame of a `present` slot and puts each
    /// present slot's detections (its own pixels, best first) into `out[slot]`.
    pub fn infer(
        &mut self,
        present: &[bool],
        out: &mut Vec<Vec<Detection>>,
    ) -> Result<(), PipelineError> {
        let plan = self.pre.plan();
        let images = plan.images;
        out.resize_with(plan.tiles.len(), Vec::new);
        out.iter_mut().for_each(|v| v.clear());
        let needed: Vec<bool> = (0..images)
            .map(|img| {
                plan.tiles
                    .iter()
                    .zip(present)
                    .any(|(t, &p)| p && t.image == img)
            })
            .collect();
        let per = self.pre.image_len();
        let mut start = 0;
        self.model_ns = 0;
        while start < images {
            let n = self.chunk.min(images - start);
            if !needed[start..start + n].iter().any(|&b| b) {
                start += n;
                continue;
            }
            let data = &self.pre.tensor()[start * per..(start + n) * per];
            let (layout, params) = (self.layout, &self.view_params);
            let (decoder, cands) = (&mut self.decoder, &mut self.candidates);
            let (t0, model_ns) = (monotonic_ns(), &mut self.model_ns);
            self.model.run(data, n, |shape, values| {
                *model_ns += monotonic_ns().saturating_sub(t0);
                decoder.decode(layout, shape, values, n, params, cands)
            })??;
            if self.settings.flip_tta {
                let w = self.model.input_w;
                self.mirrored.resize(data.len(), 0.0);
                flip::mirror_rows(data, &mut self.mirrored, w as usize);
                let (decoder, cands) = (&mut self.decoder, &mut self.mirrored_candidates);
                let (t0, model_ns) = (monotonic_ns(), &mut self.model_ns);
                self.model.run(&self.mirrored, n, |shape, values| {
                    *model_ns += monotonic_ns().saturating_sub(t0);
                    decoder.decode(layout, shape, values, n, params, cands)
                })??;
                for (plain, mirrored) in self
                    .candidates
                    .iter_mut()
                    .zip(&mut self.mirrored_candidates)
                {
                    for c in mirrored.iter_mut() {
                        c.bbox = flip::unmirror(&c.bbox, w as f32);
                    }
                    self.fuser.fuse(
                        plain,
                        mirrored,
                        self.settings.iou_threshold,
                        self.settings.conf_threshold,
                        &mut self.fused,
                    );
                    std::mem::swap(plain, &mut self.fused);
                }
            }
            let plan = self.pre.plan();
            for (j, cs) in self.candidates.iter().enumerate() {
                for c in cs {
                    if let Some((slot, b)) = plan.map_box(start + j, &c.bbox)
                        && present.get(slot).copied().unwrap_or(false)
                    {
                        out[slot].push(Detection {
                            bbox: b,
                            score: c.score,
                            class_id: c.class_id,
                        });
                    }
                }
            }
            start += n;
        }
        for v in out.iter_mut() {
            v.sort_by(|a, b| b.score.total_cmp(&a.score));
            v.truncate(self.settings.max_detections);
        }
        Ok(())
    }
}
