//! `skyweave-ingest`: publishes every drone's frames (simulated, from an image folder, or live
//! video through GStreamer) and,
//! in simulation, the ground truth; applies guidance commands to the simulated drones.

mod serve;
mod wake;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ingest::{IngestConfig, SourceKind};
use ipc_types::DeploymentConfig;
use runtime::{Error, ServiceArgs, ServiceRuntime};
use sim::SimConfig;
use sim::dataset::{DatasetLayout, export_dataset};

#[derive(Parser)]
#[command(
    name = "skyweave-ingest",
    about = "skyweave frame source: simulator, image folder or live video"
)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Render a dataset into DIR instead of publishing (images, YOLO labels, COCO JSON).
    #[arg(long, value_name = "DIR")]
    export_dataset: Option<PathBuf>,
    /// Steps to export.
    #[arg(long, default_value_t = 300)]
    steps: u64,
    /// Keep every n-th step when exporting.
    #[arg(long, default_value_t = 10)]
    every: u64,
    /// The detector's images of an export: `mosaic` (the paper's 2x2 of four drones, into
    /// DIR/mosaic) or `grid` (the detector's grid layout for an 832 input, into DIR/grid).
    #[arg(long, value_enum, default_value_t = Layout::Mosaic)]
    layout: Layout,
    /// Override the config's `sim.seed`.
    #[arg(long)]
    seed: Option<u64>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Layout {
    Mosaic,
    Grid,
}

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let path = &args.service.config;
        let cfg = DeploymentConfig::load(path).map_err(Error::cannot_start)?;
        let mut world: SimConfig = cfg.section().map_err(Error::cannot_start)?;
        if let Some(seed) = args.seed {
            world.seed = seed;
        }
        if let Some(dir) = &args.export_dataset {
            let layout = match args.layout {
                Layout::Mosaic => DatasetLayout::Mosaic,
                Layout::Grid => DatasetLayout::Grid,
            };
            let summary = export_dataset(&cfg, &world, dir, args.steps, args.every, layout)
                .map_err(|e| {
                    Error::failed(format!("exporting the dataset to {}: {e}", dir.display()))
                })?;
            tracing::info!("wrote {summary:?} to {}", dir.display());
            return Ok(());
        }
        let settings: IngestConfig = cfg.section().map_err(Error::cannot_start)?;
        let mut rt = ServiceRuntime::join(&args.service.unit("ingest"), &cfg)?;
        match settings.source {
            SourceKind::Sim => serve::sim(path, &cfg, &world, &settings, &mut rt),
            SourceKind::Images => serve::images(path, &cfg, &settings, &mut rt),
            SourceKind::Video => serve::video(path, &cfg, &settings, &mut rt),
        }
    })
}
