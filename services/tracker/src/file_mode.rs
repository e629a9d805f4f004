//! File mode: a MOTChallenge detections file through a [`Tracker`] into a tracks file.

use std::io::Write;
use std::path::Path;

use std::path::PathBuf;

use algorithms::mot::{MotError, MotFile, write_tracks};

use crate::{Preset, Tracker, TrackerConfig};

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
}

/// Runs file mode as `args` ask, with `preset` (default: reference SORT), and logs the run.
pub fn run(
    args: &FileArgs,
    det: &Path,
    out: &Path,
    preset: Option<Preset>,
) -> Result<FileRun, FileError> {
    let preset = preset.unwrap_or(Preset::Sort);
    let mut config = preset.config();
    if let Some(c) = args.min_confidence {
        config.min_confidence = c;
    }
    let run = track_mot_file(det, out, config, args.dt)?;
    tracing::info!(
        det = %det.display(),
        out = %out.display(),
        preset = preset.name(),
        frames = run.frames,
        skipped_lines = run.skipped_lines,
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
}

/// Why a file run failed: the input (cannot start) or the output (failed while running).
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error(transparent)]
    Input(#[from] MotError),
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
    let mut frames = 0;
    for frame in 1..=file.last_frame() {
        let dets = file.detections(frame);
        let tracks = tracker.update(&dets, dt_s);
        write_tracks(out, frame, tracks)?;
        frames += 1;
    }
    Ok(frames)
}

/// Tracks every frame of `det` with `config` (`dt_s` between frames) into `out`.
pub fn track_mot_file(
    det: &Path,
    out: &Path,
    config: TrackerConfig,
    dt_s: f64,
) -> Result<FileRun, FileError> {
    let file = MotFile::read(det)?;
    let output = |source| FileError::Output {
        path: out.display().to_string(),
        source,
    };
    let mut tracker = Tracker::new(config);
    let mut w = std::io::BufWriter::new(std::fs::File::create(out).map_err(output)?);
    let frames = track_file(&file, &mut tracker, dt_s, &mut w).map_err(output)?;
    w.flush().map_err(output)?;
    Ok(FileRun {
        frames,
        skipped_lines: file.bad_lines.len(),
    })
}
