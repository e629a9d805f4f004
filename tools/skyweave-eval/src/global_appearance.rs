//! Appearance for `skyweave-eval global` (`[global] appearance`): the bundled re-id model
//! (`[embedder] model`, `models/reid-small-64x32.onnx`) on crops of the rendered frames, as
//! the fabric computes them:
//! - [`CropEmbedder`] renders each drone's frame of the step (the simulator's renderer, the
//!   frame the detector sees) and embeds the crops of the given boxes in one batch per
//!   drone ([`embedder::Embedder`], the detector process's embedder);
//! - with the `boxes` and `detector` inputs those are the per-drone tracker's detections,
//!   and the `deepsort` preset's tracks carry the running mean
//!   ([`tracker::appearance::track_embeddings`], what the tracker service publishes);
//! - with the `truth` input (no per-drone tracker) they are the visible truth boxes, and
//!   [`TruthLooks`] keeps the same running mean per (drone, actor), the target's track id
//!   being the actor's.
//!
//! [`Replay`] hands a second pass the detector's boxes of the first, so that the rows with
//! appearance see the very detections of the rows without.

use std::collections::HashMap;

use embedder::{Embedder, EmbedderConfig, FrameRef, StepFrame};
use ipc_types::messages::EMBEDDING_DIM;
use ipc_types::{Detection, Origin, Target, TrackEmbedding, TrackEmbeddings, Tracks};
use sim::Simulator;
use tracker::Tracker;

use crate::localize::FrameDetector;

/// The re-id model on crops of freshly rendered frames.
pub struct CropEmbedder {
    embedder: Embedder,
    frame: Vec<u8>,
    /// Crops embedded and the time it took, for the report.
    pub crops: u64,
    pub embed_us: u64,
}

impl CropEmbedder {
    /// Opens the `[embedder]` model of `cfg` (path relative to the working directory) on the
    /// detector's ONNX Runtime.
    pub fn new(cfg: &EmbedderConfig) -> Result<Self, String> {
        let env = detector::model::environment().map_err(|e| e.to_string())?;
        let cfg = EmbedderConfig {
            max_crops_per_step: 4096,
            ..cfg.clone()
        };
        let embedder = Embedder::open(&cfg, env).map_err(|e| e.to_string())?;
        Ok(Self {
            embedder,
            frame: Vec::new(),
            crops: 0,
            embed_us: 0,
        })
    }

    /// Drone index `i`'s frame rendered now, and the embeddings of `dets` in it
    /// (`None`: too small a crop, or past the per-frame cap of the fabric's message).
    pub fn embed(
        &mut self,
        sim: &mut Simulator,
        i: usize,
        dets: &[Detection],
    ) -> Result<Vec<Option<[f32; EMBEDDING_DIM]>>, String> {
        if dets.is_empty() {
            return Ok(Vec::new());
        }
        let c = sim.camera(i);
        let stride = c.width as usize * 3;
        self.frame.resize(stride * c.height as usize, 0);
        sim.render_into(i, &mut self.frame, stride)
            .map_err(|e| format!("drone index {i}: render: {e}"))?;
        let frame = FrameRef {
            width: c.width,
            height: c.height,
            stride,
            pixels: &self.frame,
        };
        let step = [StepFrame {
            frame,
            detections: dets,
        }];
        let (mut out, rep) = self.embedder.embed_step(&step).map_err(|e| e.to_string())?;
        self.crops += rep.crops as u64;
        self.embed_us += rep.total_us;
        let mut e = out.pop().map(|f| f.embeddings).unwrap_or_default();
        e.resize(dets.len(), None);
        Ok(e)
    }
}

/// The `truth` input's per-drone tracks (one per actor a camera sees): the running mean of
/// each (drone, actor)'s crop embeddings, as a Deep SORT track keeps it.
#[derive(Debug, Default)]
pub struct TruthLooks {
    sums: HashMap<(u32, u64), [f32; EMBEDDING_DIM]>,
}

impl TruthLooks {
    /// Adds this step's embedding of track `track_id` of drone `drone`.
    pub fn add(&mut self, drone: u32, track_id: u64, e: &[f32; EMBEDDING_DIM]) {
        let s = self
            .sums
            .entry((drone, track_id))
            .or_insert([0.0; EMBEDDING_DIM]);
        for (a, b) in s.iter_mut().zip(e) {
            *a += b;
        }
    }

    /// The means of `track_ids` (of drone `origin.drone`) into `out`.
    pub fn write(&self, origin: Origin, track_ids: &[u64], out: &mut TrackEmbeddings) {
        *out = TrackEmbeddings {
            origin,
            ..Default::default()
        };
        for &id in track_ids {
            let Some(s) = self.sums.get(&(origin.drone, id)) else {
                continue;
            };
            if let Some(e) = TrackEmbedding::quantise(id, s)
                && !out.tracks.push(e)
            {
                out.left_out += 1;
            }
        }
    }
}

/// One per-drone tracker step with the detections' embeddings (used by `deepsort`, the
/// other presets as without), its reported tracks into `tracks.tracks` (as
/// [`Tracker::update_into`]).
pub fn track_step(
    tracker: &mut Tracker,
    dets: &[Detection],
    embs: &[Option<[f32; EMBEDDING_DIM]>],
    dt_s: f64,
    tracks: &mut Tracks,
) {
    let refs: Vec<Option<&[f32]>> = embs.iter().map(|e| e.as_ref().map(|v| &v[..])).collect();
    tracker.update_with_embeddings(dets, &refs, 1, dt_s);
    tracker.live_into(tracks);
}

/// The tracks' appearance after [`track_step`] as the tracker service publishes it (none
/// for a preset without appearance).
pub fn write_appearance(tracker: &Tracker, origin: Origin, out: &mut TrackEmbeddings) {
    *out = TrackEmbeddings {
        origin,
        ..Default::default()
    };
    if let Some(deep) = tracker.deep_sort() {
        tracker::appearance::track_embeddings(deep, out);
    }
}

/// The `truth` input's step of drone index `i`: each target's crop (its truth box) embedded
/// and added to its (drone, actor) mean.
pub fn truth_step(
    e: &mut CropEmbedder,
    sim: &mut Simulator,
    i: usize,
    targets: &[Target],
    looks: &mut TruthLooks,
) -> Result<(), String> {
    let dets: Vec<Detection> = targets
        .iter()
        .map(|t| Detection {
            bbox: t.bbox,
            score: 1.0,
            class_id: 0,
        })
        .collect();
    let drone = sim.drone_id(i);
    for (t, v) in targets.iter().zip(e.embed(sim, i, &dets)?) {
        if let Some(v) = v {
            looks.add(drone, t.track_id, &v);
        }
    }
    Ok(())
}

/// Records a detector's boxes per step ([`Replay::record`]) and hands them out again.
pub struct Replay<'a> {
    inner: Option<&'a mut dyn FrameDetector>,
    steps: Vec<Vec<Vec<Detection>>>,
    next: usize,
}

impl<'a> Replay<'a> {
    /// Passes `inner`'s boxes through and keeps them.
    pub fn record(inner: &'a mut dyn FrameDetector) -> Self {
        Self {
            inner: Some(inner),
            steps: Vec::new(),
            next: 0,
        }
    }

    /// The recorded boxes, from the first step on.
    pub fn replay(self) -> Replay<'static> {
        Replay {
            inner: None,
            steps: self.steps,
            next: 0,
        }
    }
}

impl FrameDetector for Replay<'_> {
    fn detect(&mut self, sim: &mut Simulator) -> Result<Vec<Vec<Detection>>, String> {
        match self.inner.as_deref_mut() {
            Some(d) => {
                let out = d.detect(sim)?;
                self.steps.push(out.clone());
                Ok(out)
            }
            None => {
                let out = self.steps.get(self.next).cloned();
                self.next += 1;
                out.ok_or_else(|| "replay: more steps than were recorded".to_string())
            }
        }
    }
}
