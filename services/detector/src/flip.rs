//! Horizontal-flip test-time augmentation: the model also sees the input mirrored, and the
//! boxes of both views are fused. On people a few pixels wide the two views' boxes err
//! differently, so their score-weighted mean is the more accurate box (models/README.md has
//! the measured gain); a person one view misses keeps half its score.

use ipc_types::BoxPx;

use crate::decode::Candidate;

/// Writes `src` (whole `w`-wide rows, e.g. NCHW planes) into `dst` with every row reversed.
pub fn mirror_rows(src: &[f32], dst: &mut [f32], w: usize) {
    debug_assert_eq!(src.len(), dst.len());
    if w == 0 {
        return;
    }
    for (s, d) in src.chunks_exact(w).zip(dst.chunks_exact_mut(w)) {
        for (o, v) in d.iter_mut().zip(s.iter().rev()) {
            *o = *v;
        }
    }
}

/// A box found in the input mirrored about `x = w / 2`, put back into the input's frame.
pub fn unmirror(b: &BoxPx, w: f32) -> BoxPx {
    BoxPx::new(w - b.x2, b.y1, w - b.x1, b.y2)
}

/// Lowest score the single views are decoded at, so that fusing them and keeping fused
/// scores `>= conf` gives what fusing the views undecimated would: a fused score is the
/// mean of the two views' scores, so it reaches `conf` only if the weaker one is at least
/// `2 conf - 1`. Never below 0.05, which keeps NMS small at low thresholds (a fused score
/// there may then come out up to 0.025 low).
pub fn view_threshold(conf: f32) -> f32 {
    (2.0 * conf - 1.0).max(0.05).min(conf)
}

/// Fuses the two views' candidates; its scratch buffers survive between calls, so a batch
/// allocates nothing once they have grown.
#[derive(Debug, Default)]
pub struct Fuser {
    all: Vec<(Candidate, bool)>,
    used: Vec<bool>,
}

impl Fuser {
    /// Fuses the candidates of the plain view `a` and the un-mirrored view `b` (each after
    /// its own NMS): greedily from the best-scored box, a box takes every unused box of its
    /// class that overlaps it by more than `iou` out of play and is averaged, weighted by
    /// score, with the best of those from the other view; the fused score is the mean of
    /// the two (half the box's own when the other view has none). Keeps fused boxes
    /// scoring at least `conf`, best first, in `out`.
    pub fn fuse(
        &mut self,
        a: &[Candidate],
        b: &[Candidate],
        iou: f32,
        conf: f32,
        out: &mut Vec<Candidate>,
    ) {
        out.clear();
        let all = &mut self.all;
        all.clear();
        all.extend(a.iter().map(|c| (*c, false)));
        all.extend(b.iter().map(|c| (*c, true)));
        all.sort_by(|x, y| y.0.score.total_cmp(&x.0.score));
        let used = &mut self.used;
        used.clear();
        used.resize(all.len(), false);
        for i in 0..all.len() {
            if used[i] {
                continue;
            }
            used[i] = true;
            let (c, view) = all[i];
            let mut partner: Option<Candidate> = None;
            for j in i + 1..all.len() {
                let (o, o_view) = all[j];
                if used[j] || o.class_id != c.class_id || c.bbox.iou(&o.bbox) <= iou {
                    continue;
                }
                used[j] = true;
                if o_view != view && partner.is_none() {
                    partner = Some(o);
                }
            }
            let fused = match partner {
                None => Candidate {
                    score: 0.5 * c.score,
                    ..c
                },
                Some(p) => {
                    let (wc, wp) = (c.score, p.score);
                    let t = wc + wp;
                    let avg = |u: f32, v: f32| (u * wc + v * wp) / t;
                    Candidate {
                        bbox: BoxPx::new(
                            avg(c.bbox.x1, p.bbox.x1),
                            avg(c.bbox.y1, p.bbox.y1),
                            avg(c.bbox.x2, p.bbox.x2),
                            avg(c.bbox.y2, p.bbox.y2),
                        ),
                        score: 0.5 * t,
                        class_id: c.class_id,
                    }
                }
            };
            if fused.score >= conf {
                out.push(fused);
            }
        }
        out.sort_by(|x, y| y.score.total_cmp(&x.score));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(x1: f32, y1: f32, x2: f32, y2: f32, score: f32, class_id: u32) -> Candidate {
        Candidate {
            bbox: BoxPx::new(x1, y1, x2, y2),
            score,
            class_id,
        }
    }

    #[test]
    fn rows_are_mirrored_and_boxes_come_back() {
        let src: Vec<f32> = (0..8).map(|v| v as f32).collect();
        let mut dst = vec![0.0; 8];
        mirror_rows(&src, &mut dst, 4);
        assert_eq!(dst, [3.0, 2.0, 1.0, 0.0, 7.0, 6.0, 5.0, 4.0]);
        // a box over pixels 0..1 of a 4-wide row is over 3..4 once mirrored
        let b = unmirror(&BoxPx::new(3.0, 1.0, 4.0, 2.0), 4.0);
        assert_eq!(b, BoxPx::new(0.0, 1.0, 1.0, 2.0));
    }

    #[test]
    fn matched_boxes_are_averaged_by_score_and_their_scores_by_view() {
        let a = [cand(10.0, 10.0, 14.0, 20.0, 0.9, 0)];
        let b = [cand(11.0, 10.0, 15.0, 22.0, 0.3, 0)];
        let mut out = Vec::new();
        Fuser::default().fuse(&a, &b, 0.45, 0.0, &mut out);
        assert_eq!(out.len(), 1);
        let f = out[0];
        assert!((f.score - 0.6).abs() < 1e-6, "{f:?}");
        // weights 0.9 and 0.3: three quarters of the way to the first box
        assert!(
            (f.bbox.x1 - 10.25).abs() < 1e-5 && (f.bbox.y2 - 20.5).abs() < 1e-5,
            "{f:?}"
        );
    }

    #[test]
    fn a_box_one_view_misses_keeps_half_its_score_and_the_threshold_applies_after() {
        let a = [
            cand(10.0, 10.0, 14.0, 20.0, 0.9, 0),
            cand(50.0, 10.0, 54.0, 20.0, 0.8, 0),
        ];
        let b = [cand(10.0, 10.0, 14.0, 20.0, 0.7, 0)];
        let mut out = Vec::new();
        Fuser::default().fuse(&a, &b, 0.45, 0.0, &mut out);
        assert_eq!(out.len(), 2);
        assert!((out[0].score - 0.8).abs() < 1e-6 && (out[1].score - 0.4).abs() < 1e-6);
        Fuser::default().fuse(&a, &b, 0.45, 0.55, &mut out);
        assert_eq!(out.len(), 1);
        assert!((out[0].bbox.x1 - 10.0).abs() < 1e-5);
    }

    #[test]
    fn only_one_partner_per_box_and_classes_never_mix() {
        // two overlapping boxes in view b: the better one is the partner, the other is
        // taken out of play (a duplicate), not reported again
        let a = [cand(10.0, 10.0, 14.0, 20.0, 0.9, 0)];
        let b = [
            cand(10.0, 10.0, 14.0, 20.0, 0.7, 0),
            cand(10.0, 11.0, 14.0, 21.0, 0.6, 0),
            cand(10.0, 10.0, 14.0, 20.0, 0.8, 1),
        ];
        let mut out = Vec::new();
        Fuser::default().fuse(&a, &b, 0.45, 0.0, &mut out);
        assert_eq!(out.len(), 2, "{out:?}");
        let c0 = out.iter().find(|c| c.class_id == 0).expect("class 0");
        let c1 = out.iter().find(|c| c.class_id == 1).expect("class 1");
        assert!((c0.score - 0.8).abs() < 1e-6 && (c1.score - 0.4).abs() < 1e-6);
    }

    #[test]
    fn view_threshold_is_exact_above_one_half_and_floored_below() {
        assert!((view_threshold(0.55) - 0.1).abs() < 1e-6);
        assert!((view_threshold(0.9) - 0.8).abs() < 1e-6);
        assert_eq!(view_threshold(0.25), 0.05);
        assert_eq!(view_threshold(0.01), 0.01);
    }
}
