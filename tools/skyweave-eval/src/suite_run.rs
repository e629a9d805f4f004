//! Running a scenario suite ([`crate::suite`]): every scene goes twice through the whole
//! chain in process (per-drone tracker -> localizer -> global tracker,
//! [`crate::global::run_sim_scored`]): once fed the true boxes, once fed the configured
//! detector's boxes on the rendered frames. What each scene measured, and the pooled
//! figures over all scenes and per movement, with the detector-fed / truth-fed ratio of
//! each, make a [`SuiteReport`] (written as `suite.json`; [`SuiteFigure`] draws its count
//! shares).
//!
//! Detection is scored on the detector's boxes above [`AP_FLOOR`] (AP@0.5 over them, all
//! people and people at least [`TALL_PX`] tall), recall and precision at the operating
//! threshold (`[detector] conf_threshold`, whose boxes alone feed the chain). The boxes of
//! each scene are kept in a detections file ([`crate::detection_cache`]) under the cache
//! folder, read back by the next run of the same scene, detector and model.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use global_tracker::GlobalConfig;
use ipc_types::config::DeploymentConfig;
use ipc_types::{BoxPx, Detection, SimTruth};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;
use sim::Simulator;

use crate::detect::ap_all_point;
use crate::detection_cache::{self as cache, Recorder, Replay};
use crate::global::{ChainStats, GlobalRun, GlobalRunError, GlobalRunOptions, InputMode};
use crate::localize::FrameDetector;
use crate::mot::MotCounts;
use crate::plot::{DrawError, FONT, Figure, draw_legend, rgb};
use crate::suite::{Scene, SuiteFile};

/// Boxes scored for AP: the detector runs at this threshold (or its own, if lower).
pub const AP_FLOOR: f32 = 0.1;
/// The "tall" people of the AP figure: truth box at least this many pixels high in the
/// drone's own frame.
pub const TALL_PX: f32 = 13.0;
/// IoU at which a box matches a truth box.
const MATCH_IOU: f32 = 0.5;

#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("{scene}: {source}")]
    Config {
        scene: String,
        #[source]
        source: ipc_types::config::ConfigError,
    },
    #[error("{scene}: {source}")]
    Run {
        scene: String,
        #[source]
        source: GlobalRunError,
    },
    #[error("{scene}: the detector: {detail}")]
    Detector { scene: String, detail: String },
    #[error("{scene}: detections file: {source}")]
    Cache {
        scene: String,
        #[source]
        source: cache::CacheError,
    },
}

/// How a suite is run.
#[derive(Debug, Clone)]
pub struct SuiteOptions {
    /// Where each scene's detector boxes are kept (`None`: not kept).
    pub cache_dir: Option<PathBuf>,
    /// `[global]` settings run side by side on the same inputs; the first is the report's.
    pub variants: Vec<(String, GlobalConfig)>,
    /// Fewer steps than the suite file's (a quick look); `None`: the file's.
    pub steps: Option<u64>,
    /// The per-drone tracker instead of the suite file's `tracker_preset`.
    pub tracker: Option<tracker::Preset>,
    /// The detector's operating threshold instead of the base's `[detector]
    /// conf_threshold` (the kept boxes reach down to the AP floor, so they serve any).
    pub conf_threshold: Option<f32>,
}

impl SuiteOptions {
    /// The per-drone tracker of the run.
    pub fn tracker(&self, suite: &SuiteFile) -> tracker::Preset {
        self.tracker.unwrap_or_else(|| suite.tracker_preset())
    }
}

/// Detection figures of a set of images.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct DetectionFigures {
    /// Labelled people.
    pub positives: u64,
    /// AP@0.5 (all-point) over the boxes above [`AP_FLOOR`].
    pub ap50: f64,
    /// At the operating threshold.
    pub recall: f64,
    pub precision: f64,
}

/// What one input (true boxes or the detector's) gave through the chain.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct ChainFigures {
    /// Share of steps whose global count equals the people in the area.
    pub count_share: f64,
    pub count_over: f64,
    pub count_under: f64,
    /// World-coordinate MOTA and IDF1 of the global tracks (pairs within 1 m).
    pub world_mota: f64,
    pub world_idf1: f64,
    pub world_id_switches: u64,
    /// Per-drone confirmed tracks against the labelled truth boxes, summed over drones.
    pub drone_mota: f64,
    pub drone_idf1: f64,
    /// Localization error of the targets matched to a person, m.
    pub loc_mean_m: f64,
    pub loc_p95_m: f64,
    pub loc_targets: u64,
}

/// Detector-fed / truth-fed of each chain figure.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Ratios {
    pub count_share: f64,
    pub world_mota: f64,
    pub world_idf1: f64,
    pub drone_mota: f64,
    pub drone_idf1: f64,
    pub loc_mean_m: f64,
}

impl Ratios {
    fn of(d: &ChainFigures, t: &ChainFigures) -> Self {
        let r = |a: f64, b: f64| if b != 0.0 { a / b } else { 0.0 };
        Self {
            count_share: r(d.count_share, t.count_share),
            world_mota: r(d.world_mota, t.world_mota),
            world_idf1: r(d.world_idf1, t.world_idf1),
            drone_mota: r(d.drone_mota, t.drone_mota),
            drone_idf1: r(d.drone_idf1, t.drone_idf1),
            loc_mean_m: r(d.loc_mean_m, t.loc_mean_m),
        }
    }
}

/// The count share of one `[global]` variant on both inputs.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct VariantFigures {
    pub name: String,
    pub truth_count_share: f64,
    pub detector_count_share: f64,
    pub truth_world_mota: f64,
    pub detector_world_mota: f64,
}

/// Figures of one scene, or pooled over several.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Figures {
    /// Scenes pooled (1 for a scene's own).
    pub scenes: usize,
    pub detection_all: DetectionFigures,
    pub detection_tall: DetectionFigures,
    pub truth: ChainFigures,
    pub detector: ChainFigures,
    pub ratio: Ratios,
    /// Every `[global]` variant (the first is `truth`/`detector` above).
    pub variants: Vec<VariantFigures>,
}

/// One scene's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct SceneResult {
    pub scene: Scene,
    pub figures: Figures,
    /// Was the detector run (false: its boxes were read from the cache).
    #[serde(skip)]
    pub detector_ran: bool,
    #[serde(skip)]
    raw: Raw,
}

/// What is pooled over scenes.
#[derive(Debug, Clone, Default)]
struct Raw {
    det: Vec<Scored>,
    positives_all: u64,
    positives_tall: u64,
    /// Per variant: (truth run, detector run).
    runs: Vec<(RunRaw, RunRaw)>,
    truth_chain: ChainRaw,
    detector_chain: ChainRaw,
}

#[derive(Debug, Clone, Default)]
struct RunRaw {
    steps: u64,
    right: u64,
    over: u64,
    under: u64,
    mot: MotCounts,
}

#[derive(Debug, Clone, Default)]
struct ChainRaw {
    drone: MotCounts,
    loc: Vec<f64>,
}

/// One predicted box after matching: its score, whether it matched a person (any / a
/// tall one), and whether it counts at all for the tall figure.
#[derive(Debug, Clone, Copy)]
struct Scored {
    score: f32,
    tp_all: bool,
    /// TP, FP or ignored (`None`) for the tall figure.
    tall: Option<bool>,
}

impl RunRaw {
    fn of(r: &GlobalRun) -> Self {
        Self {
            steps: r.frames.len() as u64,
            right: r.frames.iter().filter(|f| f.estimated == f.truth).count() as u64,
            over: r.frames.iter().filter(|f| f.estimated > f.truth).count() as u64,
            under: r.frames.iter().filter(|f| f.estimated < f.truth).count() as u64,
            mot: r.mot,
        }
    }

    fn add(&mut self, o: &RunRaw) {
        self.steps += o.steps;
        self.right += o.right;
        self.over += o.over;
        self.under += o.under;
        self.mot.add(&o.mot);
    }
}

fn chain_figures(run: &RunRaw, chain: &ChainRaw) -> ChainFigures {
    let share = |n: u64| n as f64 / run.steps.max(1) as f64;
    let world = run.mot.metrics();
    let drone = chain.drone.metrics();
    let mut loc = chain.loc.clone();
    loc.sort_by(f64::total_cmp);
    let mean = loc.iter().sum::<f64>() / loc.len().max(1) as f64;
    let p95 = match loc.len() {
        0 => 0.0,
        n => loc[((0.95 * n as f64).ceil() as usize).clamp(1, n) - 1],
    };
    ChainFigures {
        count_share: share(run.right),
        count_over: share(run.over),
        count_under: share(run.under),
        world_mota: world.mota,
        world_idf1: world.idf1,
        world_id_switches: run.mot.switches,
        drone_mota: drone.mota,
        drone_idf1: drone.idf1,
        loc_mean_m: mean,
        loc_p95_m: p95,
        loc_targets: loc.len() as u64,
    }
}

fn detection_figures(det: &[Scored], positives: u64, op: f32, tall: bool) -> DetectionFigures {
    let mut ranked: Vec<(f32, bool)> = det
        .iter()
        .filter_map(|s| match tall {
            false => Some((s.score, s.tp_all)),
            true => s.tall.map(|tp| (s.score, tp)),
        })
        .collect();
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    let is_tp: Vec<bool> = ranked.iter().map(|r| r.1).collect();
    let at_op = ranked.iter().filter(|r| r.0 >= op);
    let (tp, n) = at_op.fold((0u64, 0u64), |(tp, n), r| (tp + r.1 as u64, n + 1));
    DetectionFigures {
        positives,
        ap50: match positives {
            0 => 0.0,
            _ => ap_all_point(&is_tp, positives),
        },
        recall: tp as f64 / positives.max(1) as f64,
        precision: tp as f64 / n.max(1) as f64,
    }
}

impl Raw {
    fn figures(&self, scenes: usize, names: &[String], op: f32) -> Figures {
        let (t, d) = &self.runs[0];
        let truth = chain_figures(t, &self.truth_chain);
        let detector = chain_figures(d, &self.detector_chain);
        let variants = (names.iter().zip(&self.runs))
            .map(|(name, (t, d))| {
                let (ft, fd) = (
                    chain_figures(t, &ChainRaw::default()),
                    chain_figures(d, &ChainRaw::default()),
                );
                VariantFigures {
                    name: name.clone(),
                    truth_count_share: ft.count_share,
                    detector_count_share: fd.count_share,
                    truth_world_mota: ft.world_mota,
                    detector_world_mota: fd.world_mota,
                }
            })
            .collect();
        Figures {
            scenes,
            detection_all: detection_figures(&self.det, self.positives_all, op, false),
            detection_tall: detection_figures(&self.det, self.positives_tall, op, true),
            ratio: Ratios::of(&detector, &truth),
            truth,
            detector,
            variants,
        }
    }

    fn add(&mut self, o: &Raw) {
        self.det.extend_from_slice(&o.det);
        self.positives_all += o.positives_all;
        self.positives_tall += o.positives_tall;
        if self.runs.is_empty() {
            self.runs = vec![Default::default(); o.runs.len()];
        }
        for (a, b) in self.runs.iter_mut().zip(&o.runs) {
            a.0.add(&b.0);
            a.1.add(&b.1);
        }
        for (a, b) in [
            (&mut self.truth_chain, &o.truth_chain),
            (&mut self.detector_chain, &o.detector_chain),
        ] {
            a.drone.add(&b.drone);
            a.loc.extend_from_slice(&b.loc);
        }
    }
}

/// The detector's boxes of every step, scored against the labelled truth boxes as they go,
/// and passed on from the operating threshold up.
struct Scoring<'a> {
    inner: &'a mut dyn FrameDetector,
    op: f32,
    truth: Box<SimTruth>,
    det: Vec<Scored>,
    positives_all: u64,
    positives_tall: u64,
}

impl FrameDetector for Scoring<'_> {
    fn detect(&mut self, sim: &mut Simulator) -> Result<Vec<Vec<Detection>>, String> {
        let all = self.inner.detect(sim)?;
        sim.fill_truth(&mut self.truth);
        for (i, dets) in all.iter().enumerate() {
            let drone = sim.drone_id(i);
            let boxes = (self.truth.drones.iter())
                .find(|d| d.drone == drone)
                .map(|d| d.boxes.as_slice())
                .unwrap_or_default();
            let gt: Vec<BoxPx> = (boxes.iter())
                .filter(|b| sim::dataset::labelled(b))
                .map(|b| b.bbox)
                .collect();
            // People in view but under the label rule (mostly hidden, or tiny): a box on one
            // is neither found nor false (MOTChallenge's and COCO's ignored truth).
            let ignored: Vec<BoxPx> = (boxes.iter())
                .filter(|b| b.visible_fraction > 0.0 && !sim::dataset::labelled(b))
                .map(|b| b.bbox)
                .collect();
            let tall = |b: &BoxPx| b.height() >= TALL_PX;
            self.positives_all += gt.len() as u64;
            self.positives_tall += gt.iter().filter(|b| tall(b)).count() as u64;
            score_image(&gt, &ignored, dets, &tall, &mut self.det);
        }
        Ok(all
            .into_iter()
            .map(|d| d.into_iter().filter(|d| d.score >= self.op).collect())
            .collect())
    }
}

/// Matches one image's boxes (descending score) to its truth boxes, each truth box at most
/// once, the unmatched truth box of the highest IoU (at least 0.5). A box that matches no
/// truth box but one of `ignored` (at IoU 0.5) is left out. For the tall figure, a box
/// matched to a short person, or unmatched and itself short, is ignored (COCO's rule for an
/// area range).
fn score_image(
    gt: &[BoxPx],
    ignored: &[BoxPx],
    dets: &[Detection],
    tall: &dyn Fn(&BoxPx) -> bool,
    out: &mut Vec<Scored>,
) {
    let mut order: Vec<&Detection> = dets.iter().collect();
    order.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut used = vec![false; gt.len()];
    for d in order {
        let best = (gt.iter().enumerate())
            .filter(|(k, _)| !used[*k])
            .map(|(k, g)| (k, g.iou(&d.bbox)))
            .filter(|(_, iou)| *iou >= MATCH_IOU)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let s = match best {
            Some((k, _)) => {
                used[k] = true;
                Scored {
                    score: d.score,
                    tp_all: true,
                    tall: tall(&gt[k]).then_some(true),
                }
            }
            None if ignored.iter().any(|g| g.iou(&d.bbox) >= MATCH_IOU) => continue,
            None => Scored {
                score: d.score,
                tp_all: false,
                tall: tall(&d.bbox).then_some(false),
            },
        };
        out.push(s);
    }
}

/// The rows of `skyweave-eval suite --compare` after the config itself: each `[global]`
/// option beyond the paper turned the other way from `base` (named `+option` when that
/// turns it on, `-option` when off), then the paper's method (every one off, Algorithm 1's
/// pick, Euclidean gating, SORT's reported count).
pub fn option_variants(base: GlobalConfig) -> Vec<(String, GlobalConfig)> {
    use global_tracker::{GlobalCount, GlobalFusion, GlobalGating};
    let flip = |name: &str, on: bool, f: &dyn Fn(&mut GlobalConfig)| {
        let mut s = base;
        f(&mut s);
        (format!("{}{name}", if on { "-" } else { "+" }), s)
    };
    let coast = base.coast_frames > 0;
    let split = base.split_chi2 > 0.0;
    let join = base.join_chi2 > 0.0;
    let confirmed = base.count == GlobalCount::Confirmed;
    let covariance = base.fusion == GlobalFusion::Covariance;
    let mahalanobis = base.gating == GlobalGating::Mahalanobis;
    let mut paper = base;
    paper.fusion = GlobalFusion::Select;
    paper.gating = GlobalGating::Euclidean;
    paper.count = GlobalCount::Reported;
    paper.coast_frames = 0;
    paper.split_chi2 = 0.0;
    paper.join_chi2 = 0.0;
    paper.keep_ids_by_drone_tracks = false;
    paper.restore_by_drone_tracks = false;
    paper.hold_out_of_view = false;
    paper.keep_side_by_side = false;
    paper.multi_view_evidence = false;
    paper.appearance = false;
    vec![
        flip("coast", coast, &|s| {
            s.coast_frames = if coast { 0 } else { 5 }
        }),
        flip("split", split, &|s| {
            s.split_chi2 = if split { 0.0 } else { 9.21 }
        }),
        flip("join", join, &|s| {
            s.join_chi2 = if join { 0.0 } else { 9.21 }
        }),
        flip("count-confirmed", confirmed, &|s| {
            s.count = if confirmed {
                GlobalCount::Reported
            } else {
                GlobalCount::Confirmed
            }
        }),
        flip("covariance", covariance, &|s| {
            s.fusion = if covariance {
                GlobalFusion::Select
            } else {
                GlobalFusion::Covariance
            }
        }),
        flip("mahalanobis", mahalanobis, &|s| {
            s.gating = if mahalanobis {
                GlobalGating::Euclidean
            } else {
                GlobalGating::Mahalanobis
            }
        }),
        flip("keep-ids", base.keep_ids_by_drone_tracks, &|s| {
            s.keep_ids_by_drone_tracks = !s.keep_ids_by_drone_tracks
        }),
        flip("restore", base.restore_by_drone_tracks, &|s| {
            s.restore_by_drone_tracks = !s.restore_by_drone_tracks
        }),
        flip("hold", base.hold_out_of_view, &|s| {
            s.hold_out_of_view = !s.hold_out_of_view
        }),
        flip("side-by-side", base.keep_side_by_side, &|s| {
            s.keep_side_by_side = !s.keep_side_by_side
        }),
        flip("evidence", base.multi_view_evidence, &|s| {
            s.multi_view_evidence = !s.multi_view_evidence
        }),
        ("paper".to_string(), paper),
    ]
}

/// Runs one scene of `suite` (`base`: the base deployment file's tables).
pub fn run_scene(
    suite: &SuiteFile,
    base: &toml::Table,
    scene: &Scene,
    opts: &SuiteOptions,
) -> Result<SceneResult, SuiteError> {
    let name = scene.name.clone();
    let text = scene.config_text(suite.suite.rate_hz, base);
    let cfg = DeploymentConfig::parse(&text, &format!("{} scene {name}", suite.path.display()))
        .map_err(|source| SuiteError::Config {
            scene: name.clone(),
            source,
        })?;
    let steps = opts.steps.unwrap_or(suite.suite.steps);
    let run_opts = |mode| GlobalRunOptions {
        steps,
        dt_s: 1.0 / suite.suite.rate_hz,
        mode,
        min_visible: 0.3,
        match_m: 1.0,
        tracker: opts.tracker(suite),
    };
    let run = |mode, det: Option<&mut dyn FrameDetector>| {
        crate::global::run_sim_scored(&cfg, &run_opts(mode), &opts.variants, det, None).map_err(
            |source| SuiteError::Run {
                scene: name.clone(),
                source,
            },
        )
    };
    let (truth_runs, truth_chain) = run(InputMode::Boxes, None)?;
    // The detector at the AP floor; the chain gets its boxes from the operating point up.
    let config_err = |source| SuiteError::Config {
        scene: name.clone(),
        source,
    };
    let d: detector::DetectorConfig = cfg.section().map_err(config_err)?;
    let op = opts.conf_threshold.unwrap_or(d.conf_threshold);
    let low = detector::DetectorConfig {
        conf_threshold: op.min(AP_FLOOR),
        max_detections: 256,
        ..d.clone()
    };
    let key = detections_key(&cfg, &low, run_opts(InputMode::Detector).dt_s).map_err(|detail| {
        SuiteError::Detector {
            scene: name.clone(),
            detail,
        }
    })?;
    // One file per scene and detector key, so that runs of other detector settings (mode,
    // model) keep each other's boxes.
    let cache_file = (opts.cache_dir.as_ref()).map(|d| d.join(format!("{name}.{key:016x}.det")));
    let cached = match &cache_file {
        Some(p) if p.exists() => cache::read(p, key, cfg.drones.len())
            .map_err(|source| SuiteError::Cache {
                scene: name.clone(),
                source,
            })?
            .filter(|s| s.len() as u64 >= steps),
        _ => None,
    };
    let detector_ran = cached.is_none();
    let (det_runs, det_chain, scoring) = match cached {
        Some(steps) => {
            let mut replay = Replay::new(steps);
            let mut s = Scoring::new(&mut replay, op);
            let (r, c) = run(InputMode::Detector, Some(&mut s))?;
            (r, c, s.take())
        }
        None => {
            let mut boxes = crate::detector_boxes::DetectorBoxes::new(&cfg, &low).map_err(|e| {
                SuiteError::Detector {
                    scene: name.clone(),
                    detail: format!("{e:#}"),
                }
            })?;
            let mut rec = Recorder::new(&mut boxes);
            let out = {
                let mut s = Scoring::new(&mut rec, op);
                let (r, c) = run(InputMode::Detector, Some(&mut s))?;
                (r, c, s.take())
            };
            if let Some(p) = &cache_file {
                if let Some(dir) = p.parent() {
                    let _ = std::fs::create_dir_all(dir);
                }
                cache::write(p, key, &rec.steps).map_err(|source| SuiteError::Cache {
                    scene: name.clone(),
                    source,
                })?;
            }
            out
        }
    };
    let raw = Raw {
        det: scoring.det,
        positives_all: scoring.positives_all,
        positives_tall: scoring.positives_tall,
        runs: (truth_runs.iter().zip(&det_runs))
            .map(|(t, d)| (RunRaw::of(t), RunRaw::of(d)))
            .collect(),
        truth_chain: chain_raw(truth_chain),
        detector_chain: chain_raw(det_chain),
    };
    let names: Vec<String> = opts.variants.iter().map(|v| v.0.clone()).collect();
    Ok(SceneResult {
        scene: scene.clone(),
        figures: raw.figures(1, &names, op),
        detector_ran,
        raw,
    })
}

fn chain_raw(c: ChainStats) -> ChainRaw {
    ChainRaw {
        drone: c.per_drone,
        loc: c.loc_errors,
    }
}

/// What a scene's detector boxes depend on: the scene (not `[global]` or `[localizer]`,
/// which the chain's settings change), the `[detector]` section but its threads (which
/// change how fast, not what), the model's bytes (not its path), the step.
fn detections_key(
    cfg: &DeploymentConfig,
    d: &detector::DetectorConfig,
    dt_s: f64,
) -> Result<u64, String> {
    let sim: sim::SimConfig = cfg.section().map_err(|e| e.to_string())?;
    let scene = format!("{:?} {:?} {:?} {sim:?}", cfg.fabric, cfg.camera, cfg.drones);
    let model = std::fs::read(&d.model)
        .map_err(|e| format!("cannot read the model {}: {e}", d.model.display()))?;
    let section = format!(
        "{:?}",
        detector::DetectorConfig {
            model: Default::default(),
            intra_threads: 0,
            intra_spinning: false,
            ..d.clone()
        }
    );
    Ok(cache::fingerprint(&[
        scene.as_bytes(),
        section.as_bytes(),
        &model,
        &dt_s.to_bits().to_le_bytes(),
    ]))
}

/// What [`Scoring`] gathered.
struct Scores {
    det: Vec<Scored>,
    positives_all: u64,
    positives_tall: u64,
}

impl<'a> Scoring<'a> {
    fn new(inner: &'a mut dyn FrameDetector, op: f32) -> Self {
        Self {
            inner,
            op,
            truth: Box::default(),
            det: Vec::new(),
            positives_all: 0,
            positives_tall: 0,
        }
    }

    fn take(self) -> Scores {
        Scores {
            det: self.det,
            positives_all: self.positives_all,
            positives_tall: self.positives_tall,
        }
    }
}

/// A suite's report: `suite.json`.
#[derive(Debug, Clone, Serialize)]
pub struct SuiteReport {
    pub suite: String,
    pub file: String,
    pub seed: u64,
    pub steps: u64,
    pub tracker_preset: String,
    /// The detector's operating threshold.
    pub conf_threshold: f32,
    pub scenes: Vec<SceneResult>,
    /// Pooled over every scene.
    pub all: Figures,
    /// Pooled over the scenes of each movement.
    pub by_movement: Vec<(String, Figures)>,
    /// Pooled over the scenes of each camera size.
    pub by_camera: Vec<(String, Figures)>,
}

impl SuiteReport {
    /// Pools `scenes`.
    pub fn new(
        suite: &SuiteFile,
        steps: u64,
        op: f32,
        tracker: tracker::Preset,
        variants: &[String],
        scenes: Vec<SceneResult>,
    ) -> Self {
        let pool = |f: &dyn Fn(&SceneResult) -> bool| {
            let mut raw = Raw::default();
            let mut n = 0;
            for s in scenes.iter().filter(|s| f(s)) {
                raw.add(&s.raw);
                n += 1;
            }
            (n > 0).then(|| raw.figures(n, variants, op))
        };
        let mut by_movement = Vec::new();
        for m in &suite.draw.movements {
            let name = crate::suite::movement_name(*m);
            if by_movement.iter().any(|(n, _)| n == name) {
                continue;
            }
            if let Some(f) = pool(&|s: &SceneResult| s.scene.movement == *m) {
                by_movement.push((name.to_string(), f));
            }
        }
        let mut by_camera = Vec::new();
        for c in &suite.draw.cameras {
            let name = String::from(*c);
            if by_camera.iter().any(|(n, _)| *n == name) {
                continue;
            }
            if let Some(f) = pool(&|s: &SceneResult| s.scene.camera == *c) {
                by_camera.push((name, f));
            }
        }
        let empty = Raw {
            runs: vec![Default::default(); variants.len().max(1)],
            ..Default::default()
        };
        Self {
            suite: suite.suite.name.clone(),
            file: suite.path.display().to_string(),
            seed: suite.suite.seed,
            steps,
            tracker_preset: tracker.name().to_string(),
            conf_threshold: op,
            all: pool(&|_| true).unwrap_or_else(|| empty.figures(0, variants, op)),
            scenes,
            by_movement,
            by_camera,
        }
    }

    /// The report as the terminal shows it.
    pub fn table(&self) -> String {
        use std::fmt::Write as _;
        let mut t = String::new();
        let _ = writeln!(
            t,
            "{:<9} {:>2} {:>3} {:<13} {:<7} {:>4} {:>3} {:>4} | {:>5} {:>5} {:>5} {:>5} | {:>5} {:>5} {:>5} | {:>5} {:>5} | {:>5} {:>5} | {:>5} {:>5}",
            "scene",
            "dr",
            "ppl",
            "movement",
            "form",
            "h m",
            "deg",
            "cam",
            "AP50",
            "AP>13",
            "rcl",
            "prc",
            "cnt-t",
            "cnt-d",
            "d/t",
            "dMOTt",
            "dMOTd",
            "loc-t",
            "loc-d",
            "wMOTt",
            "wMOTd"
        );
        let pct = |v: f64| 100.0 * v;
        let fig = |t: &mut String, f: &Figures| {
            let _ = writeln!(
                t,
                " | {:>5.1} {:>5.1} {:>5.1} {:>5.1} | {:>5.1} {:>5.1} {:>5.2} | {:>5.1} {:>5.1} | {:>5.3} {:>5.3} | {:>5.1} {:>5.1}",
                pct(f.detection_all.ap50),
                pct(f.detection_tall.ap50),
                pct(f.detection_all.recall),
                pct(f.detection_all.precision),
                pct(f.truth.count_share),
                pct(f.detector.count_share),
                f.ratio.count_share,
                pct(f.truth.drone_mota),
                pct(f.detector.drone_mota),
                f.truth.loc_mean_m,
                f.detector.loc_mean_m,
                pct(f.truth.world_mota),
                pct(f.detector.world_mota),
            );
        };
        for s in &self.scenes {
            let c = &s.scene;
            let _ = write!(
                t,
                "{:<9} {:>2} {:>3} {:<13} {:<7} {:>4.1} {:>3.0} {:>4}",
                c.name,
                c.drones.len(),
                c.people,
                crate::suite::movement_name(c.movement),
                c.formation.name(),
                c.height_m,
                c.off_nadir_deg,
                c.camera.width
            );
            fig(&mut t, &s.figures);
        }
        let mut pooled = |label: String, f: &Figures| {
            let _ = write!(t, "{:<50}", format!("{label} ({} scenes)", f.scenes));
            fig(&mut t, f);
        };
        pooled(format!("all of {}", self.suite), &self.all);
        for (m, f) in &self.by_movement {
            pooled(format!("  {m}"), f);
        }
        for (c, f) in &self.by_camera {
            pooled(format!("  camera {c}"), f);
        }
        let _ = writeln!(
            t,
            "AP50: AP@0.5 (all people; AP>13: people {TALL_PX} px or taller), rcl/prc at score >= {}; \
             cnt: count right (%), -t true boxes, -d the detector's, d/t their ratio; dMOT: \
             per-drone MOTA; loc: localization mean error (m); wMOT: world MOTA",
            self.conf_threshold
        );
        let a = &self.all;
        let _ = writeln!(
            t,
            "all: tall AP50 {:.1} %, recall {:.1} % at precision {:.1} %; count {:.1} % (true boxes {:.1} %, ratio {:.3}); \
             per-drone MOTA {:.1} (true boxes {:.1}); localization {:.3} m mean, {:.3} m p95 (true boxes {:.3}, {:.3}); \
             world MOTA {:.1}, IDF1 {:.1} (true boxes {:.1}, {:.1})",
            pct(a.detection_tall.ap50),
            pct(a.detection_all.recall),
            pct(a.detection_all.precision),
            pct(a.detector.count_share),
            pct(a.truth.count_share),
            a.ratio.count_share,
            pct(a.detector.drone_mota),
            pct(a.truth.drone_mota),
            a.detector.loc_mean_m,
            a.detector.loc_p95_m,
            a.truth.loc_mean_m,
            a.truth.loc_p95_m,
            pct(a.detector.world_mota),
            pct(a.detector.world_idf1),
            pct(a.truth.world_mota),
            pct(a.truth.world_idf1),
        );
        if a.variants.len() > 1 {
            let _ = writeln!(
                t,
                "\n[global] variants, pooled: count right % (true boxes, detector), world MOTA %"
            );
            for v in &a.variants {
                let _ = writeln!(
                    t,
                    "{:<26} {:>6.1} {:>6.1} {:>6.1} {:>6.1}",
                    v.name,
                    pct(v.truth_count_share),
                    pct(v.detector_count_share),
                    pct(v.truth_world_mota),
                    pct(v.detector_world_mota)
                );
            }
        }
        t
    }
}

/// Reads the base deployment file's tables.
pub fn read_base(path: &Path) -> Result<toml::Table, ipc_types::config::ConfigError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ipc_types::config::ConfigError {
        file: file.clone(),
        key: "suite.base".into(),
        problem: format!("cannot read: {e}"),
    })?;
    // The whole file must be a valid deployment (its sections checked where they are used).
    DeploymentConfig::parse(&text, &file)?;
    toml::from_str(&text).map_err(|e| ipc_types::config::toml_error(&text, &file, &e))
}

/// The count shares of every scene, true boxes against the detector's: two bars a scene.
pub struct SuiteFigure<'a> {
    pub report: &'a SuiteReport,
}

/// Colours of the bars.
pub const TRUTH_BAR: [u8; 3] = [255, 127, 14];
pub const DETECTOR_BAR: [u8; 3] = [214, 39, 40];

impl Figure for SuiteFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (
            (240 + 36 * self.report.scenes.len() as u32).clamp(480, 2400),
            420,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError<DB>> {
        root.fill(&WHITE)?;
        let n = self.report.scenes.len().max(1);
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("suite {}: steps with the right count", self.report.suite),
                (FONT, 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(48)
            .build_cartesian_2d(-0.5f64..n as f64 - 0.5, 0f64..125f64)?;
        let index: Vec<usize> = self.report.scenes.iter().map(|s| s.scene.index).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n.min(60))
            .x_label_formatter(&|x| match index.get(x.round().max(0.0) as usize) {
                Some(k) if (x - x.round()).abs() < 1e-6 => k.to_string(),
                _ => String::new(),
            })
            .y_labels(6)
            .light_line_style(TRANSPARENT)
            .y_label_formatter(&|y| match *y <= 100.0 {
                true => format!("{y:.0}"),
                false => String::new(),
            })
            .label_style((FONT, 13))
            .x_desc("scene")
            .y_desc("count right, %")
            .draw()?;
        let bars = [
            ("true boxes", TRUTH_BAR, -0.38),
            ("the detector's boxes", DETECTOR_BAR, 0.02),
        ];
        for (label, colour, off) in bars {
            let style = rgb(colour).filled();
            let detector = colour == DETECTOR_BAR;
            let rects = self.report.scenes.iter().enumerate().map(move |(k, s)| {
                let f = &s.figures;
                let v = 100.0
                    * if detector {
                        f.detector.count_share
                    } else {
                        f.truth.count_share
                    };
                Rectangle::new([(k as f64 + off, 0.0), (k as f64 + off + 0.36, v)], style)
            });
            chart
                .draw_series(rects)?
                .label(label)
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], style));
        }
        draw_legend(&mut chart)
    }
}

/// Detections of a scene at the AP floor, for tests: how many boxes were scored.
pub fn scored_boxes(r: &SceneResult) -> usize {
    r.raw.det.len()
}

/// Keys of the per-scene pools, for tests.
pub fn pooled_scenes(r: &SuiteReport) -> HashMap<String, usize> {
    let mut m: HashMap<String, usize> = r
        .by_movement
        .iter()
        .map(|(k, f)| (k.clone(), f.scenes))
        .collect();
    m.insert("all".into(), r.all.scenes);
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_detections_key_follows_what_changes_boxes_not_threads_or_the_model_s_path() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (a, b) = (dir.path().join("a.onnx"), dir.path().join("b.onnx"));
        std::fs::write(&a, b"model bytes").expect("write");
        std::fs::write(&b, b"model bytes").expect("write");
        let cfg =
            DeploymentConfig::parse("[[drone]]\nid = 0\nstart = [0.0, 0.0, 10.0]\n", "one.toml")
                .expect("a one-drone config");
        let d = detector::DetectorConfig {
            model: a.clone(),
            ..Default::default()
        };
        let key = |d: &detector::DetectorConfig| detections_key(&cfg, d, 1.0 / 30.0).expect("key");
        let k = key(&d);
        let same = [
            detector::DetectorConfig {
                model: b.clone(),
                ..d.clone()
            },
            detector::DetectorConfig {
                intra_threads: 7,
                ..d.clone()
            },
            detector::DetectorConfig {
                intra_spinning: !d.intra_spinning,
                ..d.clone()
            },
        ];
        for o in &same {
            assert_eq!(key(o), k, "{o:?}");
        }
        std::fs::write(&b, b"other bytes").expect("write");
        let other = [
            detector::DetectorConfig {
                model: b.clone(),
                ..d.clone()
            },
            detector::DetectorConfig {
                conf_threshold: 0.3,
                ..d.clone()
            },
        ];
        for o in &other {
            assert_ne!(key(o), k, "{o:?}");
        }
        assert_ne!(detections_key(&cfg, &d, 1.0 / 15.0).expect("key"), k);
    }

    fn det(x: f32, h: f32, score: f32) -> Detection {
        Detection {
            bbox: BoxPx::new(x, 0.0, x + 5.0, h),
            score,
            class_id: 0,
        }
    }

    #[test]
    fn boxes_are_matched_once_by_score_and_short_ones_are_ignored_for_the_tall_figure() {
        let gt = [
            BoxPx::new(0.0, 0.0, 5.0, 20.0),
            BoxPx::new(100.0, 0.0, 105.0, 8.0),
        ];
        let dets = [
            det(0.0, 20.0, 0.6),   // the tall person
            det(0.5, 20.0, 0.9),   // the tall person, higher score: takes it first
            det(100.0, 8.0, 0.7),  // the short person
            det(200.0, 8.0, 0.8),  // nobody, short
            det(300.0, 30.0, 0.3), // nobody, tall
        ];
        let mut out = Vec::new();
        score_image(
            &gt,
            &[],
            &dets,
            &|b: &BoxPx| b.height() >= TALL_PX,
            &mut out,
        );
        let by_score: Vec<(f32, bool, Option<bool>)> =
            out.iter().map(|s| (s.score, s.tp_all, s.tall)).collect();
        assert_eq!(
            by_score,
            vec![
                (0.9, true, Some(true)),
                (0.8, false, None),
                (0.7, true, None),
                (0.6, false, Some(false)),
                (0.3, false, Some(false)),
            ]
        );
        let all = detection_figures(&out, 2, 0.5, false);
        // Ranked: TP, FP, TP, FP, FP: precision 1 at recall 0.5, 2/3 at recall 1.
        assert!((all.ap50 - (0.5 + 0.5 * 2.0 / 3.0)).abs() < 1e-9, "{all:?}");
        assert_eq!((all.recall, all.precision), (1.0, 0.5));
        let tall = detection_figures(&out, 1, 0.5, true);
        assert_eq!((tall.ap50, tall.recall, tall.precision), (1.0, 1.0, 0.5));
    }

    #[test]
    fn a_box_on_a_person_under_the_label_rule_is_neither_found_nor_false() {
        let gt = [BoxPx::new(0.0, 0.0, 5.0, 20.0)];
        let hidden = [BoxPx::new(50.0, 0.0, 55.0, 20.0)];
        let dets = [
            det(0.0, 20.0, 0.9),  // the labelled person
            det(50.0, 20.0, 0.8), // the mostly hidden one: left out
            det(90.0, 20.0, 0.7), // nobody: false
        ];
        let mut out = Vec::new();
        score_image(
            &gt,
            &hidden,
            &dets,
            &|b: &BoxPx| b.height() >= TALL_PX,
            &mut out,
        );
        let kept: Vec<(f32, bool)> = out.iter().map(|s| (s.score, s.tp_all)).collect();
        assert_eq!(kept, vec![(0.9, true), (0.7, false)]);
        // A truth box is matched before an ignored one of the same place.
        let mut out = Vec::new();
        score_image(
            &gt,
            &gt,
            &dets[..1],
            &|b: &BoxPx| b.height() >= TALL_PX,
            &mut out,
        );
        assert_eq!(out.len(), 1);
        assert!(out[0].tp_all);
    }
}
