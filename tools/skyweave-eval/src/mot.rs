//! CLEAR-MOT and identity metrics, following py-motmetrics (`MOTAccumulator.update`,
//! `compare_to_groundtruth` with IoU distance, `metrics.py`) step for step:
//!
//! Per frame (every frame that has ground truth or hypotheses, ascending):
//! 1. distances `1 - IoU`, pairs with distance above `max_dist` may not pair;
//! 2. objects matched to a hypothesis before keep it if that hypothesis is present and
//!    may pair (MATCH);
//! 3. the rest are assigned by minimum total distance (add_expensive_edges + linear sum
//!    assignment); an assignment that contradicts the object's previous hypothesis is a
//!    SWITCH (ASCEND when the hypothesis is new), one whose hypothesis last served another
//!    object is a TRANSFER (MIGRATE when the object was never matched);
//! 4. unassigned objects are MISSes, unassigned hypotheses FPs.
//!
//! Identity measures (IDF1, IDP, IDR) come from the global bipartite matching of object and
//! hypothesis ids that maximises the frames in which a pair may pair (equivalent to
//! py-motmetrics' min-cost assignment on its (no+nh)^2 fp/fn matrix).

use std::collections::{HashMap, HashSet};

use algorithms::assignment::linear_sum_assignment;
use algorithms::mot::MotFile;
use ipc_types::geometry::BoxPx;

/// Summed event counts of one or more sequences; metrics are derived from these, so the
/// sum over sequences gives py-motmetrics' "OVERALL" row.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MotCounts {
    pub frames: u64,
    pub matches: u64,
    pub switches: u64,
    pub transfers: u64,
    pub ascends: u64,
    pub migrates: u64,
    pub false_positives: u64,
    pub misses: u64,
    /// Object appearances over all frames (GT boxes).
    pub objects: u64,
    /// Hypothesis appearances over all frames.
    pub predictions: u64,
    pub unique_objects: u64,
    pub mostly_tracked: u64,
    pub partially_tracked: u64,
    pub mostly_lost: u64,
    pub fragmentations: u64,
    /// Sum of `1 - IoU` over matches and switches.
    pub total_distance: f64,
    pub idtp: u64,
    pub idfp: u64,
    pub idfn: u64,
}

/// The derived metrics (fractions, not percent, unless the name says so).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotMetrics {
    pub mota: f64,
    /// Mean `1 - IoU` of matched pairs (py-motmetrics' MOTP; lower is better).
    pub motp: f64,
    /// Mean IoU of matched pairs in percent (what MOTChallenge and the paper print as MOTP).
    pub motp_iou_percent: f64,
    pub motal: f64,
    pub idf1: f64,
    pub idp: f64,
    pub idr: f64,
    pub recall: f64,
    pub precision: f64,
}

fn div(a: f64, b: f64) -> f64 {
    if b == 0.0 {
        if a == 0.0 { 0.0 } else { f64::NAN }
    } else {
        a / b
    }
}

impl MotCounts {
    pub fn add(&mut self, o: &MotCounts) {
        self.frames += o.frames;
        self.matches += o.matches;
        self.switches += o.switches;
        self.transfers += o.transfers;
        self.ascends += o.ascends;
        self.migrates += o.migrates;
        self.false_positives += o.false_positives;
        self.misses += o.misses;
        self.objects += o.objects;
        self.predictions += o.predictions;
        self.unique_objects += o.unique_objects;
        self.mostly_tracked += o.mostly_tracked;
        self.partially_tracked += o.partially_tracked;
        self.mostly_lost += o.mostly_lost;
        self.fragmentations += o.fragmentations;
        self.total_distance += o.total_distance;
        self.idtp += o.idtp;
        self.idfp += o.idfp;
        self.idfn += o.idfn;
    }

    /// Matches plus switches.
    pub fn detections(&self) -> u64 {
        self.matches + self.switches
    }

    pub fn metrics(&self) -> MotMetrics {
        let n = self.objects as f64;
        let (fn_, fp, sw) = (
            self.misses as f64,
            self.false_positives as f64,
            self.switches as f64,
        );
        let det = self.detections() as f64;
        let motp = div(self.total_distance, det);
        MotMetrics {
            mota: 1.0 - div(fn_ + sw + fp, n),
            motp,
            motp_iou_percent: (1.0 - motp) * 100.0,
            motal: 1.0 - div(fn_ + fp + (sw + 1.0).log10(), n),
            idf1: div(
                2.0 * self.idtp as f64,
                (self.objects + self.predictions) as f64,
            ),
            idp: div(self.idtp as f64, (self.idtp + self.idfp) as f64),
            idr: div(self.idtp as f64, (self.idtp + self.idfn) as f64),
            recall: div(det, n),
            precision: div(det, det + fp),
        }
    }
}

/// Boxes of one frame: ids and boxes in file order.
#[derive(Debug, Default, Clone)]
pub struct FrameBoxes {
    pub ids: Vec<i64>,
    pub boxes: Vec<BoxPx>,
}

impl FrameBoxes {
    pub fn from_file(file: &MotFile) -> Vec<(u32, FrameBoxes)> {
        file.frames
            .iter()
            .map(|(&f, rows)| {
                (
                    f,
                    FrameBoxes {
                        ids: rows.iter().map(|r| r.id).collect(),
                        boxes: rows.iter().map(|r| r.bbox).collect(),
                    },
                )
            })
            .collect()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Match,
    Switch,
    Miss,
}

/// The accumulator of one sequence.
#[derive(Debug, Default)]
pub struct Accumulator {
    max_dist: f64,
    counts: MotCounts,
    /// object -> hypothesis it was last matched to (py-motmetrics' `m`)
    m: HashMap<i64, i64>,
    /// hypothesis -> object (py-motmetrics' `res_m`)
    res_m: HashMap<i64, i64>,
    last_match: HashSet<i64>,
    hyp_history: HashSet<i64>,
    /// per object, its events in frame order
    object_events: HashMap<i64, Vec<Kind>>,
    /// identity measures: frames per object / hypothesis, pair co-occurrences
    ocs: HashMap<i64, u64>,
    hcs: HashMap<i64, u64>,
    tps: HashMap<(i64, i64), u64>,
}

impl Accumulator {
    /// `min_iou`: smallest IoU at which a pair may match (py-motmetrics' `distth = 1 - min_iou`).
    pub fn new(min_iou: f64) -> Self {
        Self {
            max_dist: 1.0 - min_iou,
            ..Default::default()
        }
    }

    /// One frame.
    pub fn update(&mut self, gt: &FrameBoxes, hyp: &FrameBoxes) {
        let no = gt.ids.len();
        let nh = hyp.ids.len();
        let mut dist = vec![f64::NAN; no * nh];
        for i in 0..no {
            for j in 0..nh {
                let d = 1.0 - gt.boxes[i].iou(&hyp.boxes[j]) as f64;
                if d <= self.max_dist {
                    dist[i * nh + j] = d;
                }
            }
        }
        self.update_distances(&gt.ids, &hyp.ids, &dist);
    }

    /// One frame given its distances (row-major objects x hypotheses, NaN where a pair may
    /// not pair), for distances other than IoU (e.g. metres on the ground).
    pub fn update_distances(&mut self, gt_ids: &[i64], hyp_ids: &[i64], dist: &[f64]) {
        let (no, nh) = (gt_ids.len(), hyp_ids.len());
        debug_assert_eq!(dist.len(), no * nh);
        self.counts.frames += 1;
        // identity-measure counts (py-motmetrics counts RAW events)
        for &o in gt_ids {
            *self.ocs.entry(o).or_default() += 1;
        }
        for &h in hyp_ids {
            *self.hcs.entry(h).or_default() += 1;
        }
        for i in 0..no {
            for j in 0..nh {
                if dist[i * nh + j].is_finite() {
                    *self.tps.entry((gt_ids[i], hyp_ids[j])).or_default() += 1;
                }
            }
        }

        let mut o_done = vec![false; no];
        let mut h_done = vec![false; nh];
        let mut kinds: Vec<Option<Kind>> = vec![None; no];
        if no > 0 && nh > 0 {
            // 1. carry forward established pairs
            for i in 0..no {
                let o = gt_ids[i];
                let Some(&hprev) = self.m.get(&o) else {
                    continue;
                };
                let Some(j) = (0..nh).find(|&j| !h_done[j] && hyp_ids[j] == hprev) else {
                    continue;
                };
                let d = dist[i * nh + j];
                if d.is_finite() {
                    o_done[i] = true;
                    h_done[j] = true;
                    self.counts.matches += 1;
                    self.counts.total_distance += d;
                    kinds[i] = Some(Kind::Match);
                    self.last_match.insert(o);
                    self.hyp_history.insert(hyp_ids[j]);
                }
            }
            // 2. optimal assignment of the rest
            let mut masked = dist.to_vec();
            for i in 0..no {
                for j in 0..nh {
                    if o_done[i] || h_done[j] {
                        masked[i * nh + j] = f64::NAN;
                    }
                }
            }
            for (i, j) in assign_with_missing_edges(&masked, no, nh) {
                let d = masked[i * nh + j];
                let o = gt_ids[i];
                let h = hyp_ids[j];
                let is_switch = self.m.get(&o).is_some_and(|&prev| prev != h);
                if is_switch && !self.hyp_history.contains(&h) {
                    self.counts.ascends += 1;
                }
                let is_transfer = self.res_m.get(&h).is_some_and(|&prev| prev != o);
                if is_transfer {
                    if !self.last_match.contains(&o) {
                        self.counts.migrates += 1;
                    }
                    self.counts.transfers += 1;
                }
                self.hyp_history.insert(h);
                self.last_match.insert(o);
                if is_switch {
                    self.counts.switches += 1;
                    kinds[i] = Some(Kind::Switch);
                } else {
                    self.counts.matches += 1;
                    kinds[i] = Some(Kind::Match);
                }
                self.counts.total_distance += d;
                o_done[i] = true;
                h_done[j] = true;
                self.m.insert(o, h);
                self.res_m.insert(h, o);
            }
        }
        for (kind, &o) in kinds.iter().zip(gt_ids) {
            let k = kind.unwrap_or(Kind::Miss);
            if k == Kind::Miss {
                self.counts.misses += 1;
            }
            self.object_events.entry(o).or_default().push(k);
        }
        self.counts.false_positives += h_done.iter().filter(|d| !**d).count() as u64;
        self.counts.objects += no as u64;
        self.counts.predictions += nh as u64;
    }

    /// Closes the sequence: track ratios, fragmentations and identity measures.
    pub fn finish(mut self) -> MotCounts {
        let c = &mut self.counts;
        c.unique_objects = self.object_events.len() as u64;
        for events in self.object_events.values() {
            let tracked = events.iter().filter(|k| **k != Kind::Miss).count();
            let ratio = tracked as f64 / events.len() as f64;
            if ratio >= 0.8 {
                c.mostly_tracked += 1;
            } else if ratio >= 0.2 {
                c.partially_tracked += 1;
            } else {
                c.mostly_lost += 1;
            }
            // Within the span from the first to the last non-miss, count tracked -> missed.
            if let (Some(first), Some(last)) = (
                events.iter().position(|k| *k != Kind::Miss),
                events.iter().rposition(|k| *k != Kind::Miss),
            ) {
                c.fragmentations += events[first..=last]
                    .windows(2)
                    .filter(|w| w[0] != Kind::Miss && w[1] == Kind::Miss)
                    .count() as u64;
            }
        }
        // Identity measures.
        let mut oids: Vec<i64> = self.ocs.keys().copied().collect();
        let mut hids: Vec<i64> = self.hcs.keys().copied().collect();
        oids.sort_unstable();
        hids.sort_unstable();
        let oi: HashMap<i64, usize> = oids.iter().enumerate().map(|(k, &o)| (o, k)).collect();
        let hi: HashMap<i64, usize> = hids.iter().enumerate().map(|(k, &h)| (h, k)).collect();
        let (no, nh) = (oids.len(), hids.len());
        let mut w = vec![0.0f64; no * nh];
        for (&(o, h), &n) in &self.tps {
            w[oi[&o] * nh + hi[&h]] = -(n as f64);
        }
        let idtp: u64 = linear_sum_assignment(&w, no, nh)
            .unwrap_or_default()
            .into_iter()
            .map(|(r, k)| (-w[r * nh + k]) as u64)
            .sum();
        c.idtp = idtp;
        c.idfn = c.objects - idtp;
        c.idfp = c.predictions - idtp;
        self.counts
    }
}

/// py-motmetrics' `linear_sum_assignment` with missing (NaN) edges: they get a cost large
/// enough never to be preferred (`add_expensive_edges`), and pairs on them are dropped.
fn assign_with_missing_edges(cost: &[f64], rows: usize, cols: usize) -> Vec<(usize, usize)> {
    let valid: Vec<f64> = cost.iter().copied().filter(|c| c.is_finite()).collect();
    if valid.is_empty() {
        return Vec::new();
    }
    let c = valid.iter().fold(0.0f64, |m, v| m.max(v.abs())) + 1.0;
    let large = 2.0 * rows.min(cols) as f64 * c + 1.0;
    let filled: Vec<f64> = cost
        .iter()
        .map(|&v| if v.is_finite() { v } else { large })
        .collect();
    linear_sum_assignment(&filled, rows, cols)
        .unwrap_or_default()
        .into_iter()
        .filter(|&(i, j)| cost[i * cols + j].is_finite())
        .collect()
}

/// Evaluates one sequence: every frame present in either file, ascending.
pub fn evaluate(gt: &MotFile, hyp: &MotFile, min_iou: f64) -> MotCounts {
    let mut frames: Vec<u32> = gt.frames.keys().chain(hyp.frames.keys()).copied().collect();
    frames.sort_unstable();
    frames.dedup();
    let g: HashMap<u32, FrameBoxes> = FrameBoxes::from_file(gt).into_iter().collect();
    let h: HashMap<u32, FrameBoxes> = FrameBoxes::from_file(hyp).into_iter().collect();
    let empty = FrameBoxes::default();
    let mut acc = Accumulator::new(min_iou);
    for f in frames {
        acc.update(g.get(&f).unwrap_or(&empty), h.get(&f).unwrap_or(&empty));
    }
    acc.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fb(items: &[(i64, [f32; 4])]) -> FrameBoxes {
        FrameBoxes {
            ids: items.iter().map(|i| i.0).collect(),
            boxes: items
                .iter()
                .map(|i| BoxPx::from_ltwh(i.1[0], i.1[1], i.1[2], i.1[3]))
                .collect(),
        }
    }

    #[test]
    fn empty_frames_count_frames_only() {
        let mut acc = Accumulator::new(0.5);
        acc.update(&FrameBoxes::default(), &FrameBoxes::default());
        let c = acc.finish();
        assert_eq!(c.frames, 1);
        assert_eq!(c.objects, 0);
        let m = c.metrics();
        assert_eq!(m.mota, 1.0);
        assert_eq!(m.idf1, 0.0);
    }

    #[test]
    fn every_box_a_false_positive() {
        let mut acc = Accumulator::new(0.5);
        let g = fb(&[(1, [0.0, 0.0, 10.0, 10.0])]);
        let h = fb(&[(7, [100.0, 100.0, 10.0, 10.0]), (8, [200.0, 0.0, 5.0, 5.0])]);
        for _ in 0..3 {
            acc.update(&g, &h);
        }
        let c = acc.finish();
        assert_eq!((c.false_positives, c.misses, c.matches), (6, 3, 0));
        assert_eq!(c.mostly_lost, 1);
        assert_eq!(c.idtp, 0);
        assert!((c.metrics().mota - (1.0 - 9.0 / 3.0)).abs() < 1e-12);
    }

    #[test]
    fn a_track_that_appears_once() {
        let mut acc = Accumulator::new(0.5);
        acc.update(
            &fb(&[(1, [0.0, 0.0, 10.0, 10.0])]),
            &fb(&[(5, [1.0, 0.0, 10.0, 10.0])]),
        );
        acc.update(&fb(&[(1, [0.0, 0.0, 10.0, 10.0])]), &FrameBoxes::default());
        let c = acc.finish();
        assert_eq!((c.matches, c.misses, c.fragmentations), (1, 1, 0));
        assert_eq!(c.partially_tracked, 1);
        assert_eq!(c.idtp, 1);
        // IoU of the match = 90/110
        assert!((c.total_distance - (1.0 - 90.0 / 110.0)).abs() < 1e-6);
    }

    #[test]
    fn switch_and_fragmentation() {
        let mut acc = Accumulator::new(0.5);
        let g = fb(&[(1, [0.0, 0.0, 10.0, 10.0])]);
        acc.update(&g, &fb(&[(5, [0.0, 0.0, 10.0, 10.0])]));
        acc.update(&g, &FrameBoxes::default());
        acc.update(&g, &fb(&[(6, [0.0, 0.0, 10.0, 10.0])]));
        acc.update(&g, &fb(&[(6, [0.0, 0.0, 10.0, 10.0])]));
        let c = acc.finish();
        assert_eq!(
            (c.matches, c.switches, c.misses, c.fragmentations),
            (2, 1, 1, 1)
        );
        assert_eq!(c.ascends, 1);
        assert_eq!(c.idtp, 2);
    }
}
