//! Localization error against simulator truth (the paper's section 4.3): each target is
//! matched to a sim-truth actor through the truth boxes of its drone and frame (the truth
//! box with the largest IoU with the target's box), and its error is the horizontal
//! distance between the target and the actor's feet. Reported: mean, geometric mean,
//! median, max, the paper's bins (< 0.3, 0.3-0.6, 0.6-0.9, 0.9-1.2 m, and beyond) and a
//! histogram PNG.
//!
//! [`run_sim`] does a whole simulated run in process: simulator truth boxes -> a `tracks`
//! message -> [`localizer::Localizer`] -> errors against the actors of the same
//! [`SimTruth`]. It measures two things separately:
//! - **foot points**: each visible actor's true foot point projected with
//!   [`CameraInfo::project`] and localized back; this is the geometry alone and must be
//!   numerically zero;
//! - **truth boxes**: the foot pixel of the truth box as the localizer takes it from any
//!   box (`[localizer] foot_point`: the paper's bottom-centre, or by default where the
//!   image of the vertical through the box centre meets the bottom edge). That is on the
//!   lowest visible pixel row of the figure (its lower pixel edge), not the foot point:
//!   the figure's legs have depth, so the lowest image point is the near side of the feet,
//!   and the row is quantised to whole pixels (on the ground a pixel spans about
//!   `range / (f cos(incidence))` along the view); with the bottom-centre the figure's lean
//!   adds to it. Its error is small but not zero.
//! - **detector boxes** (with a [`FrameDetector`]): the same for the boxes a detector finds
//!   in the rendered frames.
//!
//! [`CameraInfo::project`]: ipc_types::CameraInfo::project

use std::fmt;
use std::path::Path;

use ipc_types::config::DeploymentConfig;
use ipc_types::{
    BoxPx, CameraInfo, Origin, Pose, SimTruth, Stage, Targets, Track, TrackState, Tracks, TruthBox,
};
use localizer::{Localizer, Settings, foot_pixel, localize_pixel};
use nalgebra::Point3;
use plotters::coord::Shift;
use plotters::prelude::*;
use sim::{SimError, Simulator};
use tracker::{DroneTracker, FollowMode, ServiceSettings};

use crate::plot::{DrawError, FONT, Figure, PlotError, draw_legend, rgb, write_png, write_svg};

/// Upper edges of the paper's bins, metres; a fifth bin holds the rest.
pub const BIN_EDGES: [f64; 4] = [0.3, 0.6, 0.9, 1.2];

/// Errors below this count as this in the geometric mean (a zero would make it zero).
pub const GEOMETRIC_FLOOR_M: f64 = 1e-9;

/// Summary of a set of errors, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorStats {
    pub n: usize,
    pub mean: f64,
    pub geometric_mean: f64,
    pub median: f64,
    pub max: f64,
    /// Counts in `[0, 0.3)`, `[0.3, 0.6)`, `[0.6, 0.9)`, `[0.9, 1.2)`, `[1.2, inf)`.
    pub bins: [usize; 5],
}

impl ErrorStats {
    /// `None` for no errors; non-finite errors are not expected and are ignored.
    pub fn of(errors: &[f64]) -> Option<Self> {
        let mut e: Vec<f64> = errors.iter().copied().filter(|v| v.is_finite()).collect();
        if e.is_empty() {
            return None;
        }
        e.sort_by(f64::total_cmp);
        let n = e.len();
        let mean = e.iter().sum::<f64>() / n as f64;
        let geometric_mean =
            (e.iter().map(|v| v.max(GEOMETRIC_FLOOR_M).ln()).sum::<f64>() / n as f64).exp();
        let median = if n % 2 == 1 {
            e[n / 2]
        } else {
            0.5 * (e[n / 2 - 1] + e[n / 2])
        };
        let mut bins = [0usize; 5];
        for v in &e {
            bins[BIN_EDGES.iter().position(|edge| v < edge).unwrap_or(4)] += 1;
        }
        Some(Self {
            n,
            mean,
            geometric_mean,
            median,
            max: e[n - 1],
            bins,
        })
    }

    /// Share of the errors in bin `i`.
    pub fn fraction(&self, i: usize) -> f64 {
        self.bins[i] as f64 / self.n as f64
    }
}

/// Metres with four decimals, or in scientific notation below a millimetre.
fn metres(v: f64) -> String {
    if v != 0.0 && v.abs() < 1e-3 {
        format!("{v:.2e}")
    } else {
        format!("{v:.4}")
    }
}

impl fmt::Display for ErrorStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "n {} mean {} m, geometric mean {} m, median {} m, max {} m; \
             <0.3 {:.1} %, 0.3-0.6 {:.1} %, 0.6-0.9 {:.1} %, 0.9-1.2 {:.1} %, >=1.2 {:.1} %",
            self.n,
            metres(self.mean),
            metres(self.geometric_mean),
            metres(self.median),
            metres(self.max),
            100.0 * self.fraction(0),
            100.0 * self.fraction(1),
            100.0 * self.fraction(2),
            100.0 * self.fraction(3),
            100.0 * self.fraction(4)
        )
    }
}

/// A target matched to an actor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Matched {
    pub track_id: u64,
    pub actor_id: u32,
    pub iou: f32,
    /// Horizontal distance from the actor's feet, metres.
    pub error_m: f64,
}

/// Outcome of matching one `targets` message.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MatchResult {
    pub matched: Vec<Matched>,
    /// Targets whose box overlaps no truth box by `min_iou`.
    pub unmatched: usize,
}

/// One drone's frame as the evaluation needs it: the actors' feet, the drone's truth boxes
/// and the localizer's targets. One JSON object a line in a records file (what
/// `skyweave-eval localize --records` reads and `--write-records` or a recorder writes):
///
/// ```json
/// {"drone": 0, "seq": 12, "actors": [{"id": 3, "x": 1.5, "y": -2.0}],
///  "truth_boxes": [{"actor_id": 3, "bbox": [x1, y1, x2, y2]}],
///  "targets": [{"track_id": 7, "x": 1.4, "y": -2.1, "bbox": [x1, y1, x2, y2]}]}
/// ```
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Record {
    pub drone: u32,
    pub seq: u64,
    pub actors: Vec<RecordActor>,
    pub truth_boxes: Vec<RecordBox>,
    pub targets: Vec<RecordTarget>,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordActor {
    pub id: u32,
    pub x: f64,
    pub y: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordBox {
    pub actor_id: u32,
    pub bbox: [f32; 4],
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordTarget {
    pub track_id: u64,
    pub x: f64,
    pub y: f64,
    pub bbox: [f32; 4],
}

fn corners(b: &BoxPx) -> [f32; 4] {
    [b.x1, b.y1, b.x2, b.y2]
}

fn from_corners(c: &[f32; 4]) -> BoxPx {
    BoxPx::new(c[0], c[1], c[2], c[3])
}

impl Record {
    /// The record of `targets` with the truth of its frame; `None` when `truth` is of
    /// another frame or has no entry for the drone.
    pub fn from_messages(targets: &Targets, truth: &SimTruth) -> Option<Record> {
        if truth.seq != targets.origin.seq {
            return None;
        }
        let d = truth
            .drones
            .iter()
            .find(|d| d.drone == targets.origin.drone)?;
        Some(Record {
            drone: targets.origin.drone,
            seq: targets.origin.seq,
            actors: truth
                .actors
                .iter()
                .map(|a| RecordActor {
                    id: a.id,
                    x: a.x,
                    y: a.y,
                })
                .collect(),
            truth_boxes: d
                .boxes
                .iter()
                .map(|b| RecordBox {
                    actor_id: b.actor_id,
                    bbox: corners(&b.bbox),
                })
                .collect(),
            targets: targets
                .targets
                .iter()
                .map(|t| RecordTarget {
                    track_id: t.track_id,
                    x: t.x,
                    y: t.y,
                    bbox: corners(&t.bbox),
                })
                .collect(),
        })
    }

    /// Matches each target to the actor whose truth box overlaps its box most, if by at
    /// least `min_iou`.
    pub fn matches(&self, min_iou: f32) -> MatchResult {
        let mut r = MatchResult::default();
        for t in &self.targets {
            let tb = from_corners(&t.bbox);
            let best = self
                .truth_boxes
                .iter()
                .map(|b| (b, from_corners(&b.bbox).iou(&tb)))
                .filter(|(_, iou)| *iou >= min_iou)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let actor = best.and_then(|(b, iou)| {
                self.actors
                    .iter()
                    .find(|a| a.id == b.actor_id)
                    .map(|a| (a, iou))
            });
            match actor {
                Some((a, iou)) => r.matched.push(Matched {
                    track_id: t.track_id,
                    actor_id: a.id,
                    iou,
                    error_m: (t.x - a.x).hypot(t.y - a.y),
                }),
                None => r.unmatched += 1,
            }
        }
        r
    }
}

/// Reads a records file: the records, and `line N: problem` for each malformed line
/// (skipped). Blank lines are ignored.
pub fn read_records(input: impl std::io::BufRead) -> std::io::Result<(Vec<Record>, Vec<String>)> {
    let (mut records, mut bad) = (Vec::new(), Vec::new());
    for (i, line) in input.lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<Record>(&line) {
            Ok(r) => records.push(r),
            Err(e) => bad.push(format!("line {}: {e}", i + 1)),
        }
    }
    Ok((records, bad))
}

/// Matches each target of `targets` to the actor whose truth box (drone and frame of the
/// message) overlaps its box most, if by at least `min_iou`. A `truth` of another frame
/// matches nothing (every target unmatched).
pub fn match_targets(targets: &Targets, truth: &SimTruth, min_iou: f32) -> MatchResult {
    match Record::from_messages(targets, truth) {
        Some(r) => r.matches(min_iou),
        None => MatchResult {
            matched: Vec::new(),
            unmatched: targets.targets.len(),
        },
    }
}

/// Options of [`run_sim`].
#[derive(Debug, Clone)]
pub struct SimRunOptions {
    pub steps: u64,
    pub dt_s: f64,
    /// Only truth boxes at least this visible (and not cut by the frame edge or an
    /// occluder at their bottom row) become tracks: the foot point must be in the picture.
    pub min_visible: f32,
    /// Drones to use (empty = all).
    pub drones: Vec<u32>,
    /// Smallest IoU of a target's box with a truth box to match.
    pub min_iou: f32,
    /// Keep every frame's [`Record`] in [`SimRun::records`].
    pub keep_records: bool,
    /// With a detector: pass each drone's detections through the per-drone tracker with
    /// this preset first (as the pipeline does) and localize the confirmed tracks matched
    /// in the frame (their Kalman-filtered boxes) instead of the raw detections.
    pub track_detections: Option<tracker::Preset>,
}

impl Default for SimRunOptions {
    fn default() -> Self {
        Self {
            steps: 150,
            dt_s: 1.0 / 30.0,
            min_visible: 0.95,
            drones: Vec::new(),
            min_iou: 0.5,
            keep_records: false,
            track_detections: None,
        }
    }
}

/// A detector over the simulator's rendered frames (see
/// [`crate::detector_boxes::DetectorBoxes`]): renders every drone of the current step and
/// returns each drone's detections, in drone index order.
pub trait FrameDetector {
    fn detect(&mut self, sim: &mut Simulator) -> Result<Vec<Vec<ipc_types::Detection>>, String>;
}

/// What a simulated run measured.
#[derive(Debug, Clone, Default)]
pub struct SimRun {
    /// Errors of the detector boxes' foot pixels (a run with a [`FrameDetector`]), each
    /// detection matched to the actor whose truth box it overlaps most (IoU >=
    /// `min_iou`), metres.
    pub detector_errors: Vec<f64>,
    /// The part of [`detector_errors`](Self::detector_errors) whose actor's truth box is
    /// usable (feet in the picture, not occluded): what the ray through the box bottom can
    /// get right at all.
    pub detector_errors_feet_visible: Vec<f64>,
    /// Detections in all (with a detector).
    pub detections: usize,
    /// Detections that matched no actor (false positives at `min_iou`).
    pub detector_unmatched: usize,
    /// Errors of the truth boxes' foot pixels, metres.
    pub truth_box_errors: Vec<f64>,
    /// Errors of the exact projected foot points, metres.
    pub foot_point_errors: Vec<f64>,
    /// Errors of the foot pixels of the [`figure_box`] estimates, metres: the error a
    /// tight box of the figure is expected to have.
    pub figure_box_errors: Vec<f64>,
    /// Per truth box, distance between its target and the [`figure_box`] estimate's
    /// ground point, metres: what the estimate does not explain.
    pub residuals: Vec<f64>,
    /// Truth boxes left out (occluded, cut by the frame edge, too little visible).
    pub skipped_boxes: usize,
    /// Tracks the localizer refused (horizon, grazing).
    pub refused: usize,
    /// Targets that matched no actor.
    pub unmatched: usize,
    /// Messages the localizer rejected (not expected).
    pub rejected_messages: usize,
    /// Every frame's record, with [`SimRunOptions::keep_records`].
    pub records: Vec<Record>,
}

/// The box that the simulator's figure of a person (`height`, `width`, facing `heading`,
/// feet at `(x, y)` on the plane `z = ground_z`) projects to, from points on the surfaces
/// of its parts: two legs, torso, two arms and head, spheroids with the proportions of
/// the `sim` crate's renderer (`actor_parts`). It estimates where a tight box of the figure lies
/// without rendering: with it the truth-box error splits into what any tight box has (a
/// tall figure seen off-centre by a tilted camera leans in the image, so the box's centre
/// column is not the feet's column) and the rest (pixel quantisation, occlusion details).
#[allow(clippy::too_many_arguments)]
pub fn figure_box(
    camera: &CameraInfo,
    pose: &Pose,
    x: f64,
    y: f64,
    ground_z: f64,
    height: f64,
    width: f64,
    heading: f64,
) -> Option<BoxPx> {
    let (hh, s) = (height, width / 0.45);
    let left = [-heading.sin(), heading.cos()];
    let leg = 0.47 * hh;
    let head_h = 0.115 * hh / 1.75;
    // (sideways offset, centre height, horizontal radius, vertical half-height)
    let parts = [
        (-0.09 * s, leg / 2.0, 0.075 * s, leg / 2.0 + 0.02),
        (0.09 * s, leg / 2.0, 0.075 * s, leg / 2.0 + 0.02),
        (0.0, 0.66 * hh, 0.15 * s, 0.20 * hh),
        (-0.175 * s, 0.645 * hh, 0.05 * s, 0.17 * hh),
        (0.175 * s, 0.645 * hh, 0.05 * s, 0.17 * hh),
        (0.0, hh - head_h, 0.09 * s, head_h),
    ];
    let r = camera.world_from_camera(pose);
    let mut b: Option<BoxPx> = None;
    for (side, zc, rh, hv) in parts {
        let c = [x + left[0] * side, y + left[1] * side, ground_z + zc];
        for i in 0..=24 {
            let el = -std::f64::consts::FRAC_PI_2 + i as f64 * std::f64::consts::PI / 24.0;
            for k in 0..48 {
                let az = k as f64 * std::f64::consts::TAU / 48.0;
                let p = Point3::new(
                    c[0] + rh * el.cos() * az.cos(),
                    c[1] + rh * el.cos() * az.sin(),
                    c[2] + hv * el.sin(),
                );
                let (u, v, _) = camera.project_with(&r, pose, &p)?;
                let (u, v) = (u as f32, v as f32);
                b = Some(match b {
                    None => BoxPx::new(u, v, u, v),
                    Some(b) => BoxPx::new(b.x1.min(u), b.y1.min(v), b.x2.max(u), b.y2.max(v)),
                });
            }
        }
    }
    b
}

/// Whether a truth box's bottom-centre is the figure's own lowest pixel: enough of the
/// actor visible, and neither an occluder nor the frame edge cutting its bottom row.
fn usable(b: &TruthBox, width: u32, height: u32, min_visible: f32) -> bool {
    b.visible_fraction >= min_visible
        && b.bbox == b.full_bbox
        && b.bbox.is_valid()
        && b.bbox.x1 > 0.0
        && b.bbox.y1 > 0.0
        && b.bbox.x2 < width as f32
        && b.bbox.y2 < height as f32
}

/// Runs the simulator of `cfg` for `opts.steps` steps and localizes every usable truth
/// box of every (chosen) drone with `localizer` (the `[localizer]` section of `cfg`, or
/// settings of its own).
pub fn run_sim(
    cfg: &DeploymentConfig,
    localizer: &Settings,
    opts: &SimRunOptions,
) -> Result<SimRun, SimRunError> {
    run_sim_with(cfg, localizer, opts, None)
}

#[derive(Debug, thiserror::Error)]
pub enum SimRunError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("step {step}: {detail}")]
    Detector { step: u64, detail: String },
}

/// [`run_sim`], and with `detector` also the detector's boxes of every rendered frame
/// localized and matched ([`SimRun::detector_errors`]).
pub fn run_sim_with(
    cfg: &DeploymentConfig,
    localizer: &Settings,
    opts: &SimRunOptions,
    mut detector: Option<&mut dyn FrameDetector>,
) -> Result<SimRun, SimRunError> {
    let mut sim = Simulator::new(cfg)?;
    let settings = *localizer;
    let mut trackers: Vec<Option<DroneTracker>> = Vec::new();
    let mut truth: Box<SimTruth> = Box::default();
    let mut tracks: Box<Tracks> = Box::default();
    let mut targets: Box<Targets> = Box::default();
    let mut out = SimRun::default();
    for step in 0..opts.steps {
        sim.step(opts.dt_s);
        let detections = match detector.as_deref_mut() {
            Some(d) => Some(
                d.detect(&mut sim)
                    .map_err(|detail| SimRunError::Detector { step, detail })?,
            ),
            None => None,
        };
        sim.fill_truth(&mut truth);
        for i in 0..sim.drone_count() {
            let drone = sim.drone_id(i);
            if !opts.drones.is_empty() && !opts.drones.contains(&drone) {
                continue;
            }
            let camera = sim.camera(i);
            let Some(dt) = truth.drones.iter().find(|d| d.drone == drone) else {
                continue;
            };
            let pose = dt.pose;
            *tracks = Tracks {
                origin: Origin {
                    drone,
                    _reserved: 0,
                    seq: truth.seq,
                    capture_ns: 0,
                    pose,
                    camera,
                },
                ..Default::default()
            };
            tracks.trace.stamp(Stage::TrackerSend, 1);
            for b in dt.boxes.iter() {
                if !usable(b, camera.width, camera.height, opts.min_visible) {
                    out.skipped_boxes += 1;
                    continue;
                }
                tracks.tracks.push(Track {
                    id: b.actor_id as u64 + 1,
                    bbox: b.bbox,
                    score: 1.0,
                    state: TrackState::Confirmed as u32,
                    ..Default::default()
                });
                // The geometry alone: the actor's exact foot point, projected and back.
                if let Some(a) = truth.actors.iter().find(|a| a.id == b.actor_id) {
                    let feet = Point3::new(a.x, a.y, settings.ground_z);
                    if let Some((u, v, _)) = camera.project(&pose, &feet)
                        && let Ok(fix) = localize_pixel(&camera, &pose, u, v, &settings)
                    {
                        out.foot_point_errors.push((fix.x - a.x).hypot(fix.y - a.y));
                    }
                    let (tu, tv) = foot_pixel(&camera, &pose, &b.bbox, settings.foot_point);
                    if let Some(fb) = figure_box(
                        &camera,
                        &pose,
                        a.x,
                        a.y,
                        settings.ground_z,
                        a.height,
                        a.width,
                        a.vy.atan2(a.vx),
                    ) && let (fu, fv) = foot_pixel(&camera, &pose, &fb, settings.foot_point)
                        && let Ok(f) = localize_pixel(&camera, &pose, fu, fv, &settings)
                        && let Ok(t) = localize_pixel(&camera, &pose, tu, tv, &settings)
                    {
                        out.figure_box_errors.push((f.x - a.x).hypot(f.y - a.y));
                        out.residuals.push((f.x - t.x).hypot(f.y - t.y));
                    }
                }
            }
            let loc = Localizer::new(drone, settings);
            match loc.process(&tracks, &mut targets) {
                Ok(p) => {
                    out.refused += (p.horizon + p.grazing) as usize;
                    let Some(rec) = Record::from_messages(&targets, &truth) else {
                        out.unmatched += targets.targets.len();
                        continue;
                    };
                    let m = rec.matches(opts.min_iou);
                    out.unmatched += m.unmatched;
                    out.truth_box_errors
                        .extend(m.matched.iter().map(|m| m.error_m));
                    if opts.keep_records {
                        out.records.push(rec);
                    }
                }
                Err(_) => out.rejected_messages += 1,
            }
            if let Some(dets) = detections.as_ref().and_then(|d| d.get(i)) {
                let mut origin = tracks.origin;
                origin.capture_ns = (step as f64 * opts.dt_s * 1e9) as u64;
                let boxes = match opts.track_detections {
                    Some(preset) => {
                        trackers.resize_with(sim.drone_count(), || None);
                        let t = trackers[i].get_or_insert_with(|| {
                            DroneTracker::new(ServiceSettings {
                                drone,
                                preset,
                                follow: FollowMode::None,
                                nominal_dt_s: opts.dt_s,
                                frame_w: camera.width,
                                frame_h: camera.height,
                                started_ns: 0,
                            })
                        });
                        tracked_boxes(t, dets, &origin)
                    }
                    None => dets.clone(),
                };
                localize_detections(&boxes, &loc, &origin, &truth, opts, &mut out);
            }
        }
    }
    Ok(out)
}

/// The boxes of the confirmed tracks that `tracker` matched in this frame, as detections.
fn tracked_boxes(
    tracker: &mut DroneTracker,
    dets: &[ipc_types::Detection],
    origin: &Origin,
) -> Vec<ipc_types::Detection> {
    let mut msg: Box<ipc_types::Detections> = Box::default();
    let mut tracks: Box<Tracks> = Box::default();
    msg.origin = *origin;
    for d in dets {
        msg.detections.push(*d);
    }
    if tracker.process(&msg, &mut tracks).is_err() {
        return Vec::new();
    }
    tracks
        .tracks
        .iter()
        .filter(|t| t.state == TrackState::Confirmed as u32 && t.frames_since_update == 0)
        .map(|t| ipc_types::Detection {
            bbox: t.bbox,
            score: t.score,
            class_id: t.class_id,
        })
        .collect()
}

/// Localizes one drone's detections (as confirmed tracks) and matches them to the actors.
fn localize_detections(
    dets: &[ipc_types::Detection],
    loc: &Localizer,
    origin: &Origin,
    truth: &SimTruth,
    opts: &SimRunOptions,
    out: &mut SimRun,
) {
    let mut tracks: Box<Tracks> = Box::default();
    let mut targets: Box<Targets> = Box::default();
    tracks.origin = *origin;
    tracks.trace.stamp(Stage::TrackerSend, 1);
    for (k, d) in dets.iter().enumerate() {
        tracks.tracks.push(Track {
            id: k as u64 + 1,
            bbox: d.bbox,
            score: d.score,
            state: TrackState::Confirmed as u32,
            ..Default::default()
        });
    }
    out.detections += dets.len();
    let Ok(p) = loc.process(&tracks, &mut targets) else {
        out.rejected_messages += 1;
        return;
    };
    out.refused += (p.horizon + p.grazing) as usize;
    let Some(rec) = Record::from_messages(&targets, truth) else {
        out.detector_unmatched += targets.targets.len();
        return;
    };
    let m = rec.matches(opts.min_iou);
    out.detector_unmatched += m.unmatched;
    let (w, h) = (origin.camera.width, origin.camera.height);
    let boxes = truth
        .drones
        .iter()
        .find(|d| d.drone == origin.drone)
        .map(|d| d.boxes.as_slice())
        .unwrap_or(&[]);
    for mt in &m.matched {
        out.detector_errors.push(mt.error_m);
        if boxes
            .iter()
            .any(|b| b.actor_id == mt.actor_id && usable(b, w, h, opts.min_visible))
        {
            out.detector_errors_feet_visible.push(mt.error_m);
        }
    }
}

/// Colour of the histogram's bars.
pub const BAR: [u8; 3] = [60, 110, 190];

/// Colour of the paper's bin edges in the histogram.
pub const BIN_EDGE: [u8; 3] = [128, 128, 128];

/// The histogram of a set of errors: `bins` bars from 0 to `max_m` (the last bar also holds
/// everything beyond), with the paper's bin edges as grey lines where they fall in range.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    counts: Vec<usize>,
    max_m: f64,
}

impl Histogram {
    /// Non-finite errors are left out; `bins` is at least 1.
    pub fn new(errors: &[f64], bins: usize, max_m: f64) -> Self {
        let bins = bins.max(1);
        let mut counts = vec![0usize; bins];
        for &e in errors.iter().filter(|e| e.is_finite()) {
            let k = ((e / max_m) * bins as f64).floor();
            let k = if k.is_nan() || k < 0.0 {
                0
            } else {
                (k as usize).min(bins - 1)
            };
            counts[k] += 1;
        }
        Self { counts, max_m }
    }

    /// Errors per bar.
    pub fn counts(&self) -> &[usize] {
        &self.counts
    }
}

impl Figure for Histogram {
    fn size(&self) -> (u32, u32) {
        (640, 360)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError<DB>> {
        root.fill(&WHITE)?;
        let n: usize = self.counts.iter().sum();
        let top = self.counts.iter().copied().max().unwrap_or(0).max(1);
        let mut chart = ChartBuilder::on(root)
            .caption(format!("localization error, {n} targets"), (FONT, 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..self.max_m, 0..top + top.div_ceil(10))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(rgb([230, 230, 230]))
            .label_style((FONT, 13))
            .x_desc("horizontal distance to the actor's feet, m")
            .y_desc("targets")
            .draw()?;
        let edges = BIN_EDGES.iter().filter(|&&e| e < self.max_m);
        chart
            .draw_series(edges.map(|&e| PathElement::new([(e, 0), (e, top)], rgb(BIN_EDGE))))?
            .label("the paper's bin edges")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], rgb(BIN_EDGE)));
        let w = self.max_m / self.counts.len() as f64;
        let bars = self.counts.iter().enumerate().map(|(k, &c)| {
            let mut bar = Rectangle::new(
                [(k as f64 * w, 0), ((k + 1) as f64 * w, c)],
                rgb(BAR).filled(),
            );
            bar.set_margin(0, 0, 0, 1);
            bar
        });
        chart
            .draw_series(bars)?
            .label(format!("errors, {} bars of {:.3} m", self.counts.len(), w))
            .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], rgb(BAR).filled()));
        draw_legend(&mut chart)
    }
}

/// Writes the [`Histogram`] of `errors` as a PNG.
pub fn histogram_png(
    errors: &[f64],
    bins: usize,
    max_m: f64,
    path: &Path,
) -> Result<(), PlotError> {
    write_png(&Histogram::new(errors, bins, max_m), path)
}

/// Writes the [`Histogram`] of `errors` as an SVG.
pub fn histogram_svg(
    errors: &[f64],
    bins: usize,
    max_m: f64,
    path: &Path,
) -> Result<(), PlotError> {
    write_svg(&Histogram::new(errors, bins, max_m), path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{ActorTruth, BoxPx, DroneTruth, Target};

    #[test]
    fn stats_by_hand() {
        let s = ErrorStats::of(&[0.1, 0.4, 0.2, 1.0, 2.0]).unwrap();
        assert_eq!(s.n, 5);
        assert!((s.mean - 0.74).abs() < 1e-12);
        assert_eq!(s.median, 0.4);
        assert_eq!(s.max, 2.0);
        let g = (0.1f64 * 0.4 * 0.2 * 1.0 * 2.0).powf(0.2);
        assert!((s.geometric_mean - g).abs() < 1e-12);
        assert_eq!(s.bins, [2, 1, 0, 1, 1]);
        let even = ErrorStats::of(&[0.3, 0.1, 0.6, 0.9]).unwrap();
        assert!((even.median - 0.45).abs() < 1e-12);
        // Bin edges belong to the bin above.
        assert_eq!(even.bins, [1, 1, 1, 1, 0]);
        assert!(ErrorStats::of(&[]).is_none());
    }

    #[test]
    fn targets_match_the_actor_of_the_best_overlapping_truth_box_of_their_frame() {
        let mut truth = SimTruth {
            seq: 7,
            ..Default::default()
        };
        truth.actors.push(ActorTruth {
            id: 3,
            x: 1.0,
            y: 2.0,
            ..Default::default()
        });
        truth.actors.push(ActorTruth {
            id: 5,
            x: -4.0,
            y: 0.0,
            ..Default::default()
        });
        let mut d = DroneTruth {
            drone: 1,
            ..Default::default()
        };
        for (id, b) in [
            (3, BoxPx::new(0.0, 0.0, 10.0, 20.0)),
            (5, BoxPx::new(8.0, 0.0, 18.0, 20.0)),
        ] {
            d.boxes.push(TruthBox {
                actor_id: id,
                visible_fraction: 1.0,
                bbox: b,
                full_bbox: b,
            });
        }
        truth.drones.push(d);
        let mut targets = Targets::default();
        targets.origin.drone = 1;
        targets.origin.seq = 7;
        for (id, x, b) in [
            (1, 1.0, BoxPx::new(1.0, 0.0, 11.0, 20.0)),
            (2, -4.5, BoxPx::new(8.0, 1.0, 18.0, 21.0)),
            (3, 0.0, BoxPx::new(100.0, 0.0, 110.0, 20.0)),
        ] {
            targets.targets.push(Target {
                track_id: id,
                x,
                y: if id == 1 { 2.3 } else { 0.0 },
                bbox: b,
                ..Default::default()
            });
        }
        let r = match_targets(&targets, &truth, 0.5);
        assert_eq!(r.unmatched, 1);
        assert_eq!(r.matched.len(), 2);
        assert_eq!((r.matched[0].track_id, r.matched[0].actor_id), (1, 3));
        assert!((r.matched[0].error_m - 0.3).abs() < 1e-12);
        assert_eq!((r.matched[1].track_id, r.matched[1].actor_id), (2, 5));
        assert!((r.matched[1].error_m - 0.5).abs() < 1e-12);
        // Another frame's truth matches nothing.
        truth.seq = 8;
        let r = match_targets(&targets, &truth, 0.5);
        assert_eq!((r.matched.len(), r.unmatched), (0, 3));
    }

    #[test]
    fn records_round_trip_through_json_lines_and_bad_lines_are_reported() {
        let rec = Record {
            drone: 2,
            seq: 9,
            actors: vec![RecordActor {
                id: 1,
                x: 0.5,
                y: -1.0,
            }],
            truth_boxes: vec![RecordBox {
                actor_id: 1,
                bbox: [10.0, 10.0, 20.0, 40.0],
            }],
            targets: vec![RecordTarget {
                track_id: 4,
                x: 0.5,
                y: -0.6,
                bbox: [11.0, 10.0, 21.0, 40.0],
            }],
        };
        let text = format!(
            "{}\n\n{{\"drone\": 1}}\n{}\n",
            serde_json::to_string(&rec).unwrap(),
            serde_json::to_string(&rec).unwrap()
        );
        let (recs, bad) = read_records(text.as_bytes()).unwrap();
        assert_eq!(recs, vec![rec.clone(), rec.clone()]);
        assert_eq!(bad.len(), 1);
        assert!(bad[0].starts_with("line 3:"), "{bad:?}");
        let m = rec.matches(0.5);
        assert_eq!(m.unmatched, 0);
        assert!((m.matched[0].error_m - 0.4).abs() < 1e-12);
    }

    #[test]
    fn histogram_bars_count_errors_and_the_last_holds_the_rest() {
        let h = Histogram::new(&[0.05, 0.1, 0.1, 0.5, 3.0, -0.2, f64::NAN], 12, 1.2);
        // Bars of 0.1 m: an edge belongs to the bar above, negatives to the first, 3.0 m to
        // the last, NaN to none.
        assert_eq!(h.counts(), [2, 2, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1]);
        assert_eq!(Histogram::new(&[0.4], 0, 1.0).counts(), [1]);
    }

    #[test]
    fn histogram_is_a_png_of_bars_and_an_svg() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.png");
        histogram_png(&[0.05, 0.1, 0.1, 0.5, 3.0], 12, 1.2, &p).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (640, 360));
        let blue = img.pixels().filter(|p| p.0 == BAR).count();
        assert!(blue > 1000, "{blue}");
        // Bar 0 holds one error, bar 1 two: the second is twice as tall (bar pixels of the
        // first column of each; the bars are apart by a white column).
        let column = |x: u32| (0..360).filter(|&y| img.get_pixel(x, y).0 == BAR).count();
        let first_x = (0..640).find(|&x| column(x) > 0).unwrap();
        let gap = (first_x..640).find(|&x| column(x) == 0).unwrap();
        let (one, two) = (column(first_x), column(gap + 1));
        assert!(two.abs_diff(2 * one) <= 2, "{one} vs {two}");
        let svg = dir.path().join("h.svg");
        histogram_svg(&[0.05, 0.1, 0.1, 0.5, 3.0], 12, 1.2, &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert_eq!(
            text.matches("fill=\"#3C6EBE\"").count(),
            12 + 1,
            "12 bars and the legend"
        );
        assert!(text.contains("localization error, 5 targets"));
    }
}
