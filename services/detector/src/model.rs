//! The ONNX model through ort (`load-dynamic`): finding ONNX Runtime, opening the session on
//! the configured execution provider, reading the input size and metadata, warm-up, runs.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::Session;
use ort::value::TensorRef;

use crate::decode::ModelMeta;
use crate::settings::{DetectorConfig, ExecutionProviderKind};

/// The fix for a missing or wrong ONNX Runtime.
const SETUP_HINT: &str = "run `cargo xtask setup` (it installs ONNX Runtime 1.31.1 in target/onnxruntime/lib), or set ORT_DYLIB_PATH to a libonnxruntime.so of 1.31 or later";

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("ONNX Runtime: {detail}; {SETUP_HINT}")]
    Runtime { detail: String },
    #[error(
        "model file {path} does not exist: set detector.model in the config to an ONNX detector (the bundled models/person-832.onnx comes from tools/train-detector, see models/README.md)"
    )]
    Missing { path: PathBuf },
    #[error(
        "model file {path} cannot be loaded: {detail} (is it truncated, or not an ONNX model? \
         copy it again, or set detector.model to a complete ONNX detector, see models/README.md)"
    )]
    Load { path: PathBuf, detail: String },
    #[error(
        "model file {path} does not fit: {detail} (set detector.model to a detector of \
         this kind, see models/README.md)"
    )]
    Unsupported { path: PathBuf, detail: String },
    #[error("execution provider {ep}: {detail}")]
    Provider { ep: &'static str, detail: String },
    #[error("inference failed: {0}")]
    Run(String),
}

/// Where the ONNX Runtime library is taken from: `ORT_DYLIB_PATH` when the user set it,
/// otherwise the copy `cargo xtask setup` bundles in `<target>/onnxruntime/lib`, looked for
/// above the running executable (`target/<profile>/[deps/]`), then in this repository's
/// `target/`. When none exists, the repository's path (for the error message).
pub fn ort_dylib_path() -> PathBuf {
    if let Some(v) = std::env::var_os("ORT_DYLIB_PATH").filter(|v| !v.is_empty()) {
        return PathBuf::from(v);
    }
    const REL: &str = "onnxruntime/lib/libonnxruntime.so";
    let mut candidates = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        for dir in exe.ancestors().skip(1).take(4) {
            candidates.push(dir.join(REL));
        }
    }
    if let Some(t) = std::env::var_os("CARGO_TARGET_DIR") {
        candidates.push(PathBuf::from(t).join(REL));
    }
    let repo_target = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target");
    candidates.push(repo_target.join(REL));
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .unwrap_or_else(|| repo_target.join(REL))
}

static ENV: OnceLock<Result<Environment, String>> = OnceLock::new();

/// Loads ONNX Runtime (once per process) and returns its environment.
pub fn environment() -> Result<&'static Environment, ModelError> {
    ENV.get_or_init(|| {
        let path = ort_dylib_path();
        // (A relative ORT_DYLIB_PATH is ort's to resolve: beside the executable, then as is.)
        if path.is_absolute() && !path.exists() {
            return Err(format!("{} does not exist", path.display()));
        }
        let builder = ort::init_from(&path).map_err(|e| e.to_string())?;
        builder
            .with_name("skyweave-detector")
            .with_telemetry(false)
            .build()
            .map_err(|e| format!("{}: {e}", path.display()))
    })
    .as_ref()
    .map_err(|detail| ModelError::Runtime {
        detail: detail.clone(),
    })
}

/// An opened detector model.
pub struct Model {
    session: Session,
    path: PathBuf,
    input_name: String,
    /// Fixed batch size of the input, `None` when dynamic.
    pub batch: Option<usize>,
    pub input_w: u32,
    pub input_h: u32,
    pub meta: ModelMeta,
    /// Reused input buffer for runs whose batch is padded to a fixed size.
    padded: Vec<f32>,
}

impl Model {
    /// Opens the `model` of the `[detector]` settings `o` on its execution provider, with
    /// its `intra_threads` and `input_size` (0 = 832 for a dynamic height and width).
    pub fn open(o: &DetectorConfig) -> Result<Self, ModelError> {
        if !o.model.is_file() {
            return Err(ModelError::Missing {
                path: o.model.clone(),
            });
        }
        let env = environment()?;
        let load = |e: String| ModelError::Load {
            path: o.model.clone(),
            detail: e,
        };
        let mut b = Session::builder(env).map_err(|e| load(e.to_string()))?;
        if o.intra_threads > 0 {
            b = b
                .with_intra_threads(o.intra_threads)
                .map_err(|e| load(e.to_string()))?;
        }
        b = b
            .with_intra_op_spinning(o.intra_spinning)
            .map_err(|e| load(e.to_string()))?;
        b = with_provider(b, o.execution_provider)?;
        let session = b
            .commit_from_file(&o.model)
            .map_err(|e| load(e.to_string()))?;
        let unsupported = |d: String| ModelError::Unsupported {
            path: o.model.clone(),
            detail: d,
        };
        let input = session
            .inputs()
            .first()
            .ok_or_else(|| unsupported("it has no input".into()))?;
        if session.outputs().is_empty() {
            return Err(unsupported("it has no output".into()));
        }
        let shape: Vec<i64> = input
            .dtype()
            .tensor_shape()
            .map(|s| s.to_vec())
            .ok_or_else(|| unsupported(format!("input {:?} is not a tensor", input.name())))?;
        let [n, c, h, w] = shape[..] else {
            return Err(unsupported(format!(
                "input {:?} has shape {shape:?}, an image batch [N, 3, H, W] is needed",
                input.name()
            )));
        };
        if c != 3 {
            return Err(unsupported(format!(
                "input {:?} has {c} channels, 3 (RGB) are needed",
                input.name()
            )));
        }
        let side = if o.input_size > 0 { o.input_size } else { 832 };
        let dim = |v: i64, what: &str| -> Result<u32, ModelError> {
            if v > 0 {
                if o.input_size > 0 && v as u32 != o.input_size {
                    return Err(unsupported(format!(
                        "its input {what} is fixed at {v}, detector.input_size says {}",
                        o.input_size
                    )));
                }
                Ok(v as u32)
            } else {
                Ok(side)
            }
        };
        let (input_h, input_w) = (dim(h, "height")?, dim(w, "width")?);
        let meta_session = session.metadata().ok();
        let meta = ModelMeta::parse(|k| meta_session.as_ref().and_then(|m| m.custom(k)));
        drop(meta_session);
        Ok(Self {
            input_name: input.name().to_string(),
            batch: (n > 0).then_some(n as usize),
            input_w,
            input_h,
            meta,
            path: o.model.clone(),
            session,
            padded: Vec::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Runs `images` images (`data` is `images x 3 x H x W`) and hands the first output's shape
    /// and values to `f`. A model with a fixed batch larger than `images` gets the rest padded.
    pub fn run<R>(
        &mut self,
        data: &[f32],
        images: usize,
        f: impl FnOnce(&[usize], &[f32]) -> R,
    ) -> Result<R, ModelError> {
        let (h, w) = (self.input_h as usize, self.input_w as usize);
        let per = 3 * h * w;
        if data.len() != images * per {
            return Err(ModelError::Run(format!(
                "{} input values for {images} images of {per}",
                data.len()
            )));
        }
        let n = self.batch.unwrap_or(images);
        let input = if n > images {
            self.padded.clear();
            self.padded.extend_from_slice(data);
            self.padded.resize(n * per, crate::plan::PAD_VALUE);
            &self.padded[..]
        } else {
            data
        };
        let tensor = TensorRef::from_array_view(([n, 3, h, w], input))
            .map_err(|e| ModelError::Run(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(|e| ModelError::Run(e.to_string()))?;
        let (shape, values) = outputs[0]
            .try_extract_tensor::<f32>()
            .map_err(|e| ModelError::Run(format!("first output is not an f32 tensor: {e}")))?;
        let shape: Vec<usize> = shape.iter().map(|&d| d.max(0) as usize).collect();
        Ok(f(&shape, values))
    }
}

fn with_provider(
    b: ort::session::builder::SessionBuilder,
    ep: ExecutionProviderKind,
) -> Result<ort::session::builder::SessionBuilder, ModelError> {
    match ep {
        ExecutionProviderKind::Cpu => Ok(b),
        ExecutionProviderKind::Cuda => {
            #[cfg(feature = "cuda")]
            {
                b.with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])
                    .map_err(|e| ModelError::Provider {
                        ep: "cuda",
                        detail: format!(
                            "{e} (is libonnxruntime built with CUDA, and are CUDA 13 and cuDNN 9 installed?)"
                        ),
                    })
            }
            #[cfg(not(feature = "cuda"))]
            {
                let _ = b;
                Err(ModelError::Provider {
                    ep: "cuda",
                    detail: "this build has no CUDA support: rebuild with `cargo build --release -p detector --features cuda`, or set detector.execution_provider = \"cpu\"".into(),
                })
            }
        }
        ExecutionProviderKind::Tensorrt => {
            #[cfg(feature = "tensorrt")]
            {
                b.with_execution_providers([ort::ep::TensorRT::default().build().error_on_failure()])
                    .map_err(|e| ModelError::Provider {
                        ep: "tensorrt",
                        detail: format!(
                            "{e} (is libonnxruntime built with TensorRT, and is TensorRT installed?)"
                        ),
                    })
            }
            #[cfg(not(feature = "tensorrt"))]
            {
                let _ = b;
                Err(ModelError::Provider {
                    ep: "tensorrt",
                    detail: "this build has no TensorRT support: rebuild with `cargo build --release -p detector --features tensorrt`, or set detector.execution_provider = \"cpu\"".into(),
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_onnx_runtime_is_the_default() {
        if std::env::var_os("ORT_DYLIB_PATH").is_some_and(|v| !v.is_empty()) {
            assert_eq!(
                ort_dylib_path(),
                PathBuf::from(std::env::var_os("ORT_DYLIB_PATH").unwrap_or_default())
            );
            return;
        }
        let p = ort_dylib_path();
        assert!(
            p.ends_with("onnxruntime/lib/libonnxruntime.so"),
            "{}",
            p.display()
        );
    }
}
