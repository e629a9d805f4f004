//! `skyweave-detector`: one process for every drone of the config. Gathers the newest frame of
//! each drone into a batch (full, or partial after `detector.batch_timeout_ms`), writes the
//! frames from shared memory into the model input, runs it, and publishes
//! `drone/{d}/detections` for each drone of the batch (see [`detector::service`]). With
//! `[embedder] enabled`, the batch's frames are kept past the model run and the crops of
//! every detection of the step go through the re-id model ([`embedder::Embedder`]) into
//! `drone/{d}/embeddings`, after the detections are out.

use std::process::ExitCode;

use clap::Parser;
use detector::{Detector, DetectorConfig};
use embedder::{Embedder, EmbedderConfig, FrameRef, StepFrame};
use ipc_types::ports::{FrameReceiver, FrameSample, Sender};
use ipc_types::{Detection, Embeddings, FrameHeader, monotonic_ns, topic};
use runtime::{Counters, Error, Event, Flow, ServiceArgs};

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
    let emb_cfg = cfg
        .section::<EmbedderConfig>()
        .map_err(Error::cannot_start)?;
    let mut emb = if emb_cfg.enabled {
        let env = detector::model::environment()
            .map_err(|e| Error::cannot_start(format!("embedder: {e}")))?;
        let e = Embedder::open(&emb_cfg, env).map_err(|e| {
            Error::cannot_start(format!("{}: embedder: {e}", args.config.display()))
        })?;
        det.keep_frames(true);
        rt.counters.register_all(&[
            "embeddings_out",
            "crops_left_out",
            "embed_crops",
            "embed_us",
        ]);
        let tx = det.drones().map(|d| rt.sender(topic::embeddings(d)));
        tracing::info!("embedder: {e:?}");
        Some((e, tx.collect::<Result<Vec<_>, _>>()?))
    } else {
        None
    };
    tracing::info!("detector: {det}");
    // Named by slot: input `i` is the frames of the batch's slot `i`.
    let inputs: Vec<_> = frames.iter().map(|f| f.listener()).enumerate().collect();
    rt.run(&inputs, Some(det.tick()), |event, rt| {
        if let Event::Input(i) = event {
            take_frames(i, &frames[i], &mut det, &mut rt.counters);
        }
        let mut step = Vec::new();
        for out in det.step(monotonic_ns(), |s| s.payload(), &mut rt.counters) {
            let n = out.detections.len() as u64;
            match senders[out.slot].publish(|m| out.fill(m)) {
                Ok(_) => rt.counters.add_to("detections_out", n),
                Err(e) => rt.counters.problem("detections_send_failed", e),
            }
            if emb.is_some() {
                step.push((out.slot, out.detections.to_vec()));
            }
        }
        if let Some((e, tx)) = emb.as_mut() {
            if !step.is_empty() {
                embed(e, tx, &det, &step, &mut rt.counters);
            }
            det.release_frames();
        }
        Flow::Continue
    })?;
    Ok(())
}

/// Crops every detection of the step from the frames the detector kept, through the re-id
/// model in one batch, and publishes each drone's embeddings (the step's cost with them).
fn embed(
    e: &mut Embedder,
    tx: &[Sender<Embeddings>],
    det: &Detector<FrameSample>,
    step: &[(usize, Vec<Detection>)],
    c: &mut Counters,
) {
    let recv_ns = monotonic_ns();
    let mut slots: Vec<(usize, FrameHeader)> = Vec::with_capacity(step.len());
    let mut frames = Vec::with_capacity(step.len());
    for (slot, dets) in step {
        let Some((h, s)) = det.kept_frame(*slot) else {
            continue;
        };
        slots.push((*slot, *h));
        frames.push(StepFrame {
            frame: FrameRef {
                width: h.width,
                height: h.height,
                stride: h.stride as usize,
                pixels: s.payload(),
            },
            detections: dets,
        });
    }
    let (out, report) = match e.embed_step(&frames) {
        Ok(r) => r,
        Err(err) => {
            c.problem("embed_failed", err);
            return;
        }
    };
    c.set_to("embed_us", report.total_us);
    c.set_to("embed_crops", report.crops as u64);
    c.add_to("crops_left_out", report.left_out as u64);
    for (((slot, h), f), emb) in slots.iter().zip(&frames).zip(&out) {
        let n = f.detections.len();
        let fill = |m: &mut Embeddings| {
            embedder::fill_embeddings(h.origin, h.trace, n, emb, &report, recv_ns, m)
        };
        match tx[*slot].publish(fill) {
            Ok(_) => c.add_to(
                "embeddings_out",
                n.saturating_sub(emb.left_out as usize) as u64,
            ),
            Err(err) => c.problem("embeddings_send_failed", err),
        }
    }
}

/// Takes slot `i`'s newest frame into the batch (the sample stays in shared memory). When the
/// pending frame and the queued ones exceed the samples a receiver may hold (a frame_buffer
/// above 1), the pending one is given up (stale) and the receiver tried again.
fn take_frames(i: usize, rx: &FrameReceiver, det: &mut Detector<FrameSample>, c: &mut Counters) {
    let Ok(latest) = rx.latest().or_else(|e| {
        c.problem("frames_receive_failed", &e);
        det.give_up(i, c);
        rx.latest()
    }) else {
        return;
    };
    let frame = latest.frame.map(|s| (*s.user_header(), s));
    let stale = latest.skipped_stale + latest.missed;
    det.offer(i, stale, &latest.invalid, frame, monotonic_ns(), c);
}
