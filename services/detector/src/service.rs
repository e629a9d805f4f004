//! The detector as the service runs it, free of IPC: each drone slot's newest frame checked
//! against the slot and held for its batch ([`Batcher`]), the batch written into the model
//! input, its frames given back, the model run, and each drone's `detections` message filled.
//! A frame is any `F` whose pixels a function can show (the service's shared-memory samples,
//! read in place; buffers in tests); the shell in `main.rs` only receives, publishes and
//! counts what this reports into [`Counters`].

use std::fmt;
use std::time::Duration;

use ipc_types::health::Counters;
use ipc_types::messages::FrameError;
use ipc_types::{DeploymentConfig, Detection, Detections, FrameHeader, Stage, monotonic_ns};

use crate::batch::{Batcher, Pending, Ready};
use crate::model::Model;
use crate::pipeline::{Pipeline, PipelineError};
use crate::preprocess::FrameView;
use crate::settings::DetectorConfig;

/// The detector's health counters, registered at start so that every heartbeat shows them
/// (at 0 until they count).
pub const COUNTERS: [&str; 10] = [
    "frames_in",
    "batches_full",
    "batches_partial",
    "frames_stale",
    "quadrants_empty",
    "infer_us",
    "preprocess_us",
    "detections_out",
    "drones_absent",
    "frames_invalid",
];

/// A drone slot of the batch: its drone and the frame size of its camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    pub drone: u32,
    /// Width, height.
    pub size: (u32, u32),
}

/// The slots of every drone of `cfg`, in config order.
pub fn slots(cfg: &DeploymentConfig) -> Vec<Slot> {
    cfg.drones
        .iter()
        .map(|d| {
            let c = cfg.camera_of(d);
            Slot {
                drone: d.id,
                size: (c.width, c.height),
            }
        })
        .collect()
}

/// A frame that does not belong on its slot: another drone's, or of another size than the
/// config gives the slot's camera. Counted as `frames_invalid`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "drone {slot}: frame of drone {drone} at {width}x{height}, the config says {}x{}",
    expected.0, expected.1
)]
pub struct UnexpectedFrame {
    pub slot: u32,
    pub drone: u32,
    pub width: u32,
    pub height: u32,
    pub expected: (u32, u32),
}

impl Slot {
    /// Whether a frame of header `h` belongs on this slot.
    pub fn check(&self, h: &FrameHeader) -> Result<(), UnexpectedFrame> {
        if (h.width, h.height) == self.size && h.origin.drone == self.drone {
            return Ok(());
        }
        Err(UnexpectedFrame {
            slot: self.drone,
            drone: h.origin.drone,
            width: h.width,
            height: h.height,
            expected: self.size,
        })
    }
}

/// Fills drone `h.origin.drone`'s `detections` message for the frame of header `h`, received
/// at `recv_ns` and inferred by `done_ns`; stamps the send time last.
pub fn fill_detections(
    h: &FrameHeader,
    recv_ns: u64,
    done_ns: u64,
    detections: &[Detection],
    m: &mut Detections,
) {
    m.origin = h.origin;
    m.trace = h.trace;
    m.trace.stamp(Stage::DetectorRecv, recv_ns);
    m.trace.stamp(Stage::DetectorInferDone, done_ns);
    for d in detections {
        m.detections.push(*d);
    }
    m.trace.stamp(Stage::DetectorSend, monotonic_ns());
}

/// The tick that checks the batch timeout: a fifth of it, 1 to 10 ms.
pub fn tick(batch_timeout_ms: u64) -> Duration {
    Duration::from_millis((batch_timeout_ms / 5).clamp(1, 10))
}

/// A frame waiting for its batch, with its header.
struct Held<F> {
    header: FrameHeader,
    frame: F,
}

/// One drone's detections of a batch, ready to be published.
#[derive(Debug, Clone, Copy)]
pub struct Output<'a> {
    /// The slot (index into [`Detector::slots`]).
    pub slot: usize,
    pub header: FrameHeader,
    pub recv_ns: u64,
    /// When the batch was taken, its preprocessing done, and its model runs done
    /// ([`BatchStamps`]).
    pub batch: BatchStamps,
    pub done_ns: u64,
    pub detections: &'a [Detection],
}

/// The stamps a batch gives each of its frames: [`Stage::DetectorBatch`] (taken, the
/// batching wait over), [`Stage::DetectorPreprocessed`] and [`Stage::DetectorModelDone`]
/// (preprocessed plus the model runs' own time).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BatchStamps {
    pub taken_ns: u64,
    pub preprocessed_ns: u64,
    pub model_done_ns: u64,
}

impl Output<'_> {
    /// Fills the drone's `detections` message (see [`fill_detections`]) with the batch's
    /// stamps.
    pub fn fill(&self, m: &mut Detections) {
        fill_detections(&self.header, self.recv_ns, self.done_ns, self.detections, m);
        m.trace.stamp(Stage::DetectorBatch, self.batch.taken_ns);
        m.trace
            .stamp(Stage::DetectorPreprocessed, self.batch.preprocessed_ns);
        m.trace
            .stamp(Stage::DetectorModelDone, self.batch.model_done_ns);
    }
}

/// Every drone's frames through one [`Pipeline`], a batch at a time.
pub struct Detector<F> {
    slots: Vec<Slot>,
    batcher: Batcher<Held<F>>,
    pipeline: Pipeline,
    /// Per slot of the last batch: the header and receive time of the frame written into the
    /// input, `None` where its place stayed empty.
    written: Vec<Option<(FrameHeader, u64)>>,
    present: Vec<bool>,
    out: Vec<Vec<Detection>>,
    batch: BatchStamps,
    done_ns: u64,
    tick: Duration,
    /// Whether the last batch's frames are kept past its model run (for the embedder, which
    /// crops the detections from the same samples), until [`Detector::release_frames`].
    keep_frames: bool,
    kept: Vec<Option<Held<F>>>,
}

/// What the detector runs: `4 drones, layout Yolov8 { classes: 1 }, input 832x832, 1 image(s)`.
impl<F> fmt::Display for Detector<F> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (p, m) = (&self.pipeline, self.pipeline.model());
        write!(
            f,
            "{} drones, layout {:?}, input {}x{}, {} image(s)",
            self.slots.len(),
            p.layout(),
            m.input_w,
            m.input_h,
            p.plan().images
        )
    }
}

impl<F> Detector<F> {
    /// The detector of deployment `cfg` with its `[detector]` section `d`: every drone's
    /// slot, the model opened and its pipeline planned (with its warm-up run); registers
    /// [`COUNTERS`] in `c`.
    pub fn open(
        cfg: &DeploymentConfig,
        d: &DetectorConfig,
        c: &mut Counters,
    ) -> Result<Self, PipelineError> {
        let model = Model::open(d)?;
        let slots = slots(cfg);
        let sizes: Vec<(u32, u32)> = slots.iter().map(|s| s.size).collect();
        let pipeline = Pipeline::new(model, &sizes, d)?;
        Ok(Self::new(pipeline, slots, d.batch_timeout_ms, c))
    }

    /// A detector of `slots` (the pipeline's frames, in order) whose batches go out when full
    /// or `batch_timeout_ms` after their first frame; registers [`COUNTERS`] in `c`.
    pub fn new(
        pipeline: Pipeline,
        slots: Vec<Slot>,
        batch_timeout_ms: u64,
        c: &mut Counters,
    ) -> Self {
        c.register_all(&COUNTERS);
        Self {
            batcher: Batcher::new(slots.len(), batch_timeout_ms * 1_000_000),
            slots,
            pipeline,
            written: Vec::new(),
            present: Vec::new(),
            out: Vec::new(),
            batch: BatchStamps::default(),
            done_ns: 0,
            tick: tick(batch_timeout_ms),
            keep_frames: false,
            kept: Vec::new(),
        }
    }

    /// Keeps each batch's frames (shared-memory samples) past its model run instead of giving
    /// them back once they are in the model input, so the embedder reads the detections'
    /// crops from the very frames they were found in; [`Detector::release_frames`] gives them
    /// back.
    pub fn keep_frames(&mut self, on: bool) {
        self.keep_frames = on;
    }

    /// Slot `slot`'s frame of the last batch, while kept ([`Detector::keep_frames`]).
    pub fn kept_frame(&self, slot: usize) -> Option<(&FrameHeader, &F)> {
        self.kept
            .get(slot)
            .and_then(Option::as_ref)
            .map(|h| (&h.header, &h.frame))
    }

    /// Gives the kept frames back to their publishers.
    pub fn release_frames(&mut self) {
        self.kept.clear();
    }

    pub fn slots(&self) -> &[Slot] {
        &self.slots
    }

    /// The drones of the slots, in slot order.
    pub fn drones(&self) -> impl Iterator<Item = u32> + '_ {
        self.slots.iter().map(|s| s.drone)
    }

    pub fn pipeline(&self) -> &Pipeline {
        &self.pipeline
    }

    /// The tick that checks the batch timeout ([`tick`]).
    pub fn tick(&self) -> Duration {
        self.tick
    }

    /// Gives up the frame `slot` holds (stale: never inferred), e.g. when its receiver cannot
    /// take more frames while it is held.
    pub fn give_up(&mut self, slot: usize, c: &mut Counters) {
        if self.batcher.remove(slot).is_some() {
            c.add_to("frames_stale", 1);
        }
    }

    /// What `slot`'s receiver found at `now_ns`: `stale` frames it skipped or missed, frames
    /// it refused as `invalid`, and the newest one (its header and the frame), which is held
    /// for the batch if it belongs on the slot ([`Slot::check`]).
    pub fn offer(
        &mut self,
        slot: usize,
        stale: u64,
        invalid: &[FrameError],
        frame: Option<(FrameHeader, F)>,
        now_ns: u64,
        c: &mut Counters,
    ) {
        let s = self.slots[slot];
        c.add_to("frames_stale", stale);
        for e in invalid {
            c.problem("frames_invalid", format!("drone {}: {e}", s.drone));
        }
        let Some((header, frame)) = frame else { return };
        if let Err(e) = s.check(&header) {
            c.problem("frames_invalid", e);
            return;
        }
        c.add_to("frames_in", 1);
        if self
            .batcher
            .offer(slot, Held { header, frame }, now_ns)
            .is_some()
        {
            // Replaced before its batch went out: never inferred.
            c.add_to("frames_stale", 1);
        }
    }

    /// If the batch is due at `now_ns`: writes its frames into the model input (their
    /// pixels as `pixels` shows them), drops the frames, runs the model, and returns each
    /// drone's detections. Nothing when no batch is due, none of its frames could be
    /// written, or the inference failed (counted as `infer_failed`).
    pub fn step<P>(
        &mut self,
        now_ns: u64,
        pixels: P,
        c: &mut Counters,
    ) -> impl Iterator<Item = Output<'_>> + use<'_, F, P>
    where
        P: Fn(&F) -> &[u8],
    {
        let ran = self.run_batch(now_ns, &pixels, c);
        let (done_ns, batch) = (self.done_ns, self.batch);
        self.written
            .iter()
            .zip(&self.out)
            .enumerate()
            .filter(move |_| ran)
            .filter_map(move |(slot, (w, dets))| {
                w.map(|(header, recv_ns)| Output {
                    slot,
                    header,
                    recv_ns,
                    batch,
                    done_ns,
                    detections: dets,
                })
            })
    }

    /// Takes the due batch through the pipeline; whether it has detections to publish.
    fn run_batch(&mut self, now_ns: u64, pixels: &impl Fn(&F) -> &[u8], c: &mut Counters) -> bool {
        let Some(ready) = self.batcher.ready(now_ns) else {
            return false;
        };
        let batch = self.batcher.take();
        c.set_to("drones_absent", self.batcher.absent() as u64);
        let kind = if ready == Ready::Full {
            "batches_full"
        } else {
            "batches_partial"
        };
        c.add_to(kind, 1);
        let t0 = monotonic_ns();
        self.preprocess(batch, pixels, c);
        let t1 = monotonic_ns();
        c.set_to("preprocess_us", (t1 - t0) / 1000);
        self.present.clear();
        self.present
            .extend(self.written.iter().map(Option::is_some));
        if !self.present.iter().any(|&p| p) {
            return false;
        }
        if let Err(e) = self.pipeline.infer(&self.present, &mut self.out) {
            c.problem("infer_failed", e);
            return false;
        }
        self.done_ns = monotonic_ns();
        self.batch = BatchStamps {
            taken_ns: t0,
            preprocessed_ns: t1,
            model_done_ns: (t1 + self.pipeline.model_ns()).min(self.done_ns),
        };
        c.set_to("infer_us", (self.done_ns - t1) / 1000);
        true
    }

    /// Writes every frame of `batch` into the model input (an empty place for a slot without
    /// one, or whose frame cannot be written), then drops the batch: the frames (shared-memory
    /// samples) go back to their publishers before the model runs.
    fn preprocess(
        &mut self,
        batch: Vec<Option<Pending<Held<F>>>>,
        pixels: &impl Fn(&F) -> &[u8],
        c: &mut Counters,
    ) {
        self.written.clear();
        for (i, p) in batch.iter().enumerate() {
            let written = match p {
                Some(p) => {
                    let h = p.item.header;
                    let view = FrameView {
                        width: h.width,
                        height: h.height,
                        stride: h.stride as usize,
                        pixels: pixels(&p.item.frame),
                    };
                    match self.pipeline.write(i, Some(&view)) {
                        Ok(()) => Some((h, p.recv_ns)),
                        Err(e) => {
                            let drone = self.slots[i].drone;
                            c.problem("frames_invalid", format!("drone {drone}: {e}"));
                            let _ = self.pipeline.write(i, None);
                            None
                        }
                    }
                }
                None => {
                    let _ = self.pipeline.write(i, None);
                    None
                }
            };
            if written.is_none() {
                c.add_to("quadrants_empty", 1);
            }
            self.written.push(written);
        }
        // Every frame is in the tensor: give the samples back to their publishers (or keep
        // them for the embedder until it has cut its crops).
        self.kept.clear();
        if self.keep_frames {
            self.kept
                .extend(batch.into_iter().map(|p| p.map(|p| p.item)));
        } else {
            drop(batch);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::BoxPx;

    fn header(drone: u32, width: u32, height: u32) -> FrameHeader {
        let mut h = FrameHeader::default();
        h.origin.drone = drone;
        h.origin.seq = 7;
        h.width = width;
        h.height = height;
        h
    }

    #[test]
    fn a_frame_of_another_drone_or_size_does_not_belong_on_the_slot() {
        let slot = Slot {
            drone: 2,
            size: (640, 360),
        };
        assert_eq!(slot.check(&header(2, 640, 360)), Ok(()));
        let e = slot.check(&header(3, 640, 360)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "drone 2: frame of drone 3 at 640x360, the config says 640x360"
        );
        let e = slot.check(&header(2, 320, 360)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "drone 2: frame of drone 2 at 320x360, the config says 640x360"
        );
    }

    #[test]
    fn detections_carry_the_frames_origin_and_the_detector_stamps() {
        let mut h = header(1, 64, 36);
        h.trace.stamp(Stage::Capture, 100);
        let dets = [Detection {
            bbox: BoxPx::new(1.0, 2.0, 3.0, 4.0),
            score: 0.9,
            class_id: 0,
        }];
        let mut m = Detections::default();
        let before = monotonic_ns();
        fill_detections(&h, 200, 300, &dets, &mut m);
        assert_eq!(m.origin, h.origin);
        assert_eq!(m.detections.as_slice(), &dets);
        assert_eq!(m.trace.get(Stage::Capture), Some(100));
        assert_eq!(m.trace.get(Stage::DetectorRecv), Some(200));
        assert_eq!(m.trace.get(Stage::DetectorInferDone), Some(300));
        assert!(
            m.trace
                .get(Stage::DetectorSend)
                .is_some_and(|t| t >= before)
        );
    }

    #[test]
    fn the_tick_is_a_fifth_of_the_timeout_within_1_to_10_ms() {
        assert_eq!(tick(2), Duration::from_millis(1));
        assert_eq!(tick(25), Duration::from_millis(5));
        assert_eq!(tick(500), Duration::from_millis(10));
    }
}
