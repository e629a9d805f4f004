//! `skyweave-detector`: one process for every drone of the config. Gathers the newest frame of
//! each drone into a batch (full, or partial after `detector.batch_timeout_ms`), writes the
//! frames from shared memory into the model input, runs it, and publishes
//! `drone/{d}/detections` for each drone of the batch (see [`detector::service`]). With
//! `[embedder] enabled`, the crops of every detection of the step are cut from the batch's
//! frames (kept past the model run) and go to the re-id model on the embedder's own thread,
//! whose embeddings are published on `drone/{d}/embeddings` in frame order
//! ([`detector::serve::Embedding`], [`detector::embed`]).

use std::process::ExitCode;

use clap::Parser;
use detector::serve::{Embedding, publish_detections, take_frames};
use detector::{Detector, DetectorConfig};
use ipc_types::{monotonic_ns, topic};
use runtime::{Error, Event, Flow, ServiceArgs};

#[derive(Parser)]
#[command(
    name = "skyweave-detector",
    about = "skyweave batched detector: every drone's frames through one ONNX model"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| serve(&cli.service))
}

fn serve(args: &ServiceArgs) -> Result<(), Error> {
    let (cfg, mut rt) = runtime::start("detector", args)?;
    let settings = cfg
        .section::<DetectorConfig>()
        .map_err(Error::cannot_start)?;
    let mut det = Detector::open(&cfg, &settings, &mut rt.counters)
        .map_err(|e| Error::cannot_start(format!("{}: detector: {e}", args.config.display())))?;
    let frames = det.drones().map(|d| rt.frame_receiver(topic::frame(d)));
    let frames: Vec<_> = frames.collect::<Result<_, _>>()?;
    let senders = det.drones().map(|d| rt.sender(topic::detections(d)));
    let senders: Vec<_> = senders.collect::<Result<_, _>>()?;
    let mut emb = Embedding::open(&cfg, &args.config, &mut det, &mut rt)?;
    tracing::info!("detector: {det}");
    // Named by slot: input `i` is the frames of the batch's slot `i`.
    let inputs: Vec<_> = frames.iter().map(|f| f.listener()).enumerate().collect();
    rt.run(&inputs, Some(det.tick()), |event, rt| {
        if let Event::Input(i) = event {
            take_frames(i, &frames[i], &mut det, &mut rt.counters);
        }
        let mut step = Vec::new();
        for out in det.step(monotonic_ns(), |s| s.payload(), &mut rt.counters) {
            publish_detections(&out, &senders[out.slot], &mut rt.counters);
            if emb.is_some() {
                step.push((out.slot, out.detections.to_vec()));
            }
        }
        if let Some(e) = emb.as_mut() {
            e.step(&mut det, &step, &mut rt.counters);
        }
        Flow::Continue
    })?;
    Ok(())
}
