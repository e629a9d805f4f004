//! `skyweave-tracker`: the per-drone tracker. Today: file mode over MOTChallenge text.
//! The `--drone D` service mode (iceoryx2) is another branch of [`Mode`], added by the
//! service shell.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use tracker::mot::{MotFile, track_file};
use tracker::{Preset, Tracker};

#[derive(Debug, Parser)]
#[command(name = "skyweave-tracker", about = "skyweave per-drone tracker")]
struct Cli {
    /// File mode: MOTChallenge detections to track (det.txt).
    #[arg(long, value_name = "DET_TXT", requires = "out")]
    mot: Option<PathBuf>,
    /// File mode: where to write the tracks (MOTChallenge text).
    #[arg(long, value_name = "TRACKS_TXT", requires = "mot")]
    out: Option<PathBuf>,
    /// Parameter set: sort (reference SORT), paper (max_age 60, min_hits 7), byte.
    #[arg(long, default_value = "sort")]
    preset: Preset,
    /// Ignore detections scoring below this.
    #[arg(long, value_name = "X")]
    min_confidence: Option<f32>,
    /// Seconds between frames (only scales reported velocities).
    #[arg(long, default_value_t = 1.0 / 30.0)]
    dt: f64,
}

/// What the process was asked to do.
enum Mode {
    File { det: PathBuf, out: PathBuf },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let mode = match (&cli.mot, &cli.out) {
        (Some(det), Some(out)) => Mode::File {
            det: det.clone(),
            out: out.clone(),
        },
        _ => {
            eprintln!("skyweave-tracker: nothing to do: give --mot DET_TXT --out TRACKS_TXT");
            return ExitCode::from(2);
        }
    };
    let result = match mode {
        Mode::File { det, out } => run_file(&cli, &det, &out),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("skyweave-tracker: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run_file(cli: &Cli, det: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    let file = MotFile::read(det)?;
    let mut config = cli.preset.config();
    if let Some(c) = cli.min_confidence {
        config.min_confidence = c;
    }
    let mut tracker = Tracker::new(config);
    let f =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let frames = track_file(&file, &mut tracker, cli.dt, &mut w)
        .with_context(|| format!("cannot write {}", out.display()))?;
    w.flush()
        .with_context(|| format!("cannot write {}", out.display()))?;
    tracing::info!(
        det = %det.display(),
        out = %out.display(),
        preset = cli.preset.name(),
        frames,
        skipped_lines = file.bad_lines.len(),
        "tracked"
    );
    Ok(())
}
