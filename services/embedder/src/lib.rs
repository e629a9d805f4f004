//! The re-identification embedder, without IPC: the crops of every detection of a step (all
//! drones' frames) are resized straight from the frames' pixels (the loaned shared-memory
//! slices, never copied whole) into one batch of the model's input, run through one ONNX
//! re-id model, and each output L2-normalised. A cap bounds the crops of a step; the ones
//! left out are reported per frame ([`FrameEmbeddings::left_out`]), never dropped silently.
//! Set by the `[embedder]` section of the config ([`EmbedderConfig`]).

use std::path::PathBuf;
use std::time::Instant;

use fast_image_resize as fir;
use ipc_types::messages::{EMBEDDING_DIM, MAX_EMBEDDINGS};
use ipc_types::{
    DeploymentConfig, Detection, Embedding, Embeddings, Origin, Section, Stage, Trace,
};
use ort::environment::Environment;
use ort::session::Session;
use ort::value::TensorRef;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// `[embedder]`: the re-id model and the cap on crops per step.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EmbedderConfig {
    /// Whether the embeddings are computed and published at all.
    pub enabled: bool,
    /// ONNX re-id model: input `[N, 3, H, W]` RGB in 0..1, output `[N, 128]`.
    pub model: PathBuf,
    /// Most crops embedded per step (every drone's detections together); the rest are
    /// counted as left out. At most 64 per drone reach the message in any case.
    #[schemars(range(min = 1, max = 4096))]
    pub max_crops_per_step: usize,
    /// ONNX Runtime intra-op threads (0 = its default).
    #[schemars(range(max = 256))]
    pub intra_threads: usize,
    /// Whether ONNX Runtime's intra-op threads spin-wait for work after a run (ONNX
    /// Runtime's own default) or sleep at once (`session.intra_op.allow_spinning`; off by
    /// default, as the detector's).
    pub intra_spinning: bool,
    /// Boxes smaller than this (pixels, width or height) are not cropped (left out).
    #[schemars(range(min = 1.0, max = 1000.0))]
    pub min_box_px: f32,
    /// Nice value (0..19) of the embedder's thread in the detector's process: the re-id model
    /// runs there, behind the detector's own loop on a busy machine (0 = the detector's own).
    #[schemars(range(min = 0, max = 19))]
    pub nice: i32,
    /// Where the re-id model runs in the detector's process: `thread` (its own thread at
    /// `nice`, beside the detector's loop) or `inline` (the detector's loop runs it right
    /// after publishing the step's detections, before it takes the next step).
    pub placement: Placement,
}

/// `[embedder] placement`.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, JsonSchema, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Placement {
    #[default]
    Thread,
    Inline,
}

impl Default for EmbedderConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            model: PathBuf::from("models/reid-small-64x32-int8.onnx"),
            max_crops_per_step: 128,
            intra_threads: 1,
            intra_spinning: false,
            min_box_px: 2.0,
            nice: 10,
            placement: Placement::Thread,
        }
    }
}

impl Section for EmbedderConfig {
    const NAME: &'static str = "embedder";

    fn validate(&self, _: &DeploymentConfig) -> Result<(), (String, String)> {
        if self.model.as_os_str().is_empty() {
            return Err(("model".into(), "must not be empty".into()));
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EmbedderError {
    #[error(
        "re-id model {path} does not exist: set embedder.model to an ONNX re-id model (the bundled models/reid-small-64x32-int8.onnx, see models/REID.md)"
    )]
    Missing { path: PathBuf },
    #[error(
        "re-id model {path} cannot be loaded: {detail} (truncated, or not ONNX? see models/REID.md)"
    )]
    Load { path: PathBuf, detail: String },
    #[error("re-id model {path} does not fit: {detail} (see models/REID.md)")]
    Unsupported { path: PathBuf, detail: String },
    #[error(
        "frame of {width}x{height} with stride {stride} and {len} bytes cannot be cropped: {detail}"
    )]
    Frame {
        width: u32,
        height: u32,
        stride: usize,
        len: usize,
        detail: String,
    },
    #[error("re-id inference failed: {0}")]
    Run(String),
}

/// A frame as the embedder reads it: RGB8 rows `stride` bytes apart (the shared-memory
/// sample's payload, borrowed).
#[derive(Debug, Clone, Copy)]
pub struct FrameRef<'a> {
    pub width: u32,
    pub height: u32,
    pub stride: usize,
    pub pixels: &'a [u8],
}

/// One frame of a step: its pixels and its detections, in the detections message's order.
#[derive(Debug, Clone, Copy)]
pub struct StepFrame<'a> {
    pub frame: FrameRef<'a>,
    pub detections: &'a [Detection],
}

/// What the step gave one frame: an embedding per detection (`None` = left out: over the
/// cap, too small, or past [`MAX_EMBEDDINGS`]).
#[derive(Debug, Clone, Default)]
pub struct FrameEmbeddings {
    pub embeddings: Vec<Option<[f32; EMBEDDING_DIM]>>,
    pub left_out: u32,
}

/// What one step cost.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepReport {
    /// Crops embedded (the model's batch).
    pub crops: usize,
    /// Detections of the step without an embedding.
    pub left_out: usize,
    /// Cropping and resizing into the model input, microseconds.
    pub crop_us: u64,
    /// The model run, microseconds.
    pub model_us: u64,
    /// The whole step (crops, model, normalising), microseconds.
    pub total_us: u64,
}

/// The crops of one step cut into the model's input ([`Cropper::crop_step`]), ready for
/// [`ReidModel::embed`]. It owns its pixels (the crops, resized: never a frame), so it may go
/// to another thread while the frames go back to their publishers.
#[derive(Debug, Clone, Default)]
pub struct StepCrops {
    /// Planar RGB in 0..1, one model input per crop.
    input: Vec<f32>,
    /// (frame, detection) of each crop of `input`, in order.
    items: Vec<(usize, usize)>,
    /// Per frame, its detections' entries (all `None` yet) and those already left out.
    frames: Vec<FrameEmbeddings>,
    crop_us: u64,
}

impl StepCrops {
    /// Crops in the model's batch.
    pub fn crops(&self) -> usize {
        self.items.len()
    }

    /// Frames of the step.
    pub fn frames(&self) -> usize {
        self.frames.len()
    }

    /// Detections of the step left out so far (cap, size, outside the frame).
    pub fn left_out(&self) -> usize {
        self.frames.iter().map(|f| f.left_out as usize).sum()
    }

    /// Cutting the crops, microseconds.
    pub fn crop_us(&self) -> u64 {
        self.crop_us
    }
}

/// Cuts every detection of a step from its frame into the model's input: the cap, the
/// smallest box, and the reusable resize buffers. Needs no model (its size comes from one).
pub struct Cropper {
    /// Model input height and width.
    pub input_h: u32,
    pub input_w: u32,
    cap: usize,
    min_box: f32,
    resizer: fir::Resizer,
    scratch: Vec<u8>,
    lut: [f32; 256],
}

impl std::fmt::Debug for Cropper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Cropper(input {}x{}, cap {})",
            self.input_w, self.input_h, self.cap
        )
    }
}

impl Cropper {
    /// Crops of `input_w` x `input_h` with the cap and smallest box of `cfg`.
    pub fn new(cfg: &EmbedderConfig, input_w: u32, input_h: u32) -> Self {
        Self {
            input_h,
            input_w,
            cap: cfg.max_crops_per_step,
            min_box: cfg.min_box_px,
            resizer: fir::Resizer::new(),
            scratch: vec![0; (input_h * input_w * 3) as usize],
            lut: std::array::from_fn(|i| i as f32 / 255.0),
        }
    }

    fn per_crop(&self) -> usize {
        3 * self.input_h as usize * self.input_w as usize
    }

    /// Cuts every detection of `frames` (one step): crops taken in turns across the frames
    /// (each frame's first detection, then each one's second, ...), so a cap leaves out the
    /// last detections of the busiest frames.
    pub fn crop_step(&mut self, frames: &[StepFrame<'_>]) -> Result<StepCrops, EmbedderError> {
        let t0 = Instant::now();
        let mut out: Vec<FrameEmbeddings> = frames
            .iter()
            .map(|f| FrameEmbeddings {
                embeddings: vec![None; f.detections.len().min(MAX_EMBEDDINGS)],
                left_out: 0,
            })
            .collect();
        // (frame, detection) of each crop, in turns across the frames.
        let mut order = Vec::new();
        let most = frames.iter().map(|f| f.detections.len()).max().unwrap_or(0);
        for i in 0..most {
            for (fi, f) in frames.iter().enumerate() {
                if let Some(d) = f.detections.get(i) {
                    let b = d.bbox;
                    let usable = i < MAX_EMBEDDINGS
                        && b.x2 - b.x1 >= self.min_box
                        && b.y2 - b.y1 >= self.min_box;
                    if usable && order.len() < self.cap {
                        order.push((fi, i));
                    } else {
                        out[fi].left_out += 1;
                    }
                }
            }
        }
        let per = self.per_crop();
        let mut input = vec![0.0; order.len() * per];
        let mut written = Vec::with_capacity(order.len());
        for &(fi, di) in &order {
            let f = &frames[fi];
            let at = written.len() * per;
            // A box with no pixels inside the frame is left out; the next crop takes its place.
            if self.crop_into(&f.frame, &f.detections[di], &mut input[at..at + per])? {
                written.push((fi, di));
            } else {
                out[fi].left_out += 1;
            }
        }
        input.truncate(written.len() * per);
        Ok(StepCrops {
            input,
            items: written,
            frames: out,
            crop_us: t0.elapsed().as_micros() as u64,
        })
    }

    /// Resizes detection `d`'s box of `f` into `out` (planar RGB in 0..1). `false` when the
    /// box has no pixels inside the frame.
    fn crop_into(
        &mut self,
        f: &FrameRef<'_>,
        d: &Detection,
        out: &mut [f32],
    ) -> Result<bool, EmbedderError> {
        let bad = |detail: String| EmbedderError::Frame {
            width: f.width,
            height: f.height,
            stride: f.stride,
            len: f.pixels.len(),
            detail,
        };
        if f.stride < f.width as usize * 3 || !f.stride.is_multiple_of(3) {
            return Err(bad(
                "the stride is not a whole number of pixels of a row".into()
            ));
        }
        let need = f.stride * f.height as usize;
        if f.pixels.len() < need {
            return Err(bad(format!("{need} bytes are needed")));
        }
        let (fw, fh) = (f.width as f64, f.height as f64);
        let b = d.bbox;
        let x1 = (b.x1 as f64).clamp(0.0, fw);
        let y1 = (b.y1 as f64).clamp(0.0, fh);
        let x2 = (b.x2 as f64).clamp(0.0, fw);
        let y2 = (b.y2 as f64).clamp(0.0, fh);
        if !(x2 - x1 >= 1.0 && y2 - y1 >= 1.0) {
            return Ok(false);
        }
        let full_w = (f.stride / 3) as u32;
        let src =
            fir::images::ImageRef::new(full_w, f.height, &f.pixels[..need], fir::PixelType::U8x3)
                .map_err(|e| bad(e.to_string()))?;
        let (w, h) = (self.input_w, self.input_h);
        let mut dst =
            fir::images::Image::from_slice_u8(w, h, &mut self.scratch, fir::PixelType::U8x3)
                .map_err(|e| bad(e.to_string()))?;
        let opts = fir::ResizeOptions::new()
            .resize_alg(fir::ResizeAlg::Interpolation(fir::FilterType::Bilinear))
            .crop(x1, y1, x2 - x1, y2 - y1);
        self.resizer
            .resize(&src, &mut dst, &opts)
            .map_err(|e| bad(e.to_string()))?;
        let plane = (w * h) as usize;
        let (r, rest) = out.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        for (p, px) in self.scratch.chunks_exact(3).enumerate() {
            r[p] = self.lut[px[0] as usize];
            g[p] = self.lut[px[1] as usize];
            b[p] = self.lut[px[2] as usize];
        }
        Ok(true)
    }
}

/// The opened re-id model (an ONNX Runtime session: it may run on another thread than the
/// one that cut the crops).
pub struct ReidModel {
    session: Session,
    input_name: String,
    path: PathBuf,
    /// Model input height and width.
    pub input_h: u32,
    pub input_w: u32,
}

impl std::fmt::Debug for ReidModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "ReidModel({}, input {}x{})",
            self.path.display(),
            self.input_w,
            self.input_h
        )
    }
}

impl ReidModel {
    /// Opens `cfg.model` on the ONNX Runtime environment `env` (the detector's,
    /// `detector::model::environment`), checks its input and output shapes and runs it once
    /// (warm-up). Its intra-op threads (when `cfg.intra_threads` > 1) are made here, with the
    /// calling thread's scheduling priority.
    pub fn open(cfg: &EmbedderConfig, env: &Environment) -> Result<Self, EmbedderError> {
        let path = cfg.model.clone();
        if !path.is_file() {
            return Err(EmbedderError::Missing { path });
        }
        let load = |e: String| EmbedderError::Load {
            path: path.clone(),
            detail: e,
        };
        let mut b = Session::builder(env).map_err(|e| load(e.to_string()))?;
        if cfg.intra_threads > 0 {
            b = b
                .with_intra_threads(cfg.intra_threads)
                .map_err(|e| load(e.to_string()))?;
        }
        b = b
            .with_intra_op_spinning(cfg.intra_spinning)
            .map_err(|e| load(e.to_string()))?;
        let session = b.commit_from_file(&path).map_err(|e| load(e.to_string()))?;
        let unsupported = |d: String| EmbedderError::Unsupported {
            path: path.clone(),
            detail: d,
        };
        let input = session
            .inputs()
            .first()
            .ok_or_else(|| unsupported("it has no input".into()))?;
        let shape: Vec<i64> = input
            .dtype()
            .tensor_shape()
            .map(|s| s.to_vec())
            .ok_or_else(|| unsupported("its input is not a tensor".into()))?;
        let [_, 3, h, w] = shape[..] else {
            return Err(unsupported(format!(
                "input shape {shape:?}, [N, 3, H, W] is needed"
            )));
        };
        if h <= 0 || w <= 0 {
            return Err(unsupported(format!(
                "input height and width must be fixed, the model has {shape:?}"
            )));
        }
        let mut m = Self {
            input_name: input.name().to_string(),
            session,
            path,
            input_h: h as u32,
            input_w: w as u32,
        };
        let warm = vec![0.5; 2 * 3 * (h * w) as usize];
        let out = m.run(&warm, 2)?;
        if out.len() != 2 * EMBEDDING_DIM {
            return Err(EmbedderError::Unsupported {
                path: m.path.clone(),
                detail: format!(
                    "it gives {} values for 2 crops, {} per crop are needed",
                    out.len(),
                    EMBEDDING_DIM
                ),
            });
        }
        Ok(m)
    }

    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// Runs the step's crops in one batch and L2-normalises each output: one
    /// [`FrameEmbeddings`] per frame of the step, in order, and what the step cost (its
    /// cropping included).
    pub fn embed(
        &mut self,
        crops: StepCrops,
    ) -> Result<(Vec<FrameEmbeddings>, StepReport), EmbedderError> {
        let t1 = Instant::now();
        let StepCrops {
            input,
            items,
            mut frames,
            crop_us,
        } = crops;
        let n = items.len();
        if n > 0 {
            let values = self.run(&input, n)?;
            for (k, &(fi, di)) in items.iter().enumerate() {
                let mut v = [0f32; EMBEDDING_DIM];
                v.copy_from_slice(&values[k * EMBEDDING_DIM..(k + 1) * EMBEDDING_DIM]);
                if normalise(&mut v) {
                    frames[fi].embeddings[di] = Some(v);
                } else {
                    frames[fi].left_out += 1;
                }
            }
        }
        let model_us = t1.elapsed().as_micros() as u64;
        let left_out = frames.iter().map(|f| f.left_out as usize).sum();
        Ok((
            frames,
            StepReport {
                crops: n,
                left_out,
                crop_us,
                model_us,
                total_us: crop_us + model_us,
            },
        ))
    }

    /// Runs the first `n` crops of `input`; the output values, `n x EMBEDDING_DIM`.
    fn run(&mut self, input: &[f32], n: usize) -> Result<Vec<f32>, EmbedderError> {
        let (h, w) = (self.input_h as usize, self.input_w as usize);
        let tensor = TensorRef::from_array_view(([n, 3, h, w], &input[..n * 3 * h * w]))
            .map_err(|e| EmbedderError::Run(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(|e| EmbedderError::Run(e.to_string()))?;
        let (shape, values) = outputs[0]
            .try_extract_tensor::<f32>()
            .map_err(|e| EmbedderError::Run(format!("first output is not an f32 tensor: {e}")))?;
        if values.len() != n * EMBEDDING_DIM {
            return Err(EmbedderError::Run(format!(
                "output shape {shape:?} for {n} crops, [{n}, {EMBEDDING_DIM}] is needed"
            )));
        }
        Ok(values.to_vec())
    }
}

/// The re-id model with its cropper: a step's crops and their embeddings in one call, on one
/// thread ([`Embedder::into_parts`] gives the two halves to two threads).
pub struct Embedder {
    pub cropper: Cropper,
    pub model: ReidModel,
}

impl std::fmt::Debug for Embedder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Embedder({}, input {}x{}, cap {})",
            self.model.path.display(),
            self.cropper.input_w,
            self.cropper.input_h,
            self.cropper.cap
        )
    }
}

impl Embedder {
    /// Opens the model ([`ReidModel::open`]) and a cropper of its input size.
    pub fn open(cfg: &EmbedderConfig, env: &Environment) -> Result<Self, EmbedderError> {
        let model = ReidModel::open(cfg, env)?;
        let cropper = Cropper::new(cfg, model.input_w, model.input_h);
        Ok(Self { cropper, model })
    }

    pub fn path(&self) -> &std::path::Path {
        self.model.path()
    }

    pub fn into_parts(self) -> (Cropper, ReidModel) {
        (self.cropper, self.model)
    }

    /// Embeds every detection of `frames` (one step) in one batch ([`Cropper::crop_step`],
    /// then [`ReidModel::embed`]). Returns one [`FrameEmbeddings`] per frame, in order.
    pub fn embed_step(
        &mut self,
        frames: &[StepFrame<'_>],
    ) -> Result<(Vec<FrameEmbeddings>, StepReport), EmbedderError> {
        let crops = self.cropper.crop_step(frames)?;
        self.model.embed(crops)
    }
}

/// Scales `v` to unit length; `false` when it has none (zero or not finite).
pub fn normalise(v: &mut [f32]) -> bool {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if !(n.is_finite() && n > 1e-12) {
        return false;
    }
    v.iter_mut().for_each(|x| *x /= n);
    true
}

/// Fills drone `origin.drone`'s `embeddings` message: the frame's origin and trace (the
/// detections'), `detections` entries (zero where left out), the left-out count, the step's
/// crops and time; stamps [`Stage::EmbedderRecv`] at `recv_ns` and the send time last.
pub fn fill_embeddings(
    origin: Origin,
    trace: Trace,
    detections: usize,
    frame: &FrameEmbeddings,
    step: &StepReport,
    recv_ns: u64,
    m: &mut Embeddings,
) {
    m.origin = origin;
    m.trace = trace;
    m.trace.stamp(Stage::EmbedderRecv, recv_ns);
    m.detections = detections as u32;
    m.left_out = frame.left_out;
    m.step_crops = step.crops as u32;
    m.step_us = step.total_us.min(u32::MAX as u64) as u32;
    m.embeddings.clear();
    for e in &frame.embeddings {
        m.embeddings.push(Embedding {
            v: e.unwrap_or([0.0; EMBEDDING_DIM]),
        });
    }
    m.trace
        .stamp(Stage::EmbedderSend, ipc_types::monotonic_ns());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalising_gives_unit_length_and_refuses_zero() {
        let mut v = [3.0, 4.0];
        assert!(normalise(&mut v));
        assert!((v[0] - 0.6).abs() < 1e-6 && (v[1] - 0.8).abs() < 1e-6);
        let mut z = [0.0; 4];
        assert!(!normalise(&mut z));
        let mut n = [f32::NAN, 1.0];
        assert!(!normalise(&mut n));
    }

    #[test]
    fn the_section_checks_its_ranges() {
        let cfg = DeploymentConfig::parse(
            "[embedder]\nmax_crops_per_step = 0\n[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n",
            "t.toml",
        )
        .unwrap();
        let e = cfg.section::<EmbedderConfig>().unwrap_err();
        assert!(e.to_string().contains("max_crops_per_step"), "{e}");
    }
}

#[cfg(test)]
mod default_config {
    use super::*;

    #[test]
    fn the_default_deployment_has_an_embedder_section_that_loads() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.toml");
        let cfg = DeploymentConfig::load(&path).expect("configs/default.toml");
        let e = cfg.section::<EmbedderConfig>().expect("[embedder]");
        assert_eq!(e.model, PathBuf::from("models/reid-small-64x32-int8.onnx"));
        assert!(e.max_crops_per_step >= 64);
    }
}
