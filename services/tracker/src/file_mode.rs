//! File mode: a MOTChallenge detections file through a [`Tracker`] into a tracks file.
//!
//! The reference trackers' parameters are flags for every preset, so any published setting
//! can be reproduced: `--max-age`, `--min-hits`, `--iou-threshold` (sort.py's command line;
//! for Deep SORT `--min-hits` is `n_init` and `--iou-threshold` is `1 - max_iou_distance`),
//! and Deep SORT's `--max-cosine-distance` and `--nn-budget`. Deep SORT takes its
//! appearance from `--embeddings FILE` ([`EmbeddingsFile`]).

use std::collections::HashMap;
use std::io::{BufRead, Write};
use std::path::Path;

use std::path::PathBuf;

use algorithms::mot::{MotError, MotFile, write_tracks};

use crate::{Association, Preset, Tracker, TrackerConfig};

/// The options of file mode.
#[derive(Debug, Clone, clap::Args)]
pub struct FileArgs {
    /// File mode: MOTChallenge detections to track (det.txt).
    #[arg(long, value_name = "DET_TXT", requires = "out")]
    pub mot: Option<PathBuf>,
    /// File mode: where to write the tracks (MOTChallenge text).
    #[arg(long, value_name = "TRACKS_TXT", requires = "mot")]
    pub out: Option<PathBuf>,
    /// File mode: ignore detections scoring below this.
    #[arg(long, value_name = "X")]
    pub min_confidence: Option<f32>,
    /// File mode: seconds between frames (only scales reported velocities).
    #[arg(long, default_value_t = 1.0 / 30.0)]
    pub dt: f64,
    /// File mode: appearance embeddings of the detections (`frame,index,e1,..,eD` per line,
    /// `index` the detection's 0-based position among its frame's lines of the
    /// detections file). Used by `--preset deepsort`.
    #[arg(long, value_name = "FILE", requires = "mot")]
    pub embeddings: Option<PathBuf>,
    /// File mode: frames a track may go unmatched before it is deleted (any preset).
    #[arg(long, value_name = "N")]
    pub max_age: Option<u32>,
    /// File mode: matches before a track is reported (any preset; Deep SORT's n_init).
    #[arg(long, value_name = "N")]
    pub min_hits: Option<u32>,
    /// File mode: smallest IoU of a match (any preset; Deep SORT: 1 - max_iou_distance).
    #[arg(long, value_name = "X")]
    pub iou_threshold: Option<f64>,
    /// File mode, deepsort: largest cosine distance of an appearance match.
    #[arg(long, value_name = "X")]
    pub max_cosine_distance: Option<f64>,
    /// File mode, deepsort: embeddings kept per track (0: all).
    #[arg(long, value_name = "N")]
    pub nn_budget: Option<usize>,
}

impl FileArgs {
    /// `preset`'s parameters with the flags given applied; an error names a flag that does
    /// not fit the preset or a value out of range.
    pub fn config(&self, preset: Preset) -> Result<TrackerConfig, String> {
        let mut config = preset.config();
        if let Some(c) = self.min_confidence {
            config.min_confidence = c;
        }
        if let Some(a) = self.max_age {
            config.max_age = a;
        }
        if let Some(h) = self.min_hits {
            if preset == Preset::DeepSort && h == 0 {
                return Err("--min-hits must be at least 1 for deepsort (n_init)".into());
            }
            config.min_hits = h;
        }
        if let Some(t) = self.iou_threshold {
            if !(0.0..=1.0).contains(&t) {
                return Err(format!("--iou-threshold {t}: must be between 0 and 1"));
            }
            config.iou_threshold = t;
        }
        match &mut config.association {
            Association::DeepSort {
                max_cosine_distance,
                nn_budget,
            } => {
                if let Some(d) = self.max_cosine_distance {
                    if !(0.0..=2.0).contains(&d) {
                        return Err(format!(
                            "--max-cosine-distance {d}: must be between 0 and 2"
                        ));
                    }
                    *max_cosine_distance = d;
                }
                if let Some(b) = self.nn_budget {
                    *nn_budget = (b > 0).then_some(b);
                }
            }
            _ => {
                for (given, flag) in [
                    (self.max_cosine_distance.is_some(), "--max-cosine-distance"),
                    (self.nn_budget.is_some(), "--nn-budget"),
                    (self.embeddings.is_some(), "--embeddings"),
                ] {
                    if given {
                        return Err(format!(
                            "{flag} is for --preset deepsort (the preset is {})",
                            preset.name()
                        ));
                    }
                }
            }
        }
        Ok(config)
    }
}

/// Appearance embeddings of a detections file, by (frame, index within the frame).
#[derive(Debug, Default, Clone)]
pub struct EmbeddingsFile {
    by_det: HashMap<(u32, usize), Vec<f32>>,
    /// Floats per embedding (0 when empty).
    pub dim: usize,
}

/// Why an embeddings file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum EmbeddingsError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} line {line}: {reason}")]
    Line {
        path: String,
        line: usize,
        reason: String,
    },
}

impl EmbeddingsFile {
    /// Reads `frame,index,e1,..,eD` lines (blank lines skipped). Every line must parse and
    /// have the same D, and no (frame, index) may repeat: a broken file is refused with its
    /// line rather than tracked with part of its appearance missing.
    pub fn read(path: &Path) -> Result<Self, EmbeddingsError> {
        let p = path.display().to_string();
        let f = std::fs::File::open(path).map_err(|source| EmbeddingsError::Read {
            path: p.clone(),
            source,
        })?;
        let mut out = EmbeddingsFile::default();
        for (n, line) in std::io::BufReader::new(f).lines().enumerate() {
            let line = line.map_err(|source| EmbeddingsError::Read {
                path: p.clone(),
                source,
            })?;
            let bad = |reason: String| EmbeddingsError::Line {
                path: p.clone(),
                line: n + 1,
                reason,
            };
            if line.trim().is_empty() {
                continue;
            }
            let mut fields = line.split(',').map(str::trim);
            let frame: u32 = fields
                .next()
                .and_then(|x| x.parse().ok())
                .ok_or_else(|| bad("first field is not a frame number".into()))?;
            let index: usize = fields
                .next()
                .and_then(|x| x.parse().ok())
                .ok_or_else(|| bad("second field is not a detection index".into()))?;
            let v = fields
                .map(|x| x.parse::<f32>().ok().filter(|v| v.is_finite()))
                .collect::<Option<Vec<f32>>>()
                .ok_or_else(|| bad("an embedding value is not a finite number".into()))?;
            if v.is_empty() {
                return Err(bad("no embedding values".into()));
            }
            if out.dim == 0 {
                out.dim = v.len();
            } else if v.len() != out.dim {
                return Err(bad(format!(
                    "{} values, the file's first line has {}",
                    v.len(),
                    out.dim
                )));
            }
            if out.by_det.insert((frame, index), v).is_some() {
                return Err(bad(format!("frame {frame} index {index} given twice")));
            }
        }
        Ok(out)
    }

    /// The embeddings of frame `frame`'s `n` detections (None where the file has none).
    pub fn frame(&self, frame: u32, n: usize) -> Vec<Option<&[f32]>> {
        (0..n)
            .map(|i| self.by_det.get(&(frame, i)).map(Vec::as_slice))
            .collect()
    }

    pub fn len(&self) -> usize {
        self.by_det.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_det.is_empty()
    }
}

/// Runs file mode as `args` ask, with `preset` (default: reference SORT), and logs the run.
pub fn run(
    args: &FileArgs,
    det: &Path,
    out: &Path,
    preset: Option<Preset>,
) -> Result<FileRun, FileError> {
    let preset = preset.unwrap_or(Preset::Sort);
    let config = args.config(preset).map_err(FileError::Args)?;
    let embeddings = match &args.embeddings {
        Some(p) => Some(EmbeddingsFile::read(p)?),
        None => None,
    };
    if preset == Preset::DeepSort && embeddings.is_none() {
        tracing::warn!("--preset deepsort without --embeddings: motion and IoU only");
    }
    let run = track_mot_file_with(det, out, config, embeddings.as_ref(), args.dt)?;
    tracing::info!(
        det = %det.display(),
        out = %out.display(),
        preset = preset.name(),
        ?config,
        frames = run.frames,
        skipped_lines = run.skipped_lines,
        detections_without_embedding = run.without_embedding,
        "tracked"
    );
    Ok(run)
}

/// What a file run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileRun {
    pub frames: u64,
    /// Lines of the detections file that could not be read (skipped).
    pub skipped_lines: usize,
    /// Detections Deep SORT had no embedding for (0 for the other presets).
    pub without_embedding: u64,
}

/// Why a file run failed: the input (cannot start) or the output (failed while running).
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error(transparent)]
    Input(#[from] MotError),
    #[error(transparent)]
    Embeddings(#[from] EmbeddingsError),
    #[error("{0}")]
    Args(String),
    #[error("cannot write {path}: {source}")]
    Output {
        path: String,
        source: std::io::Error,
    },
}

/// Runs a tracker over every frame from 1 to the last (empty frames included, as the
/// reference) and writes its reported tracks.
pub fn track_file<W: Write>(
    file: &MotFile,
    tracker: &mut Tracker,
    dt_s: f64,
    out: &mut W,
) -> std::io::Result<u64> {
    track_file_with(file, None, tracker, dt_s, out).map(|(frames, _)| frames)
}

/// [`track_file`] with appearance embeddings (Deep SORT); returns the frames and the
/// detections that had no embedding.
pub fn track_file_with<W: Write>(
    file: &MotFile,
    embeddings: Option<&EmbeddingsFile>,
    tracker: &mut Tracker,
    dt_s: f64,
    out: &mut W,
) -> std::io::Result<(u64, u64)> {
    let mut frames = 0;
    let mut without = 0;
    for frame in 1..=file.last_frame() {
        let dets = file.detections(frame);
        let embs = embeddings
            .map(|e| e.frame(frame, dets.len()))
            .unwrap_or_default();
        let tracks = tracker.update_with_embeddings(&dets, &embs, 1, dt_s);
        write_tracks(out, frame, tracks)?;
        without += tracker.deep_stats().without_embedding as u64;
        frames += 1;
    }
    Ok((frames, without))
}

/// Tracks every frame of `det` with `config` (`dt_s` between frames) into `out`.
pub fn track_mot_file(
    det: &Path,
    out: &Path,
    config: TrackerConfig,
    dt_s: f64,
) -> Result<FileRun, FileError> {
    track_mot_file_with(det, out, config, None, dt_s)
}

/// [`track_mot_file`] with appearance embeddings.
pub fn track_mot_file_with(
    det: &Path,
    out: &Path,
    config: TrackerConfig,
    embeddings: Option<&EmbeddingsFile>,
    dt_s: f64,
) -> Result<FileRun, FileError> {
    let file = MotFile::read(det)?;
    let output = |source| FileError::Output {
        path: out.display().to_string(),
        source,
    };
    let mut tracker = Tracker::new(config);
    let mut w = std::io::BufWriter::new(std::fs::File::create(out).map_err(output)?);
    let (frames, without_embedding) =
        track_file_with(&file, embeddings, &mut tracker, dt_s, &mut w).map_err(output)?;
    w.flush().map_err(output)?;
    Ok(FileRun {
        frames,
        skipped_lines: file.bad_lines.len(),
        without_embedding,
    })
}
