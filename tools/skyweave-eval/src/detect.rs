//! Detection metrics: total positives, TP, FP, FN, recall, precision, F1 and AP@IoU.
//!
//! Matching, per class and per image: predictions in descending score order (ties keep
//! their input order); each takes the ground-truth box of the same class and image with the
//! highest IoU among those not matched yet, when that IoU is at least the threshold (TP);
//! otherwise it is a false positive. Each ground-truth box is matched at most once; the
//! unmatched ones are false negatives.
//!
//! Counts (TP, FP, FN, recall, precision, F1) are taken over the predictions scoring at
//! least the confidence threshold. AP is taken over all predictions, from the precision /
//! recall curve of the ranked list, in two interpolations:
//! * **all-point** (PASCAL VOC 2010 and later): the area under the precision envelope
//!   `p(r) = max_{r' >= r} precision(r')`, summed over every recall step;
//! * **COCO 101-point**: the mean of the envelope at recall 0, 0.01, ..., 1 (0 where the
//!   curve never reaches that recall), as pycocotools computes it.
//!
//! Per class first, then: counts summed over the classes, AP the mean over the classes
//! that have ground truth (a class with predictions only adds its FPs to the counts).

use std::collections::{BTreeMap, BTreeSet, HashMap};

use ipc_types::geometry::BoxPx;

/// One ground-truth box. Coordinates in any frame shared by the predictions of its image
/// (normalised YOLO or pixels: IoU does not change under per-axis scaling).
#[derive(Debug, Clone, PartialEq)]
pub struct GtBox {
    pub image: String,
    pub class: u32,
    pub bbox: BoxPx,
}

/// One predicted box with its score.
#[derive(Debug, Clone, PartialEq)]
pub struct PredBox {
    pub image: String,
    pub class: u32,
    pub bbox: BoxPx,
    pub score: f32,
}

/// How predictions are matched and counted; also `skyweave-eval detect`'s options (the
/// defaults are [`DetectOptions::default`]'s).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct DetectOptions {
    /// Smallest IoU at which a prediction matches a ground-truth box.
    #[arg(long, default_value_t = 0.5)]
    pub iou: f32,
    /// Score from which a prediction counts for TP/FP/FN, recall, precision and F1.
    #[arg(long, default_value_t = 0.25)]
    pub conf: f32,
    /// Classes to evaluate (YOLO class ids; COCO categories by their index in ascending
    /// id order); default: all that occur.
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    pub classes: Vec<u32>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            iou: 0.5,
            conf: 0.25,
            classes: Vec::new(),
        }
    }
}

/// Counts and metrics of one class, or of all (see [`DetectReport::all`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DetectMetrics {
    /// Ground-truth boxes.
    pub positives: u64,
    pub tp: u64,
    pub fp: u64,
    /// False negatives: ground-truth boxes no counted prediction matched.
    pub fn_: u64,
    pub recall: f64,
    pub precision: f64,
    pub f1: f64,
    /// All-point interpolated AP (VOC 2010+); `None` for a class without ground truth.
    pub ap_all_point: Option<f64>,
    /// COCO 101-point interpolated AP; `None` for a class without ground truth.
    pub ap_coco101: Option<f64>,
}

impl DetectMetrics {
    fn from_counts(positives: u64, tp: u64, fp: u64) -> Self {
        let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        let recall = ratio(tp, positives);
        let precision = ratio(tp, tp + fp);
        let f1 = if recall + precision > 0.0 {
            2.0 * recall * precision / (recall + precision)
        } else {
            0.0
        };
        Self {
            positives,
            tp,
            fp,
            fn_: positives - tp,
            recall,
            precision,
            f1,
            ap_all_point: None,
            ap_coco101: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct DetectReport {
    /// Per class, ascending.
    pub per_class: Vec<(u32, DetectMetrics)>,
    /// Counts summed over the classes; AP the mean over the classes with ground truth.
    pub all: DetectMetrics,
    /// Classes that entered the mean AP.
    pub ap_classes: usize,
}

/// Whether each prediction of the ranked list (descending score) is a TP, and the number
/// of ground-truth boxes; one class.
fn match_class(gt: &[&GtBox], preds: &[&PredBox], iou: f32) -> Vec<bool> {
    let mut by_image: HashMap<&str, Vec<(BoxPx, bool)>> = HashMap::new();
    for g in gt {
        by_image
            .entry(g.image.as_str())
            .or_default()
            .push((g.bbox, false));
    }
    preds
        .iter()
        .map(|p| {
            let Some(cands) = by_image.get_mut(p.image.as_str()) else {
                return false;
            };
            let mut best: Option<(usize, f32)> = None;
            for (k, (b, taken)) in cands.iter().enumerate() {
                if *taken {
                    continue;
                }
                let v = p.bbox.iou(b);
                if v >= iou && best.is_none_or(|(_, bv)| v > bv) {
                    best = Some((k, v));
                }
            }
            match best {
                Some((k, _)) => {
                    cands[k].1 = true;
                    true
                }
                None => false,
            }
        })
        .collect()
}

/// Cumulative (TP, FP) after each prediction of the ranked list.
fn cumulative(is_tp: &[bool]) -> Vec<(u64, u64)> {
    let (mut tp, mut fp) = (0u64, 0u64);
    is_tp
        .iter()
        .map(|&t| {
            if t {
                tp += 1;
            } else {
                fp += 1;
            }
            (tp, fp)
        })
        .collect()
}

/// The precision envelope: at each rank, the highest precision at that rank or later.
fn envelope(cum: &[(u64, u64)]) -> Vec<f64> {
    let mut env: Vec<f64> = cum
        .iter()
        .map(|&(tp, fp)| tp as f64 / (tp + fp) as f64)
        .collect();
    for i in (0..env.len().saturating_sub(1)).rev() {
        env[i] = env[i].max(env[i + 1]);
    }
    env
}

/// All-point interpolated AP (VOC 2010+): `sum (r_k - r_{k-1}) * envelope_k` over the
/// ranks where recall rises.
pub fn ap_all_point(is_tp: &[bool], positives: u64) -> f64 {
    if positives == 0 {
        return 0.0;
    }
    let cum = cumulative(is_tp);
    let env = envelope(&cum);
    let mut ap = 0.0;
    let mut prev_tp = 0u64;
    for (k, &(tp, _)) in cum.iter().enumerate() {
        if tp > prev_tp {
            ap += (tp - prev_tp) as f64 / positives as f64 * env[k];
            prev_tp = tp;
        }
    }
    ap
}

/// COCO 101-point interpolated AP: the mean over recall thresholds `t = i / 100` of the
/// envelope at the first rank whose recall reaches `t` (0 if none does). Compared exactly
/// in integers: `tp / positives >= i / 100` as `100 tp >= i positives`.
pub fn ap_coco101(is_tp: &[bool], positives: u64) -> f64 {
    if positives == 0 {
        return 0.0;
    }
    let cum = cumulative(is_tp);
    let env = envelope(&cum);
    let mut sum = 0.0;
    let mut k = 0;
    for i in 0..=100u64 {
        while k < cum.len() && 100 * cum[k].0 < i * positives {
            k += 1;
        }
        if k < cum.len() {
            sum += env[k];
        }
    }
    sum / 101.0
}

/// Evaluates `preds` against `gt` (see the module docs).
pub fn evaluate(gt: &[GtBox], preds: &[PredBox], opts: &DetectOptions) -> DetectReport {
    let classes: BTreeSet<u32> = if opts.classes.is_empty() {
        gt.iter()
            .map(|g| g.class)
            .chain(preds.iter().map(|p| p.class))
            .collect()
    } else {
        opts.classes.iter().copied().collect()
    };
    let mut gt_by: BTreeMap<u32, Vec<&GtBox>> = BTreeMap::new();
    for g in gt.iter().filter(|g| classes.contains(&g.class)) {
        gt_by.entry(g.class).or_default().push(g);
    }
    let mut pred_by: BTreeMap<u32, Vec<&PredBox>> = BTreeMap::new();
    for p in preds.iter().filter(|p| classes.contains(&p.class)) {
        pred_by.entry(p.class).or_default().push(p);
    }
    let mut per_class = Vec::new();
    let (mut pos, mut tp, mut fp) = (0u64, 0u64, 0u64);
    let (mut ap_all, mut ap_coco, mut ap_n) = (0.0, 0.0, 0usize);
    for &c in &classes {
        let g = gt_by.remove(&c).unwrap_or_default();
        let mut p = pred_by.remove(&c).unwrap_or_default();
        if g.is_empty() && p.is_empty() {
            continue;
        }
        // Stable: equal scores keep their input order.
        p.sort_by(|a, b| b.score.total_cmp(&a.score));
        let is_tp = match_class(&g, &p, opts.iou);
        let kept = p.iter().take_while(|q| q.score >= opts.conf).count();
        let ctp = is_tp[..kept].iter().filter(|&&t| t).count() as u64;
        let mut m = DetectMetrics::from_counts(g.len() as u64, ctp, kept as u64 - ctp);
        if !g.is_empty() {
            let (a, b) = (
                ap_all_point(&is_tp, g.len() as u64),
                ap_coco101(&is_tp, g.len() as u64),
            );
            m.ap_all_point = Some(a);
            m.ap_coco101 = Some(b);
            ap_all += a;
            ap_coco += b;
            ap_n += 1;
        }
        pos += m.positives;
        tp += m.tp;
        fp += m.fp;
        per_class.push((c, m));
    }
    let mut all = DetectMetrics::from_counts(pos, tp, fp);
    if ap_n > 0 {
        all.ap_all_point = Some(ap_all / ap_n as f64);
        all.ap_coco101 = Some(ap_coco / ap_n as f64);
    }
    DetectReport {
        per_class,
        all,
        ap_classes: ap_n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        opts: DetectOptions,
    }

    #[test]
    fn the_command_line_defaults_are_the_library_defaults() {
        use clap::Parser;
        assert_eq!(Cli::parse_from(["detect"]).opts, DetectOptions::default());
        let o = Cli::parse_from([
            "detect",
            "--iou",
            "0.3",
            "--conf",
            "0.55",
            "--classes",
            "0,2",
        ])
        .opts;
        assert_eq!((o.iou, o.conf, o.classes), (0.3, 0.55, vec![0, 2]));
        assert!(Cli::try_parse_from(["detect", "--iou", "high"]).is_err());
    }

    /// A YOLO-style normalised `cx cy w h` box.
    fn b(cx: f32, cy: f32, w: f32, h: f32) -> BoxPx {
        BoxPx::new(cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0)
    }

    fn g(image: &str, class: u32, bbox: BoxPx) -> GtBox {
        GtBox {
            image: image.into(),
            class,
            bbox,
        }
    }

    fn p(image: &str, class: u32, bbox: BoxPx, score: f32) -> PredBox {
        PredBox {
            image: image.into(),
            class,
            bbox,
            score,
        }
    }

    /// Worked by hand. Ground truth: image `a` holds g1 (0.25, 0.25, 0.2x0.2) and
    /// g2 (0.75, 0.75, 0.2x0.2); image `b` holds g3 (0.5, 0.5, 0.2x0.4): 3 positives.
    /// Predictions, ranked by score:
    ///
    /// | rank | score | image | box                     | outcome                               |
    /// |------|-------|-------|-------------------------|---------------------------------------|
    /// | 1    | 0.9   | a     | = g1                    | TP (IoU 1 with g1)                    |
    /// | 2    | 0.8   | a     | g1 shifted 0.01 right   | FP (IoU 0.905 with g1, already taken) |
    /// | 3    | 0.7   | b     | = g3                    | TP                                    |
    /// | 4    | 0.2   | b     | (0.1, 0.9, 0.1x0.1)     | FP (overlaps nothing)                 |
    ///
    /// g2 is never found. PR curve (cumulative TP, FP -> precision, recall):
    /// rank 1: 1,0 -> P 1,   R 1/3; rank 2: 1,1 -> P 1/2, R 1/3;
    /// rank 3: 2,1 -> P 2/3, R 2/3; rank 4: 2,2 -> P 1/2, R 2/3.
    /// Envelope (max precision at this rank or later): 1, 2/3, 2/3, 1/2.
    ///
    /// All-point AP: recall rises 0 -> 1/3 at rank 1 (envelope 1) and 1/3 -> 2/3 at rank 3
    /// (envelope 2/3): 1/3 * 1 + 1/3 * 2/3 = 5/9.
    /// COCO 101-point AP: thresholds 0.00..=0.33 (34 of them) first reached at rank 1 -> 1;
    /// 0.34..=0.66 (33) first reached at rank 3 -> 2/3; 0.67..=1.00 (34) never -> 0;
    /// (34 + 33 * 2/3) / 101 = 56/101.
    /// Counts at conf 0.25 (ranks 1-3): TP 2, FP 1, FN 1; P = R = F1 = 2/3.
    #[test]
    fn hand_computed_case() {
        let gt = vec![
            g("a", 0, b(0.25, 0.25, 0.2, 0.2)),
            g("a", 0, b(0.75, 0.75, 0.2, 0.2)),
            g("b", 0, b(0.5, 0.5, 0.2, 0.4)),
        ];
        // Input order shuffled: the ranking comes from the scores.
        let preds = vec![
            p("b", 0, b(0.1, 0.9, 0.1, 0.1), 0.2),
            p("a", 0, b(0.26, 0.25, 0.2, 0.2), 0.8),
            p("b", 0, b(0.5, 0.5, 0.2, 0.4), 0.7),
            p("a", 0, b(0.25, 0.25, 0.2, 0.2), 0.9),
        ];
        let r = evaluate(&gt, &preds, &DetectOptions::default());
        let m = r.all;
        assert_eq!((m.positives, m.tp, m.fp, m.fn_), (3, 2, 1, 1));
        assert_eq!(m.recall, 2.0 / 3.0);
        assert_eq!(m.precision, 2.0 / 3.0);
        assert!((m.f1 - 2.0 / 3.0).abs() < 1e-15, "{}", m.f1);
        assert!((m.ap_all_point.unwrap() - 5.0 / 9.0).abs() < 1e-15, "{m:?}");
        assert!(
            (m.ap_coco101.unwrap() - 56.0 / 101.0).abs() < 1e-15,
            "{m:?}"
        );
        assert_eq!(r.per_class.len(), 1);
        assert_eq!(r.per_class[0].1, m);
        // The ranked outcome itself.
        let gr: Vec<&GtBox> = gt.iter().collect();
        let mut pr: Vec<&PredBox> = preds.iter().collect();
        pr.sort_by(|a, b| b.score.total_cmp(&a.score));
        assert_eq!(match_class(&gr, &pr, 0.5), [true, false, true, false]);
        // With every prediction counted: TP 2, FP 2.
        let all = evaluate(
            &gt,
            &preds,
            &DetectOptions {
                conf: 0.0,
                ..Default::default()
            },
        );
        assert_eq!((all.all.tp, all.all.fp, all.all.fn_), (2, 2, 1));
        assert_eq!(all.all.ap_all_point, m.ap_all_point);
    }

    #[test]
    fn classes_do_not_match_each_other_and_ap_is_the_class_mean() {
        let gt = vec![
            g("a", 0, b(0.5, 0.5, 0.2, 0.2)),
            g("a", 1, b(0.2, 0.2, 0.1, 0.1)),
        ];
        // Class 1 predicted where class 0 is: FP for class 1, FN for class 0.
        let preds = vec![
            p("a", 1, b(0.5, 0.5, 0.2, 0.2), 0.9),
            p("a", 1, b(0.2, 0.2, 0.1, 0.1), 0.8),
        ];
        let r = evaluate(&gt, &preds, &DetectOptions::default());
        let c0 = r.per_class[0].1;
        let c1 = r.per_class[1].1;
        assert_eq!((c0.positives, c0.tp, c0.fp, c0.fn_), (1, 0, 0, 1));
        assert_eq!(c0.ap_all_point, Some(0.0));
        assert_eq!((c1.positives, c1.tp, c1.fp, c1.fn_), (1, 1, 1, 0));
        // Class 1: FP then TP -> P 1/2 at R 1: AP 1/2 both ways.
        assert_eq!(c1.ap_all_point, Some(0.5));
        assert_eq!(c1.ap_coco101, Some(0.5));
        assert_eq!(r.all.ap_all_point, Some(0.25));
        assert_eq!((r.all.tp, r.all.fp, r.all.fn_), (1, 1, 1));
        // Restricted to class 1.
        let only = evaluate(
            &gt,
            &preds,
            &DetectOptions {
                classes: vec![1],
                ..Default::default()
            },
        );
        assert_eq!(only.per_class.len(), 1);
        assert_eq!(only.all.ap_all_point, Some(0.5));
    }

    #[test]
    fn iou_threshold_is_inclusive_and_each_gt_is_matched_once() {
        // Half-overlapping boxes of equal size: IoU = 1/3.
        let gt = vec![g("a", 0, BoxPx::new(0.0, 0.0, 2.0, 1.0))];
        let preds = vec![p("a", 0, BoxPx::new(1.0, 0.0, 3.0, 1.0), 0.5)];
        let at = |iou| {
            evaluate(
                &gt,
                &preds,
                &DetectOptions {
                    iou,
                    ..Default::default()
                },
            )
            .all
            .tp
        };
        assert_eq!(at(1.0 / 3.0), 1);
        assert_eq!(at(0.34), 0);
        // A perfect box on an image without ground truth is a FP; the empty case is all zero.
        let r = evaluate(&gt, &[p("z", 0, gt[0].bbox, 0.9)], &Default::default());
        assert_eq!((r.all.tp, r.all.fp, r.all.fn_), (0, 1, 1));
        let e = evaluate(&[], &[], &Default::default());
        assert_eq!(e.all, DetectMetrics::default());
        assert_eq!(e.ap_classes, 0);
    }
}
