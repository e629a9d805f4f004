//! The detector's process shell around its ports (`main.rs` opens them and runs the loop):
//! each drone's newest frame taken into the batch ([`take_frames`]), each drone's detections
//! published ([`publish_detections`]), and the embedder's end of the loop ([`Embedding`]:
//! a step's crops handed to its thread, the embeddings published in frame order, its
//! counters).

use std::path::Path;

use embedder::{EmbedderConfig, FrameEmbeddings, FrameRef, StepFrame, StepReport};
use ipc_types::messages::MAX_EMBEDDINGS;
use ipc_types::ports::{FrameReceiver, FrameSample, Sender};
use ipc_types::{DeploymentConfig, Detection, Detections, Embeddings, monotonic_ns, topic};
use runtime::{Counters, Error, ServiceRuntime};

use crate::embed::{EmbedThread, FrameMeta, Ready};
use crate::service::{Detector, Output};

/// Takes slot `i`'s newest frame into the batch (the sample stays in shared memory). When the
/// pending frame and the queued ones exceed the samples a receiver may hold (a frame_buffer
/// above 1), the pending one is given up (stale) and the receiver tried again.
pub fn take_frames(
    i: usize,
    rx: &FrameReceiver,
    det: &mut Detector<FrameSample>,
    c: &mut Counters,
) {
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

/// Publishes one drone's detections of a batch on its sender.
pub fn publish_detections(out: &Output<'_>, tx: &Sender<Detections>, c: &mut Counters) {
    let n = out.detections.len() as u64;
    match tx.publish(|m| out.fill(m)) {
        Ok(_) => c.add_to("detections_out", n),
        Err(e) => c.problem("detections_send_failed", e),
    }
}

/// The embedder's health counters: embeddings published, crops left out by the cap (or too
/// small), the last embedded step's crops, its time (crops and model) and its latency (handed
/// over -> published), steps embedded, and steps left out whole (the thread was busy).
pub const EMBED_COUNTERS: [&str; 7] = [
    "embeddings_out",
    "crops_left_out",
    "embed_crops",
    "embed_us",
    "embed_latency_us",
    "embed_steps",
    "embed_steps_left_out",
];

/// The embedder as the detector's loop runs it: its thread ([`EmbedThread`]) and each
/// drone's `embeddings` sender, in slot order.
pub struct Embedding {
    thread: EmbedThread,
    tx: Vec<Sender<Embeddings>>,
}

impl Embedding {
    /// With `[embedder] enabled` in `cfg` (loaded from `path`): starts the thread, has `det`
    /// keep each batch's frames for the crops, opens the senders and registers
    /// [`EMBED_COUNTERS`]. `None` when it is off.
    pub fn open(
        cfg: &DeploymentConfig,
        path: &Path,
        det: &mut Detector<FrameSample>,
        rt: &mut ServiceRuntime,
    ) -> Result<Option<Self>, Error> {
        let e = cfg
            .section::<EmbedderConfig>()
            .map_err(Error::cannot_start)?;
        if !e.enabled {
            return Ok(None);
        }
        let env = crate::model::environment()
            .map_err(|e| Error::cannot_start(format!("embedder: {e}")))?;
        let thread = EmbedThread::start(&e, env)
            .map_err(|e| Error::cannot_start(format!("{}: embedder: {e}", path.display())))?;
        det.keep_frames(true);
        rt.counters.register_all(&EMBED_COUNTERS);
        let tx = det.drones().map(|d| rt.sender(topic::embeddings(d)));
        let tx = tx.collect::<Result<Vec<_>, _>>()?;
        tracing::info!("embedder: {thread:?}, nice {}", e.nice);
        Ok(Some(Self { thread, tx }))
    }

    /// After a batch whose detections are out: cuts the crops of `step` (slot, detections)
    /// from the frames `det` kept, gives the frames back, and hands the crops to the thread.
    /// Then publishes whatever the thread is done with.
    pub fn step(
        &mut self,
        det: &mut Detector<FrameSample>,
        step: &[(usize, Vec<Detection>)],
        c: &mut Counters,
    ) {
        if !step.is_empty() {
            let mut meta = Vec::with_capacity(step.len());
            let mut frames = Vec::with_capacity(step.len());
            for (slot, dets) in step {
                let Some((h, s)) = det.kept_frame(*slot) else {
                    continue;
                };
                meta.push(FrameMeta {
                    slot: *slot,
                    origin: h.origin,
                    trace: h.trace,
                    detections: dets.len(),
                });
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
            let r = self.thread.submit(&frames, meta.clone(), monotonic_ns());
            if let Err(e) = r {
                c.problem("embed_failed", e);
                self.publish_left_out(&meta, c);
            }
        }
        det.release_frames();
        self.publish(c);
    }

    /// Publishes the steps the thread is done with, in the order they were handed over.
    pub fn publish(&mut self, c: &mut Counters) {
        for r in self.thread.ready() {
            match r {
                Ready::Embedded {
                    frames,
                    embeddings,
                    report,
                    handed_ns,
                } => {
                    c.add_to("embed_steps", 1);
                    c.set_to("embed_crops", report.crops as u64);
                    c.set_to("embed_us", report.total_us);
                    c.add_to("crops_left_out", report.left_out as u64);
                    for (f, e) in frames.iter().zip(&embeddings) {
                        self.send(f, e, &report, handed_ns, c);
                    }
                    c.set_to("embed_latency_us", (monotonic_ns() - handed_ns) / 1000);
                }
                Ready::LeftOut { frames } => {
                    c.add_to("embed_steps_left_out", 1);
                    self.publish_left_out(&frames, c);
                }
                Ready::Failed { frames, error } => {
                    c.problem("embed_failed", error);
                    self.publish_left_out(&frames, c);
                }
            }
        }
    }

    /// Every frame of a step without embeddings: each detection left out, so the tracker
    /// need not wait for them.
    fn publish_left_out(&self, frames: &[FrameMeta], c: &mut Counters) {
        for f in frames {
            let e = FrameEmbeddings {
                embeddings: vec![None; f.detections.min(MAX_EMBEDDINGS)],
                left_out: f.detections as u32,
            };
            self.send(f, &e, &StepReport::default(), monotonic_ns(), c);
        }
    }

    fn send(
        &self,
        f: &FrameMeta,
        e: &FrameEmbeddings,
        report: &StepReport,
        recv_ns: u64,
        c: &mut Counters,
    ) {
        let n = f.detections;
        let fill = |m: &mut Embeddings| {
            embedder::fill_embeddings(f.origin, f.trace, n, e, report, recv_ns, m)
        };
        match self.tx[f.slot].publish(fill) {
            Ok(_) => c.add_to(
                "embeddings_out",
                n.saturating_sub(e.left_out as usize) as u64,
            ),
            Err(err) => c.problem("embeddings_send_failed", err),
        }
    }
}
