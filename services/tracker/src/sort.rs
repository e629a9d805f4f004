//! The multi-object tracker: SORT exactly as the reference `sort.py` (Bewley et al. 2016),
//! the paper's longer-lived variant, and ByteTrack-style two-round association
//! (Zhang et al. 2022) on the same filter and bookkeeping.

use algorithms::assignment::linear_sum_assignment;
use algorithms::kalman::{BoxF64, BoxFilter, box_from_px, box_to_px};
use ipc_types::geometry::BoxPx;
use ipc_types::messages::{Detection, MAX_TRACKS, Track, TrackState, Tracks};

use crate::deepsort::{DeepSort, DeepSortConfig, StepStats};

/// How detections are associated with tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Association {
    /// One round: every detection against every track, IoU cost, optimal assignment, then
    /// matches under `iou_threshold` are dropped.
    Sort,
    /// ByteTrack: detections with `score >= high` against all tracks (at `iou_threshold`),
    /// then detections with `low <= score < high` against the tracks still unmatched (at
    /// `low_iou_threshold`). Only unmatched high detections start tracks; unmatched low ones
    /// are dropped as background.
    Byte {
        high: f32,
        low: f32,
        low_iou_threshold: f64,
    },
    /// Deep SORT ([`crate::deepsort`]): appearance cascade, then IoU. Its `n_init` is
    /// `min_hits`, its `max_iou_distance` is `1 - iou_threshold`.
    DeepSort {
        max_cosine_distance: f64,
        /// Embeddings kept per track (`None`: all).
        nn_budget: Option<usize>,
    },
}

/// Tracker parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// Frames a track may go unmatched before it is deleted (deleted when
    /// `time_since_update > max_age`).
    pub max_age: u32,
    /// Consecutive matches before a track is reported (except in the first `min_hits`
    /// frames of a run, as in the reference).
    pub min_hits: u32,
    /// Smallest IoU of a kept match.
    pub iou_threshold: f64,
    pub association: Association,
    /// Detections scoring below this are ignored before association (0 = keep all).
    pub min_confidence: f32,
    /// ByteTrack's track life instead of SORT's: a track once reported stays confirmed
    /// (found again after a miss, it is reported at once, not after `min_hits` matches
    /// more), and a track missed before it was ever reported is deleted at once.
    pub keep_confirmed: bool,
}

/// The named parameter sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// The reference SORT: max_age 1, min_hits 3, IoU 0.3.
    Sort,
    /// The paper's SORT settings: max_age 60, min_hits 7, IoU 0.3 (use with
    /// [`crate::follow::Follower`] for its re-acquisition).
    Paper,
    /// ByteTrack: association high >= 0.6, low >= 0.1, second round IoU 0.5, and its
    /// track life ([`TrackerConfig::keep_confirmed`]); max_age 30.
    Byte,
    /// Deep SORT: max_age 30, n_init 3, max IoU distance 0.7, max cosine distance 0.2,
    /// budget 100 (the paper's per-drone tracker; needs embeddings).
    DeepSort,
}

impl Preset {
    pub fn config(self) -> TrackerConfig {
        match self {
            Preset::Sort => TrackerConfig {
                max_age: 1,
                min_hits: 3,
                iou_threshold: 0.3,
                association: Association::Sort,
                min_confidence: 0.0,
                keep_confirmed: false,
            },
            Preset::Paper => TrackerConfig {
                max_age: 60,
                min_hits: 7,
                ..Preset::Sort.config()
            },
            Preset::Byte => TrackerConfig {
                max_age: 30,
                min_hits: 3,
                iou_threshold: 0.3,
                association: Association::Byte {
                    high: 0.6,
                    low: 0.1,
                    low_iou_threshold: 0.5,
                },
                min_confidence: 0.0,
                keep_confirmed: true,
            },
            Preset::DeepSort => {
                let d = DeepSortConfig::default();
                TrackerConfig {
                    max_age: d.max_age,
                    min_hits: d.n_init,
                    iou_threshold: 1.0 - d.max_iou_distance,
                    association: Association::DeepSort {
                        max_cosine_distance: d.max_cosine_distance,
                        nn_budget: d.nn_budget,
                    },
                    min_confidence: 0.0,
                    keep_confirmed: true,
                }
            }
        }
    }

    /// Every preset.
    pub const ALL: [Preset; 4] = [Preset::Sort, Preset::Paper, Preset::Byte, Preset::DeepSort];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Sort => "sort",
            Preset::Paper => "paper",
            Preset::Byte => "byte",
            Preset::DeepSort => "deepsort",
        }
    }
}

impl std::str::FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "sort" => Ok(Preset::Sort),
            "paper" => Ok(Preset::Paper),
            "byte" => Ok(Preset::Byte),
            "deepsort" => Ok(Preset::DeepSort),
            _ => Err(format!(
                "unknown preset {s:?} (sort, paper, byte, deepsort)"
            )),
        }
    }
}

/// One track's private state (the reference's `KalmanBoxTracker`).
#[derive(Debug, Clone)]
struct KalmanTrack {
    id: u64,
    filter: BoxFilter,
    time_since_update: u32,
    hits: u32,
    hit_streak: u32,
    age: u32,
    score: f32,
    class_id: u32,
    /// Reported at least once.
    confirmed: bool,
}

impl KalmanTrack {
    /// Predicts `steps` frames ahead (`steps >= 1`); the bookkeeping counts one update.
    fn predict(&mut self, steps: u32) -> BoxF64 {
        for _ in 0..steps.max(1) {
            self.filter.predict();
        }
        self.age = self.age.saturating_add(steps.max(1));
        if self.time_since_update > 0 {
            self.hit_streak = 0;
        }
        self.time_since_update += 1;
        self.filter.bbox()
    }

    fn update(&mut self, det: &Detection) {
        self.time_since_update = 0;
        self.hits += 1;
        self.hit_streak += 1;
        self.score = det.score;
        self.class_id = det.class_id;
        self.filter.update(&box_from_px(&det.bbox));
    }
}

/// Result of associating a set of detections with a set of predicted boxes, with the
/// reference's ordering: unmatched detections are first those never assigned (ascending),
/// then those whose assignment fell under the threshold (in match order).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct AssociationResult {
    /// `(detection, track)` index pairs, ascending by detection.
    pub matches: Vec<(usize, usize)>,
    pub unmatched_detections: Vec<usize>,
    pub unmatched_tracks: Vec<usize>,
}

/// SORT's `associate_detections_to_trackers`: IoU matrix (detections x tracks); if every
/// row and column has exactly one entry above the threshold, those pairs; otherwise the
/// optimal assignment maximising total IoU; then matches under `iou_threshold` are dropped.
pub fn associate(dets: &[BoxPx], trks: &[BoxPx], iou_threshold: f64) -> AssociationResult {
    let nd = dets.len();
    let nt = trks.len();
    if nt == 0 {
        return AssociationResult {
            matches: Vec::new(),
            unmatched_detections: (0..nd).collect(),
            unmatched_tracks: Vec::new(),
        };
    }
    let mut iou = vec![0.0f64; nd * nt];
    for (d, db) in dets.iter().enumerate() {
        for (t, tb) in trks.iter().enumerate() {
            iou[d * nt + t] = db.iou(tb) as f64;
        }
    }
    let matched: Vec<(usize, usize)> = if nd == 0 {
        Vec::new()
    } else {
        let mut row_sum = vec![0u32; nd];
        let mut col_sum = vec![0u32; nt];
        for d in 0..nd {
            for t in 0..nt {
                if iou[d * nt + t] > iou_threshold {
                    row_sum[d] += 1;
                    col_sum[t] += 1;
                }
            }
        }
        let one_to_one = row_sum.iter().max() == Some(&1) && col_sum.iter().max() == Some(&1);
        if one_to_one {
            let mut m = Vec::new();
            for d in 0..nd {
                for t in 0..nt {
                    if iou[d * nt + t] > iou_threshold {
                        m.push((d, t));
                    }
                }
            }
            m
        } else {
            let neg: Vec<f64> = iou.iter().map(|v| -v).collect();
            // Finite costs always have a complete assignment.
            linear_sum_assignment(&neg, nd, nt).unwrap_or_default()
        }
    };
    let mut det_matched = vec![false; nd];
    let mut trk_matched = vec![false; nt];
    for &(d, t) in &matched {
        det_matched[d] = true;
        trk_matched[t] = true;
    }
    let mut out = AssociationResult {
        matches: Vec::with_capacity(matched.len()),
        unmatched_detections: (0..nd).filter(|&d| !det_matched[d]).collect(),
        unmatched_tracks: (0..nt).filter(|&t| !trk_matched[t]).collect(),
    };
    for (d, t) in matched {
        if iou[d * nt + t] < iou_threshold {
            out.unmatched_detections.push(d);
            out.unmatched_tracks.push(t);
        } else {
            out.matches.push((d, t));
        }
    }
    out
}

/// A per-drone multi-object tracker. Call [`Tracker::update`] once per frame, also for
/// frames without detections.
#[derive(Debug, Clone)]
pub struct Tracker {
    config: TrackerConfig,
    tracks: Vec<KalmanTrack>,
    frame_count: u64,
    next_id: u64,
    reported: Vec<Track>,
    live: Vec<Track>,
    // scratch
    det_buf: Vec<Detection>,
    /// The Deep SORT engine when `config.association` is [`Association::DeepSort`].
    deep: Option<DeepSort>,
    deep_stats: StepStats,
}

impl Tracker {
    pub fn new(config: TrackerConfig) -> Self {
        Self {
            config,
            tracks: Vec::new(),
            frame_count: 0,
            next_id: 1,
            reported: Vec::new(),
            live: Vec::new(),
            det_buf: Vec::new(),
            deep: match config.association {
                Association::DeepSort {
                    max_cosine_distance,
                    nn_budget,
                } => Some(DeepSort::new(DeepSortConfig {
                    max_age: config.max_age,
                    n_init: config.min_hits,
                    max_iou_distance: 1.0 - config.iou_threshold,
                    max_cosine_distance,
                    nn_budget,
                })),
                _ => None,
            },
            deep_stats: StepStats::default(),
        }
    }

    /// The Deep SORT engine, when this is the `deepsort` preset.
    pub fn deep_sort(&self) -> Option<&DeepSort> {
        self.deep.as_ref()
    }

    /// What the last Deep SORT step did without embeddings (zero for the other presets).
    pub fn deep_stats(&self) -> StepStats {
        self.deep_stats
    }

    /// Like [`Tracker::update_steps`] with each detection's appearance embedding
    /// (`embeddings[i]` for `detections[i]`; shorter or empty: the rest without). Only the
    /// Deep SORT preset uses them; the others ignore them.
    ///
    /// Deep SORT reports what nwojke's `deep_sort_app.py` writes: confirmed tracks matched
    /// this frame or missed one frame (`time_since_update <= 1`), oldest first.
    pub fn update_with_embeddings(
        &mut self,
        detections: &[Detection],
        embeddings: &[Option<&[f32]>],
        steps: u32,
        dt_s: f64,
    ) -> &[Track] {
        let Some(deep) = self.deep.as_mut() else {
            return self.update_steps(detections, steps, dt_s);
        };
        let steps = steps.max(1);
        let dt_s = dt_s / steps as f64;
        self.frame_count += 1;
        let min_confidence = self.config.min_confidence;
        if min_confidence > 0.0 {
            let mut dets = Vec::with_capacity(detections.len());
            let mut embs = Vec::with_capacity(detections.len());
            for (i, d) in detections.iter().enumerate() {
                if d.score >= min_confidence {
                    dets.push(*d);
                    embs.push(embeddings.get(i).copied().flatten());
                }
            }
            self.deep_stats = deep.update(&dets, &embs, steps);
        } else {
            self.deep_stats = deep.update(detections, embeddings, steps);
        }
        self.reported.clear();
        self.live.clear();
        for t in deep.tracks() {
            let track = DeepSort::to_track(t, dt_s);
            if t.confirmed && t.time_since_update <= 1 {
                self.reported.push(track);
            }
            self.live.push(track);
        }
        &self.reported
    }

    pub fn from_preset(preset: Preset) -> Self {
        Self::new(preset.config())
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Frames processed so far.
    pub fn frame_count(&self) -> u64 {
        self.frame_count
    }

    /// One frame: predict every track, associate, update, start and delete tracks.
    /// Returns the tracks the reference reports this frame (matched this frame, and
    /// `hit_streak >= min_hits` or still within the first `min_hits` frames), in the
    /// reference's order (newest track first). `dt_s` is the time since the previous frame;
    /// the motion model steps one frame per call (as SORT's), `dt_s` only scales the
    /// reported velocities to pixels per second (0 when `dt_s <= 0`).
    ///
    /// Detections with a non-finite or empty box are ignored.
    pub fn update(&mut self, detections: &[Detection], dt_s: f64) -> &[Track] {
        self.update_steps(detections, 1, dt_s)
    }

    /// Like [`Tracker::update`] for a frame that comes `steps` frames after the previous
    /// update (`steps > 1` when the frames in between never reached the tracker, e.g. they
    /// were dropped as stale before detection). The motion model predicts `steps` frame
    /// steps (`x = F^k x`, `P` propagated k times with `Q` added each step: the exact
    /// discrete-time prediction of the reference's unit-step model), but the bookkeeping
    /// counts one update: a frame that was never observed is not a missed observation, so
    /// `time_since_update`, `hit_streak`, `min_hits` and `max_age` advance as for one frame.
    /// `age` advances by `steps` (it counts frames). `dt_s` is the time since the previous
    /// update; velocities are reported as per-frame motion over `dt_s / steps`.
    /// `steps == 0` is taken as 1.
    pub fn update_steps(&mut self, detections: &[Detection], steps: u32, dt_s: f64) -> &[Track] {
        if self.deep.is_some() {
            return self.update_with_embeddings(detections, &[], steps, dt_s);
        }
        let steps = steps.max(1);
        let dt_s = dt_s / steps as f64;
        self.frame_count += 1;
        let mut dets = std::mem::take(&mut self.det_buf);
        dets.clear();
        dets.extend(
            detections
                .iter()
                .filter(|d| d.bbox.is_valid() && d.score >= self.config.min_confidence),
        );

        // Predict; drop tracks whose prediction is not a number.
        let mut predicted: Vec<BoxPx> = Vec::with_capacity(self.tracks.len());
        let mut keep = Vec::with_capacity(self.tracks.len());
        for trk in &mut self.tracks {
            let b = trk.predict(steps);
            let ok = b.iter().all(|v| !v.is_nan());
            keep.push(ok);
            if ok {
                predicted.push(box_to_px(&b));
            }
        }
        if keep.iter().any(|k| !k) {
            let mut k = keep.iter();
            self.tracks.retain(|_| *k.next().unwrap_or(&true));
        }

        let new_dets: Vec<usize> = match self.config.association {
            Association::Sort => {
                let boxes: Vec<BoxPx> = dets.iter().map(|d| d.bbox).collect();
                let a = associate(&boxes, &predicted, self.config.iou_threshold);
                for &(d, t) in &a.matches {
                    self.tracks[t].update(&dets[d]);
                }
                a.unmatched_detections
            }
            // Handled by `update_with_embeddings` before this point.
            Association::DeepSort { .. } => Vec::new(),
            Association::Byte {
                high,
                low,
                low_iou_threshold,
            } => {
                let hi: Vec<usize> = (0..dets.len()).filter(|&i| dets[i].score >= high).collect();
                let lo: Vec<usize> = (0..dets.len())
                    .filter(|&i| dets[i].score >= low && dets[i].score < high)
                    .collect();
                let hi_boxes: Vec<BoxPx> = hi.iter().map(|&i| dets[i].bbox).collect();
                let first = associate(&hi_boxes, &predicted, self.config.iou_threshold);
                for &(d, t) in &first.matches {
                    self.tracks[t].update(&dets[hi[d]]);
                }
                let lo_boxes: Vec<BoxPx> = lo.iter().map(|&i| dets[i].bbox).collect();
                let rest: Vec<BoxPx> = first
                    .unmatched_tracks
                    .iter()
                    .map(|&t| predicted[t])
                    .collect();
                let second = associate(&lo_boxes, &rest, low_iou_threshold);
                for &(d, t) in &second.matches {
                    self.tracks[first.unmatched_tracks[t]].update(&dets[lo[d]]);
                }
                first.unmatched_detections.iter().map(|&d| hi[d]).collect()
            }
        };

        for d in new_dets {
            let det = &dets[d];
            self.tracks.push(KalmanTrack {
                id: self.next_id,
                filter: BoxFilter::new(&box_from_px(&det.bbox)),
                time_since_update: 0,
                hits: 0,
                hit_streak: 0,
                age: 0,
                score: det.score,
                class_id: det.class_id,
                confirmed: false,
            });
            self.next_id += 1;
        }

        // Report and delete, newest first like the reference.
        self.reported.clear();
        let min_hits = self.config.min_hits;
        let early = self.frame_count <= min_hits as u64;
        let keep = self.config.keep_confirmed;
        for i in (0..self.tracks.len()).rev() {
            let trk = &mut self.tracks[i];
            let streak = trk.hit_streak >= min_hits || early || (keep && trk.confirmed);
            if trk.time_since_update < 1 && streak {
                trk.confirmed = true;
                self.reported.push(to_track(trk, min_hits, keep, dt_s));
            }
            let never_reported = keep && !trk.confirmed && trk.time_since_update > 0;
            if trk.time_since_update > self.config.max_age || never_reported {
                self.tracks.remove(i);
            }
        }
        self.live.clear();
        self.live.extend(
            self.tracks
                .iter()
                .map(|t| to_track(t, min_hits, keep, dt_s)),
        );
        self.det_buf = dets;
        &self.reported
    }

    /// Like [`Tracker::update`], writing the reported tracks into a message (at most
    /// [`MAX_TRACKS`]; returns how many did not fit).
    pub fn update_into(&mut self, detections: &[Detection], dt_s: f64, out: &mut Tracks) -> usize {
        self.update(detections, dt_s);
        out.tracks.clear();
        let mut dropped = 0;
        for t in &self.reported {
            if !out.tracks.push(*t) {
                dropped += 1;
            }
        }
        debug_assert!(out.tracks.len() <= MAX_TRACKS);
        dropped
    }

    /// Writes every live track into a message as the tracker service publishes them:
    /// confirmed first, then tentative, then coasting, each oldest first, so that a full
    /// message keeps the most useful ones (at most [`MAX_TRACKS`]; returns how many did
    /// not fit).
    pub fn live_into(&self, out: &mut Tracks) -> usize {
        out.tracks.clear();
        let mut dropped = 0;
        for state in [
            TrackState::Confirmed,
            TrackState::Tentative,
            TrackState::Lost,
        ] {
            let of_state = self.live.iter();
            for t in of_state.filter(|t| TrackState::from_wire(t.state) == Some(state)) {
                if !out.tracks.push(*t) {
                    dropped += 1;
                }
            }
        }
        debug_assert!(out.tracks.len() <= MAX_TRACKS);
        dropped
    }

    /// The tracks reported by the last update.
    pub fn reported(&self) -> &[Track] {
        &self.reported
    }

    /// Every live track after the last update, oldest first: confirmed, tentative (fewer
    /// than `min_hits` consecutive matches) and coasting (`state` Lost,
    /// `frames_since_update > 0`) ones. This is what [`crate::Follower::update`] wants: a
    /// track that comes back after an occlusion is matched (`frames_since_update == 0`)
    /// at once, though SORT's rule reports it only after `min_hits` matches again.
    pub fn live(&self) -> &[Track] {
        &self.live
    }
}

fn to_track(trk: &KalmanTrack, min_hits: u32, keep_confirmed: bool, dt_s: f64) -> Track {
    let state = if trk.time_since_update > 0 {
        TrackState::Lost
    } else if trk.hit_streak >= min_hits || (keep_confirmed && trk.confirmed) {
        TrackState::Confirmed
    } else {
        TrackState::Tentative
    };
    let (vx, vy) = if dt_s > 0.0 {
        (
            (trk.filter.x[4] / dt_s) as f32,
            (trk.filter.x[5] / dt_s) as f32,
        )
    } else {
        (0.0, 0.0)
    };
    Track {
        id: trk.id,
        bbox: box_to_px(&trk.filter.bbox()),
        vx,
        vy,
        score: trk.score,
        state: state as u32,
        age: trk.age,
        hits: trk.hits,
        frames_since_update: trk.time_since_update,
        class_id: trk.class_id,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f32, score: f32) -> Detection {
        Detection {
            bbox: BoxPx::new(x, 10.0, x + 40.0, 110.0),
            score,
            class_id: 0,
        }
    }

    #[test]
    fn reference_reporting_rule_and_deletion() {
        let mut t = Tracker::from_preset(Preset::Sort);
        // Frames 1..=3: reported while frame_count <= min_hits even with hit_streak < 3.
        assert_eq!(t.update(&[det(0.0, 0.9)], 1.0).len(), 1);
        assert_eq!(t.update(&[det(1.0, 0.9)], 1.0).len(), 1);
        assert_eq!(t.update(&[det(2.0, 0.9)], 1.0).len(), 1);
        // A new track at frame 4 is not reported until it has 3 hits.
        let r = t.update(&[det(3.0, 0.9), det(300.0, 0.9)], 1.0);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].id, 1);
        assert_eq!(
            TrackState::from_wire(r[0].state),
            Some(TrackState::Confirmed)
        );
        // Missing one frame: not reported, kept (max_age 1); two frames: deleted.
        assert!(t.update(&[], 1.0).is_empty());
        assert_eq!(t.live().len(), 2);
        assert!(t.update(&[], 1.0).is_empty());
        assert!(t.live().is_empty());
        // Ids keep counting.
        t.update(&[det(0.0, 0.9)], 1.0);
        assert_eq!(t.live()[0].id, 3);
    }

    #[test]
    fn byte_low_scores_extend_tracks_but_never_start_them() {
        let mut t = Tracker::from_preset(Preset::Byte);
        // A low-score detection alone starts nothing.
        t.update(&[det(0.0, 0.3)], 1.0);
        assert!(t.live().is_empty());
        for k in 0..4 {
            t.update(&[det(k as f32, 0.9)], 1.0);
        }
        assert_eq!(t.live().len(), 1);
        // The detector's score drops (occlusion): the low round keeps the track matched.
        for k in 4..8 {
            let r = t.update(&[det(k as f32, 0.3)], 1.0);
            assert_eq!(r.len(), 1, "frame {k}");
            assert_eq!(r[0].frames_since_update, 0);
        }
        // Below the low threshold the detection is ignored.
        assert!(t.update(&[det(8.0, 0.05)], 1.0).is_empty());
        assert_eq!(t.live().len(), 1);
        assert_eq!(t.live()[0].frames_since_update, 1);
    }

    #[test]
    fn byte_life_keeps_a_found_again_track_confirmed_and_drops_a_missed_new_one() {
        let run = |preset: Preset| {
            let mut t = Tracker::from_preset(preset);
            // Five frames of one person, so that the first-frames rule is over.
            for k in 0..5 {
                t.update(&[det(k as f32, 0.9)], 1.0);
            }
            // A new track at frame 6, both missed at frame 7, both found at frame 8.
            t.update(&[det(5.0, 0.9), det(300.0, 0.9)], 1.0);
            t.update(&[], 1.0);
            let found = t.update(&[det(7.0, 0.9), det(300.0, 0.9)], 1.0).to_vec();
            (found, t.live().to_vec())
        };
        // SORT: the found-again track waits for a new streak of min_hits; the new one
        // coasts, is matched again and starts its streak over.
        let (found, live) = run(Preset::Sort);
        assert!(found.is_empty());
        assert_eq!(live.len(), 2);
        // ByteTrack: reported at once, still confirmed; the new one was deleted at its
        // miss, so the second box starts a third track.
        let (found, live) = run(Preset::Byte);
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].id, 1);
        assert_eq!(
            TrackState::from_wire(found[0].state),
            Some(TrackState::Confirmed)
        );
        let ids: Vec<u64> = live.iter().map(|t| t.id).collect();
        assert_eq!(ids, vec![1, 3]);
    }

    #[test]
    fn sort_preset_would_start_tracks_from_low_scores() {
        let mut t = Tracker::from_preset(Preset::Sort);
        t.update(&[det(0.0, 0.3)], 1.0);
        assert_eq!(t.live().len(), 1);
    }

    #[test]
    fn velocities_are_pixels_per_second() {
        let mut t = Tracker::from_preset(Preset::Sort);
        for k in 0..30 {
            t.update(&[det(3.0 * k as f32, 0.9)], 0.1);
        }
        let v = t.live()[0].vx;
        assert!((v - 30.0).abs() < 1.0, "{v}");
    }

    #[test]
    fn update_into_fills_the_message() {
        let mut t = Tracker::from_preset(Preset::Sort);
        let mut msg = Tracks::default();
        let dropped = t.update_into(&[det(0.0, 0.9), det(100.0, 0.9)], 1.0, &mut msg);
        assert_eq!(dropped, 0);
        assert_eq!(msg.tracks.len(), 2);
    }

    #[test]
    fn invalid_boxes_are_ignored() {
        let mut t = Tracker::from_preset(Preset::Sort);
        let mut bad = det(0.0, 0.9);
        bad.bbox.x2 = f32::NAN;
        t.update(&[bad], 1.0);
        assert!(t.live().is_empty());
    }
}
