//! `skyweave-detector`: one process for every drone of the config. Gathers the newest frame of
//! each drone into a batch (full, or partial after `detector.batch_timeout_ms`), writes the
//! frames from shared memory into the model input, runs it, and publishes
//! `drone/{d}/detections` for each drone of the batch.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use detector::batch::{Batcher, Ready};
use detector::{FrameView, Model, ModelOptions, Pipeline, PipelineOptions};
use ipc_types::ports::{FrameReceiver, FrameSample, Sender};
use ipc_types::runtime::{
    CounterId, Flow, ServiceRuntime, Wake, cannot_start, init_logging, load_config_or_exit,
};
use ipc_types::{Detection, Detections, FrameHeader, Stage, Topic, monotonic_ns};

#[derive(Parser)]
#[command(
    name = "skyweave-detector",
    about = "skyweave batched detector: every drone's frames through one ONNX model"
)]
struct Args {
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// Unit name (node name and health topic).
    #[arg(long, default_value = "detector")]
    name: String,
}

struct Ids {
    frames_in: CounterId,
    batches_full: CounterId,
    batches_partial: CounterId,
    frames_stale: CounterId,
    quadrants_empty: CounterId,
    infer_us: CounterId,
    preprocess_us: CounterId,
    detections_out: CounterId,
    drones_absent: CounterId,
}

/// A drone slot of the batch: its id, topics and expected frame size.
struct Slot {
    drone: u32,
    size: (u32, u32),
    frames: FrameReceiver,
    detections: Sender<Detections>,
}

fn main() {
    init_logging();
    let args = Args::parse();
    let cfg = load_config_or_exit(&args.config);
    let config = args.config.display().to_string();
    let d = &cfg.detector;
    let sizes: Vec<(u32, u32)> = cfg
        .drones
        .iter()
        .map(|dr| {
            let c = cfg.camera_of(dr);
            (c.width, c.height)
        })
        .collect();
    let model = Model::open(&ModelOptions::from_config(d))
        .unwrap_or_else(|e| cannot_start(format!("{config}: detector: {e}")));
    let mut pipeline = Pipeline::new(model, &sizes, PipelineOptions::from_config(d))
        .unwrap_or_else(|e| cannot_start(format!("{config}: detector: {e}")));
    if let Err(e) = run(&args, &cfg, &sizes, &mut pipeline) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(
    args: &Args,
    cfg: &ipc_types::DeploymentConfig,
    sizes: &[(u32, u32)],
    pipeline: &mut Pipeline,
) -> Result<()> {
    let mut rt = ServiceRuntime::new(&args.name, cfg)?;
    let slots: Vec<Slot> = cfg
        .drones
        .iter()
        .zip(sizes)
        .map(|(dr, &size)| {
            Ok(Slot {
                drone: dr.id,
                size,
                frames: rt.fabric().frame_receiver(dr.id)?,
                detections: rt.fabric().sender(Topic::Detections(dr.id))?,
            })
        })
        .collect::<Result<_>>()?;
    let c = &mut rt.counters;
    let ids = Ids {
        frames_in: c.register("frames_in"),
        batches_full: c.register("batches_full"),
        batches_partial: c.register("batches_partial"),
        frames_stale: c.register("frames_stale"),
        quadrants_empty: c.register("quadrants_empty"),
        infer_us: c.register("infer_us"),
        preprocess_us: c.register("preprocess_us"),
        detections_out: c.register("detections_out"),
        drones_absent: c.register("drones_absent"),
    };
    c.register("frames_invalid");
    let timeout_ms = cfg.detector.batch_timeout_ms;
    let mut batcher: Batcher<FrameSample> = Batcher::new(slots.len(), timeout_ms * 1_000_000);
    // The tick only checks the batch timeout: a fifth of it, 1 to 10 ms.
    let tick = Duration::from_millis((timeout_ms / 5).clamp(1, 10));
    let mut out: Vec<Vec<Detection>> = Vec::new();
    println!(
        "detector ready: {} drones, layout {:?}, input {}x{}, {} image(s)",
        slots.len(),
        pipeline.layout(),
        pipeline.model().input_w,
        pipeline.model().input_h,
        pipeline.plan().images
    );
    let listeners: Vec<_> = slots.iter().map(|s| s.frames.listener()).collect();
    rt.run(&listeners, Some(tick), |wake, rt| {
        if let Wake::Input(i) = wake {
            take_frames(i, &slots[i], &mut batcher, rt, &ids);
        }
        if let Some(ready) = batcher.ready(monotonic_ns()) {
            let batch = batcher.take();
            rt.counters.set(ids.drones_absent, batcher.absent() as u64);
            let id = if ready == Ready::Full {
                ids.batches_full
            } else {
                ids.batches_partial
            };
            rt.counters.inc(id);
            process(batch, &slots, pipeline, &mut out, rt, &ids);
        }
        Flow::Continue
    })?;
    Ok(())
}

/// Takes drone `i`'s newest frame into the batch (the sample stays in shared memory).
fn take_frames(
    i: usize,
    slot: &Slot,
    batcher: &mut Batcher<FrameSample>,
    rt: &mut ServiceRuntime,
    ids: &Ids,
) {
    let latest = match slot.frames.latest() {
        Ok(l) => l,
        Err(e) => {
            // The pending frame and the queued ones exceed the samples a receiver may hold
            // (a frame_buffer above 1): give the pending one up (stale) and try again.
            rt.counters.problem("frames_receive_failed", &e);
            if batcher.remove(i).is_some() {
                rt.counters.inc(ids.frames_stale);
            }
            match slot.frames.latest() {
                Ok(l) => l,
                Err(_) => return,
            }
        }
    };
    rt.counters
        .add(ids.frames_stale, latest.skipped_stale + latest.missed);
    for e in &latest.invalid {
        rt.counters
            .problem("frames_invalid", format!("drone {}: {e}", slot.drone));
    }
    let Some(sample) = latest.frame else { return };
    let h: &FrameHeader = sample.user_header();
    if (h.width, h.height) != slot.size || h.origin.drone != slot.drone {
        rt.counters.problem(
            "frames_invalid",
            format!(
                "drone {}: frame of drone {} at {}x{}, the config says {}x{}",
                slot.drone, h.origin.drone, h.width, h.height, slot.size.0, slot.size.1
            ),
        );
        return;
    }
    rt.counters.inc(ids.frames_in);
    if batcher.offer(i, sample, monotonic_ns()).is_some() {
        // Replaced before its batch went out: never inferred.
        rt.counters.inc(ids.frames_stale);
    }
}

/// Preprocesses the batch (then releases its samples), infers, publishes per drone.
fn process(
    batch: Vec<Option<detector::batch::Pending<FrameSample>>>,
    slots: &[Slot],
    pipeline: &mut Pipeline,
    out: &mut Vec<Vec<Detection>>,
    rt: &mut ServiceRuntime,
    ids: &Ids,
) {
    let t0 = monotonic_ns();
    let mut headers: Vec<Option<(FrameHeader, u64)>> = Vec::with_capacity(batch.len());
    for (i, p) in batch.iter().enumerate() {
        let written = match p {
            Some(p) => {
                let h = *p.item.user_header();
                let view = FrameView {
                    width: h.width,
                    height: h.height,
                    stride: h.stride as usize,
                    pixels: p.item.payload(),
                };
                match pipeline.write(i, Some(&view)) {
                    Ok(()) => Some((h, p.recv_ns)),
                    Err(e) => {
                        rt.counters
                            .problem("frames_invalid", format!("drone {}: {e}", slots[i].drone));
                        let _ = pipeline.write(i, None);
                        None
                    }
                }
            }
            None => {
                let _ = pipeline.write(i, None);
                None
            }
        };
        if written.is_none() {
            rt.counters.inc(ids.quadrants_empty);
        }
        headers.push(written);
    }
    // Every frame is in the tensor: give the samples back to their publishers.
    drop(batch);
    let t1 = monotonic_ns();
    rt.counters.set(ids.preprocess_us, (t1 - t0) / 1000);
    let present: Vec<bool> = headers.iter().map(Option::is_some).collect();
    if !present.iter().any(|&p| p) {
        return;
    }
    if let Err(e) = pipeline.infer(&present, out) {
        rt.counters.problem("infer_failed", e);
        return;
    }
    let done = monotonic_ns();
    rt.counters.set(ids.infer_us, (done - t1) / 1000);
    for ((slot, h), dets) in slots.iter().zip(&headers).zip(out.iter()) {
        let Some((h, recv_ns)) = h else { continue };
        let r = slot.detections.publish(|m| {
            m.origin = h.origin;
            m.trace = h.trace;
            m.trace.stamp(Stage::DetectorRecv, *recv_ns);
            m.trace.stamp(Stage::DetectorInferDone, done);
            for d in dets {
                m.detections.push(*d);
            }
            m.trace.stamp(Stage::DetectorSend, monotonic_ns());
        });
        match r {
            Ok(_) => rt.counters.add(ids.detections_out, dets.len() as u64),
            Err(e) => rt.counters.problem("detections_send_failed", e),
        }
    }
}
