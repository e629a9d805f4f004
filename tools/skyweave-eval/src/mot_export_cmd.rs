//! `skyweave-eval mot-export`: MOTChallenge sequences of a simulated deployment (see
//! [`sim::mot_export`]), with the detections a detector's output would be: the truth
//! corrupted by synthetic noise (`--detections noise`), or the config's `[detector]` run
//! over the rendered frames as the service runs it (`--detections detector`).

use std::path::PathBuf;

use anyhow::{Context, bail};
use sim::SimConfig;
use sim::mot_export::{DetectionNoise, export_mot, export_mot_detected};
use skyweave_eval::detector_boxes::DetectorBoxes;

/// Where `det.txt` comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DetectionSource {
    /// The config's `[detector]` on every rendered frame (slow: every frame is rendered).
    Detector,
    /// The labelled truth boxes corrupted like a detector's output (see `--noise`).
    Noise,
}

/// The synthetic detection noise of `--detections noise`.
#[derive(Debug, Clone, clap::Args)]
pub struct NoiseArgs {
    /// Noise preset: light (jitter 2 %, miss 3 %, 0.05 false positives per frame, no
    /// duplicates), default (jitter 5 %, miss 10 %, 0.2 false positives per frame, 2 %
    /// duplicates) or heavy (jitter 10 %, miss 25 %, 1 false positive per frame, 10 %
    /// duplicates).
    #[arg(long, value_name = "PRESET", value_parser = ["light", "default", "heavy"])]
    noise: Option<String>,
    /// Seed of the detection noise (combined with the sim seed; default 0).
    #[arg(long, value_name = "SEED")]
    noise_seed: Option<u64>,
    /// Override the preset's miss rate (0..1).
    #[arg(long, value_name = "P")]
    miss_rate: Option<f32>,
    /// Override the preset's jitter (fraction of the box size).
    #[arg(long, value_name = "X")]
    jitter: Option<f32>,
    /// Override the preset's mean false positives per frame.
    #[arg(long, value_name = "N")]
    fp_per_frame: Option<f32>,
}

impl NoiseArgs {
    /// Whether any noise option was given.
    fn given(&self) -> bool {
        self.noise.is_some()
            || self.noise_seed.is_some()
            || self.miss_rate.is_some()
            || self.jitter.is_some()
            || self.fp_per_frame.is_some()
    }

    /// The preset (default `default`) with the overrides applied.
    fn noise(&self) -> anyhow::Result<DetectionNoise> {
        let name = self.noise.as_deref().unwrap_or("default");
        let Some(mut n) = DetectionNoise::preset(name) else {
            bail!("--noise {name}: not one of light, default, heavy");
        };
        n.seed = self.noise_seed.unwrap_or(0);
        n.miss_rate = self.miss_rate.unwrap_or(n.miss_rate);
        n.jitter = self.jitter.unwrap_or(n.jitter);
        n.false_per_frame = self.fp_per_frame.unwrap_or(n.false_per_frame);
        Ok(n)
    }
}

#[derive(Debug, clap::Args)]
pub struct MotExportArgs {
    /// Deployment config: drones, cameras, scene and `[detector]`.
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// Simulated steps of 1 / fabric.rate_hz (frames per sequence).
    #[arg(long, default_value_t = 300)]
    steps: u64,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Override the config's `sim.seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// Where the detections come from.
    #[arg(long, value_enum, default_value = "detector")]
    detections: DetectionSource,
    #[command(flatten)]
    noise: NoiseArgs,
}

pub fn run(a: &MotExportArgs) -> anyhow::Result<()> {
    if a.detections == DetectionSource::Detector && a.noise.given() {
        bail!(
            "--noise, --noise-seed, --miss-rate, --jitter and --fp-per-frame need \
             --detections noise"
        );
    }
    let cfg = ipc_types::DeploymentConfig::load(&a.config)?;
    let mut world: SimConfig = cfg.section()?;
    if let Some(seed) = a.seed {
        world.seed = seed;
    }
    let out = &a.out;
    let context = || format!("exporting MOT sequences to {}", out.display());
    match a.detections {
        DetectionSource::Detector => {
            let d = cfg.section::<detector::DetectorConfig>()?;
            let mut det = DetectorBoxes::new(&cfg, &d)?;
            let summary =
                export_mot_detected(&cfg, &world, out, a.steps, |sim| det.detect_boxes(sim))
                    .with_context(context)?;
            println!(
                "{}: {} sequences of {} frames, {} truth boxes, {} detections ({})",
                out.display(),
                summary.sequences,
                summary.frames,
                summary.gt_boxes,
                summary.detections,
                d.model.display()
            );
        }
        DetectionSource::Noise => {
            let noise = a.noise.noise()?;
            let summary = export_mot(&cfg, &world, out, a.steps, &noise).with_context(context)?;
            println!("{}: {summary}", out.display());
        }
    }
    Ok(())
}
