//! The global tracker against simulator truth (the paper's section 4.6), in process:
//! the simulator runs a scenario; each step every drone's targets are made as the fabric
//! would make them; the global tracker ([`global_tracker::Fusion`]) fuses them; its
//! output is scored against the actors.
//!
//! **Inputs** ([`InputMode`]):
//! - `truth`: every actor a camera sees (its truth box at least `min_visible` visible)
//!   becomes a target at the actor's true position, per-drone track id = actor id + 1:
//!   the paper's "no localization error" scenario, the global tracker fed the true
//!   positions;
//! - `boxes`: each camera's visible truth boxes go through the per-drone tracker
//!   ([`tracker::Tracker`], the preset of [`GlobalRunOptions::tracker`], every live track
//!   with its state, as the service publishes them) and the localizer
//!   library ([`localizer::Localizer`]): real per-drone track ids and real localization
//!   error (a tall figure's box foot is not its feet; a partly hidden figure's box is
//!   cut). It stands for the real pipeline without the detector's own misses;
//! - `detector`: the same with the configured detector's boxes on the rendered frames
//!   ([`crate::detector_boxes::DetectorBoxes`]) instead of truth boxes: the whole
//!   pipeline.
//!
//! **Scores**, per step: the estimated count (the tracker's count, see
//! [`global_tracker::GlobalCount`]) against the true count (every actor in the area)
//! and against the actors seen by at least one camera; CLEAR-MOT and identity metrics in
//! world coordinates (an actor and a counted track may pair within `match_m` metres,
//! py-motmetrics' rules through [`crate::mot::Accumulator::update_distances`]).
//!
//! Several [`global_tracker::GlobalConfig`] can run side by side on the same simulated
//! inputs, so the paper's method and the options beyond it are compared on identical data.

use std::path::Path;

use global_tracker::{DroneInput, Fusion, GlobalConfig};
use ipc_types::config::DeploymentConfig;
use ipc_types::{
    Detection, Origin, SimTruth, Stage, Target, Targets, TrackEmbeddings, TrackState, Tracks,
};
use localizer::{Localizer, Settings};
use plotters::coord::Shift;
use plotters::coord::types::{RangedCoordu32, RangedCoordusize};
use plotters::prelude::*;
use sim::{SimError, Simulator};
use tracker::{Preset, Tracker};

use crate::count_errors::{self, ActorView, CountErrors, TrackView};
use crate::global_appearance::{self as ga, CropEmbedder, TruthLooks};
use crate::localize::FrameDetector;
use crate::mot::{Accumulator, MotCounts, MotMetrics};
use crate::plot::{DrawError, FONT, Figure, PlotError, draw_legend, rgb, write_png, write_svg};

/// Why a run stopped.
#[derive(Debug, thiserror::Error)]
pub enum GlobalRunError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Config(#[from] ipc_types::config::ConfigError),
    #[error("input detector needs a detector")]
    NoDetector,
    #[error("detector: {0}")]
    Detector(String),
    #[error("appearance: {0}")]
    Appearance(String),
}

/// Where the targets come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputMode {
    /// True positions of the actors each camera sees.
    Truth,
    /// Truth boxes through the per-drone tracker and the localizer.
    Boxes,
    /// The configured detector's boxes through the per-drone tracker and the localizer.
    Detector,
}

/// Options of [`run_sim`].
#[derive(Debug, Clone)]
pub struct GlobalRunOptions {
    pub steps: u64,
    pub dt_s: f64,
    pub mode: InputMode,
    /// Smallest visible fraction of an actor a camera is taken to detect.
    pub min_visible: f32,
    /// Largest distance at which an actor and a track may pair, metres.
    pub match_m: f64,
    /// The per-drone tracker of the `boxes` and `detector` inputs (the tracker service's
    /// default is [`Preset::Byte`]; the paper's is [`Preset::Paper`]).
    pub tracker: Preset,
}

/// One step of one run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounts {
    /// The tracker's count.
    pub estimated: u32,
    /// Actors in the area.
    pub truth: u32,
    /// Actors seen by at least one camera.
    pub seen: u32,
    /// Targets of all cameras (the sum of their detections).
    pub detections: u32,
    /// Detections if every camera saw every actor.
    pub all_cameras: u32,
}

/// The outcome of one set of settings over a run.
#[derive(Debug, Clone)]
pub struct GlobalRun {
    pub name: String,
    pub frames: Vec<FrameCounts>,
    pub mot: MotCounts,
    /// What the count's error is made of ([`crate::count_errors`], within
    /// [`COUNT_NEAR_M`]).
    pub errors: CountErrors,
}

/// How near a counted track and an actor must be to be taken for each other in
/// [`GlobalRun::errors`], metres (Algorithm 1's radius: farther is another object).
pub const COUNT_NEAR_M: f64 = 2.0;

impl GlobalRun {
    /// Share of steps whose estimated count equals the number of actors in the area.
    pub fn count_share(&self) -> f64 {
        share(&self.frames, |f| f.estimated == f.truth)
    }

    /// Share of steps whose estimated count is above the number of actors in the area.
    pub fn count_share_over(&self) -> f64 {
        share(&self.frames, |f| f.estimated > f.truth)
    }

    /// Share of steps whose estimated count is below the number of actors in the area.
    pub fn count_share_under(&self) -> f64 {
        share(&self.frames, |f| f.estimated < f.truth)
    }

    /// Share of steps whose estimated count equals the actors seen by some camera.
    pub fn count_share_seen(&self) -> f64 {
        share(&self.frames, |f| f.estimated == f.seen)
    }

    pub fn metrics(&self) -> MotMetrics {
        self.mot.metrics()
    }
}

fn share(frames: &[FrameCounts], ok: impl Fn(&FrameCounts) -> bool) -> f64 {
    if frames.is_empty() {
        return 0.0;
    }
    frames.iter().filter(|f| ok(f)).count() as f64 / frames.len() as f64
}

/// What the chain before the global tracker measured over a run of the `boxes` or
/// `detector` input ([`run_sim_scored`]).
#[derive(Debug, Clone, Default)]
pub struct ChainStats {
    /// Each drone's confirmed tracks against its labelled truth boxes
    /// ([`sim::dataset::labelled`], ids = actor ids), IoU at least 0.5, summed over the
    /// drones: the per-drone MOTA and IDF1.
    pub per_drone: MotCounts,
    /// Horizontal distance of every target whose box matches an actor's truth box (IoU at
    /// least 0.5) from the actor's feet, metres: the localization error.
    pub loc_errors: Vec<f64>,
}

/// Per-drone state of the `boxes` input.
struct DronePipe {
    tracker: Tracker,
    localizer: Localizer,
}

/// Runs the simulator of `cfg` for `opts.steps` steps and scores each of `variants`
/// (name, `[global]` settings) on the same inputs, over the ground plane of the scenario's
/// `[localizer]`; `detector` is used by [`InputMode::Detector`].
pub fn run_sim(
    cfg: &DeploymentConfig,
    opts: &GlobalRunOptions,
    variants: &[(String, GlobalConfig)],
    detector: Option<&mut dyn FrameDetector>,
) -> Result<Vec<GlobalRun>, GlobalRunError> {
    run_sim_with_appearance(cfg, opts, variants, detector, None)
}

/// [`run_sim`] with the re-id model on the rendered crops of every detection (or, with the
/// `truth` input, of every visible truth box): the per-drone tracks' appearance goes to
/// the fusion as `drone/{d}/track_embeddings` does (see [`crate::global_appearance`]; only
/// the `deepsort` per-drone preset has it with the `boxes` and `detector` inputs).
pub fn run_sim_with_appearance(
    cfg: &DeploymentConfig,
    opts: &GlobalRunOptions,
    variants: &[(String, GlobalConfig)],
    detector: Option<&mut dyn FrameDetector>,
    appearance: Option<&mut CropEmbedder>,
) -> Result<Vec<GlobalRun>, GlobalRunError> {
    Ok(run_sim_scored(cfg, opts, variants, detector, appearance)?.0)
}

/// [`run_sim_with_appearance`], with what the chain before the global tracker measured
/// (empty for the `truth` input).
pub fn run_sim_scored(
    cfg: &DeploymentConfig,
    opts: &GlobalRunOptions,
    variants: &[(String, GlobalConfig)],
    mut detector: Option<&mut dyn FrameDetector>,
    mut appearance: Option<&mut CropEmbedder>,
) -> Result<(Vec<GlobalRun>, ChainStats), GlobalRunError> {
    let mut chain = ChainStats::default();
    let mut apps: Vec<Box<TrackEmbeddings>> = (cfg.drones.iter()).map(|_| Box::default()).collect();
    let mut truth_looks = TruthLooks::default();
    if opts.mode == InputMode::Detector && detector.is_none() {
        return Err(GlobalRunError::NoDetector);
    }
    let mut sim = Simulator::new(cfg)?;
    let loc_settings: Settings = cfg.section()?;
    let mut pipes: Vec<DronePipe> = (0..sim.drone_count())
        .map(|i| DronePipe {
            tracker: Tracker::from_preset(opts.tracker),
            localizer: Localizer::new(sim.drone_id(i), loc_settings),
        })
        .collect();
    let mut fusions: Vec<Fusion> = (variants.iter())
        .map(|(_, s)| Fusion::new(*s, loc_settings.ground_z))
        .collect();
    let mut accs: Vec<Accumulator> = variants.iter().map(|_| Accumulator::new(0.0)).collect();
    let mut runs: Vec<GlobalRun> = variants
        .iter()
        .map(|(n, _)| GlobalRun {
            name: n.clone(),
            frames: Vec::new(),
            mot: MotCounts::default(),
            errors: CountErrors::default(),
        })
        .collect();
    let mut truth: Box<SimTruth> = Box::default();
    let mut tracks: Box<Tracks> = Box::default();
    let mut per_drone: Vec<Box<Targets>> = (0..sim.drone_count()).map(|_| Box::default()).collect();
    let mut dets: Vec<Detection> = Vec::new();
    let mut confirmed: Box<Targets> = Box::default();
    let mut drone_accs: Vec<Accumulator> = (0..sim.drone_count())
        .map(|_| Accumulator::new(0.5))
        .collect();
    for step in 0..opts.steps {
        sim.step(opts.dt_s);
        sim.fill_truth(&mut truth);
        let detected = match (opts.mode, detector.as_deref_mut()) {
            (InputMode::Detector, Some(d)) => {
                Some(d.detect(&mut sim).map_err(GlobalRunError::Detector)?)
            }
            _ => None,
        };
        let time_ns = ((step + 1) as f64 * opts.dt_s * 1e9) as u64;
        let mut seen = vec![false; truth.actors.len()];
        let mut detections = 0u32;
        for i in 0..sim.drone_count() {
            let drone = sim.drone_id(i);
            let camera = sim.camera(i);
            let out = &mut per_drone[i];
            **out = Targets::default();
            let Some(dt) = truth.drones.iter().find(|d| d.drone == drone) else {
                continue;
            };
            let origin = Origin {
                drone,
                _reserved: 0,
                seq: truth.seq,
                capture_ns: time_ns,
                pose: dt.pose,
                camera,
            };
            out.origin = origin;
            let visible = dt
                .boxes
                .iter()
                .filter(|b| b.visible_fraction >= opts.min_visible && b.bbox.is_valid());
            for b in visible.clone() {
                if let Some(k) = truth.actors.iter().position(|a| a.id == b.actor_id) {
                    seen[k] = true;
                }
            }
            match opts.mode {
                InputMode::Truth => {
                    for b in visible {
                        if let Some(a) = truth.actors.iter().find(|a| a.id == b.actor_id) {
                            out.targets.push(Target {
                                track_id: a.id as u64 + 1,
                                x: a.x,
                                y: a.y,
                                z: loc_settings.ground_z,
                                cov: [0.0; 4],
                                bbox: b.bbox,
                                track_state: TrackState::Confirmed as u32,
                                frames_since_update: 0,
                            });
                        }
                    }
                    if let Some(e) = appearance.as_deref_mut() {
                        let ids: Vec<u64> = out.targets.iter().map(|t| t.track_id).collect();
                        ga::truth_step(e, &mut sim, i, out.targets.as_slice(), &mut truth_looks)
                            .map_err(GlobalRunError::Appearance)?;
                        truth_looks.write(origin, &ids, &mut apps[i]);
                    }
                }
                InputMode::Boxes | InputMode::Detector => {
                    dets.clear();
                    match &detected {
                        Some(per) => dets.extend(per.get(i).into_iter().flatten().copied()),
                        None => dets.extend(visible.map(|b| Detection {
                            bbox: b.bbox,
                            score: 1.0,
                            class_id: 0,
                        })),
                    }
                    let p = &mut pipes[i];
                    *tracks = Tracks {
                        origin,
                        ..Default::default()
                    };
                    match appearance.as_deref_mut() {
                        Some(e) => {
                            let embs = (e.embed(&mut sim, i, &dets))
                                .map_err(GlobalRunError::Appearance)?;
                            ga::track_step(&mut p.tracker, &dets, &embs, opts.dt_s, &mut tracks);
                            ga::write_appearance(&p.tracker, origin, &mut apps[i]);
                        }
                        None => {
                            p.tracker.update(&dets, opts.dt_s);
                            p.tracker.live_into(&mut tracks);
                        }
                    }
                    tracks.trace.stamp(Stage::TrackerSend, 1);
                    // A refused message (not expected) leaves this drone without targets.
                    if p.localizer.process(&tracks, out).is_err() {
                        **out = Targets::default();
                    }
                    let (gt, hyp) = drone_frame(dt, &tracks);
                    drone_accs[i].update(&gt, &hyp);
                    // The localization error of what this frame's boxes placed: the
                    // confirmed tracks' targets.
                    confirmed.origin = out.origin;
                    confirmed.targets.clear();
                    for t in out.targets.iter() {
                        if t.track_state == TrackState::Confirmed as u32 {
                            confirmed.targets.push(*t);
                        }
                    }
                    let m = crate::localize::match_targets(&confirmed, &truth, 0.5);
                    chain.loc_errors.extend(m.matched.iter().map(|m| m.error_m));
                }
            }
            detections += out.targets.len() as u32;
        }
        let inputs: Vec<DroneInput> = per_drone
            .iter()
            .map(|t| DroneInput {
                drone: t.origin.drone,
                pose: t.origin.pose,
                camera: t.origin.camera,
                targets: t.targets.as_slice(),
            })
            .collect();
        let gt_ids: Vec<i64> = truth.actors.iter().map(|a| a.id as i64).collect();
        let actor_views: Vec<ActorView> = (truth.actors.iter().zip(&seen))
            .map(|(a, &seen)| ActorView {
                x: a.x,
                y: a.y,
                seen,
            })
            .collect();
        let target_points: Vec<[f64; 2]> = (per_drone.iter())
            .flat_map(|t| t.targets.iter().map(|t| [t.x, t.y]))
            .collect();
        let frame = FrameCounts {
            estimated: 0,
            truth: truth.actors.len() as u32,
            seen: seen.iter().filter(|s| **s).count() as u32,
            detections,
            all_cameras: (truth.actors.len() * sim.drone_count()) as u32,
        };
        for ((f, acc), run) in fusions.iter_mut().zip(&mut accs).zip(&mut runs) {
            let app: Vec<Option<&TrackEmbeddings>> = (apps.iter())
                .map(|a| appearance.is_some().then_some(&**a))
                .collect();
            let r = f.step_with(time_ns, opts.dt_s, &inputs, &app);
            let counted: Vec<_> = f.sort().tracks().iter().filter(|t| t.counted).collect();
            let hyp_ids: Vec<i64> = counted.iter().map(|t| t.id as i64).collect();
            let mut dist = vec![f64::NAN; gt_ids.len() * hyp_ids.len()];
            for (i, a) in truth.actors.iter().enumerate() {
                for (j, t) in counted.iter().enumerate() {
                    let d = (a.x - t.state[0]).hypot(a.y - t.state[1]);
                    if d <= opts.match_m {
                        dist[i * hyp_ids.len() + j] = d;
                    }
                }
            }
            acc.update_distances(&gt_ids, &hyp_ids, &dist);
            let track_views: Vec<TrackView> = (f.sort().tracks().iter())
                .map(|t| TrackView {
                    x: t.state[0],
                    y: t.state[1],
                    counted: t.counted,
                    confirmed: t.confirmed,
                    matched: t.time_since_update == 0,
                    held_back: (f.evidence().and_then(|e| e.track(t.id)))
                        .is_some_and(|e| e.held_back),
                    drones: (t.sources.iter())
                        .filter(|s| s.0 < 32)
                        .fold(0, |m, s| m | 1 << s.0),
                })
                .collect();
            let errors =
                count_errors::classify(&actor_views, &track_views, &target_points, COUNT_NEAR_M);
            run.errors.add(r.count as u32, frame.truth, &errors);
            run.frames.push(FrameCounts {
                estimated: r.count as u32,
                ..frame
            });
        }
    }
    for (acc, run) in accs.into_iter().zip(&mut runs) {
        run.mot = acc.finish();
    }
    if opts.mode != InputMode::Truth {
        for acc in drone_accs {
            chain.per_drone.add(&acc.finish());
        }
    }
    Ok((runs, chain))
}

/// One drone's frame for its per-drone MOT: the labelled truth boxes (ids = actor ids)
/// and the confirmed tracks.
fn drone_frame(
    truth: &ipc_types::DroneTruth,
    tracks: &Tracks,
) -> (crate::mot::FrameBoxes, crate::mot::FrameBoxes) {
    let (mut gt, mut hyp) = (
        crate::mot::FrameBoxes::default(),
        crate::mot::FrameBoxes::default(),
    );
    for b in truth.boxes.iter().filter(|b| sim::dataset::labelled(b)) {
        gt.ids.push(b.actor_id as i64);
        gt.boxes.push(b.bbox);
    }
    for t in tracks.tracks.iter() {
        if t.state == TrackState::Confirmed as u32 {
            hyp.ids.push(t.id as i64);
            hyp.boxes.push(t.bbox);
        }
    }
    (gt, hyp)
}

/// Colours of the figure's lines, as the paper's Figures 22-25.
pub const ESTIMATED: [u8; 3] = [214, 39, 40];
pub const TRUTH: [u8; 3] = [255, 127, 14];
pub const DETECTIONS: [u8; 3] = [44, 160, 44];
pub const ALL_CAMERAS: [u8; 3] = [31, 119, 180];

/// Colour of the grid lines, one per actor.
const GRID: [u8; 3] = [225, 225, 225];

/// One line of the figure: its legend, its value per step, its colour, its width (pixels).
type Series = (&'static str, fn(&FrameCounts) -> u32, [u8; 3], u32);

/// The figure's lines, drawn in this order: the estimated count on top, over a wider true
/// count, which shows beside it where the two are equal.
const SERIES: [Series; 4] = [
    (
        "detections if every camera saw every actor",
        |f| f.all_cameras,
        ALL_CAMERAS,
        2,
    ),
    ("detections of all cameras", |f| f.detections, DETECTIONS, 2),
    ("actors in the area", |f| f.truth, TRUTH, 6),
    ("estimated count", |f| f.estimated, ESTIMATED, 2),
];

/// The paper's figure: per step the estimated count (red), the true count (orange), the
/// sum of all cameras' detections (green) and the detections if every camera saw every
/// actor (blue); grey grid lines at the count labels (every actor or every few).
#[derive(Debug, Clone, Copy)]
pub struct CountFigure<'a> {
    pub frames: &'a [FrameCounts],
}

/// The count axes of [`CountFigure`]: steps across, objects up.
type CountChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordusize, RangedCoordu32>>;

impl CountFigure<'_> {
    /// The largest value of any line, plus one (room above the top line).
    fn top(&self) -> u32 {
        let max = self
            .frames
            .iter()
            .flat_map(|f| SERIES.map(|(_, v, ..)| v(f)));
        max.max().unwrap_or(1).max(1) + 1
    }

    /// Step 1: the caption, the axes and the grid; the top third is left for the legend.
    fn axes<'a, DB: DrawingBackend>(
        &self,
        root: &'a DrawingArea<DB, Shift>,
    ) -> Result<CountChart<'a, DB>, DrawError<DB>> {
        let top = self.top();
        let last_step = self.frames.len().max(2) - 1;
        let mut chart = ChartBuilder::on(root)
            .caption("objects per step", (FONT, 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(44)
            .build_cartesian_2d(0..last_step, 0..top + top.div_ceil(2))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .y_labels((top as usize + 1).min(30))
            .light_line_style(TRANSPARENT)
            .bold_line_style(rgb(GRID))
            .label_style((FONT, 13))
            .x_desc("step")
            .y_desc("objects")
            .draw()?;
        Ok(chart)
    }

    /// Step 2: one line per series, each with its legend entry.
    fn lines<DB: DrawingBackend>(
        &self,
        chart: &mut CountChart<'_, DB>,
    ) -> Result<(), DrawError<DB>> {
        for (name, value, colour, width) in SERIES {
            let style = rgb(colour).stroke_width(width);
            let points = self.frames.iter().enumerate().map(|(k, f)| (k, value(f)));
            chart
                .draw_series(LineSeries::new(points, style))?
                .label(name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], style));
        }
        Ok(())
    }
}

impl Figure for CountFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (960, 400)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError<DB>> {
        root.fill(&WHITE)?;
        let mut chart = self.axes(root)?;
        self.lines(&mut chart)?;
        draw_legend(&mut chart)
    }
}

/// Writes the [`CountFigure`] of `frames` as a PNG.
pub fn count_png(frames: &[FrameCounts], path: &Path) -> Result<(), PlotError> {
    write_png(&CountFigure { frames }, path)
}

/// Writes the [`CountFigure`] of `frames` as an SVG.
pub fn count_svg(frames: &[FrameCounts], path: &Path) -> Result<(), PlotError> {
    write_svg(&CountFigure { frames }, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_count_the_frames_that_agree() {
        let f = |estimated, seen| FrameCounts {
            estimated,
            truth: 6,
            seen,
            detections: 10,
            all_cameras: 24,
        };
        let run = GlobalRun {
            name: "t".into(),
            // Right count: steps 1 and 3; count = actors seen: step 1 only.
            frames: vec![f(6, 6), f(5, 6), f(6, 5), f(4, 6)],
            mot: MotCounts::default(),
            errors: CountErrors::default(),
        };
        assert_eq!(run.count_share(), 0.5);
        assert_eq!(run.count_share_seen(), 0.25);
    }

    #[test]
    fn the_count_figure_draws_the_four_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.png");
        let frames: Vec<FrameCounts> = (0..50)
            .map(|k| FrameCounts {
                estimated: 5 + (k % 2),
                truth: 6,
                seen: 6,
                detections: 12 + k % 5,
                all_cameras: 24,
            })
            .collect();
        count_png(&frames, &p).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (960, 400));
        for c in [ESTIMATED, TRUTH, DETECTIONS, ALL_CAMERAS] {
            let n = img.pixels().filter(|p| p.0 == c).count();
            assert!(n > 500, "{c:?}: {n}");
        }
        // Higher values are drawn higher: the blue line (24) above the orange one (6).
        let mean_row = |c: [u8; 3]| {
            let rows: Vec<u32> = img
                .enumerate_pixels()
                .filter(|p| p.2.0 == c)
                .map(|p| p.1)
                .collect();
            rows.iter().sum::<u32>() as f64 / rows.len() as f64
        };
        assert!(mean_row(ALL_CAMERAS) < mean_row(DETECTIONS));
        assert!(mean_row(DETECTIONS) < mean_row(TRUTH));
        let svg = dir.path().join("c.svg");
        count_svg(&frames, &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        for (name, _, [r, g, b], _) in SERIES {
            assert!(text.contains(name), "{name}");
            let stroke = format!("stroke=\"#{r:02X}{g:02X}{b:02X}\"");
            assert_eq!(
                text.matches(&stroke).count(),
                2,
                "{name}: its line and legend mark"
            );
        }
    }
}
