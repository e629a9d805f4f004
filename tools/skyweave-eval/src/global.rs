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
//!   ([`tracker::Tracker`], the paper's preset, as the service runs it) and the localizer
//!   library ([`localizer::Localizer`]): real per-drone track ids and real localization
//!   error (a tall figure's box foot is not its feet; a partly hidden figure's box is
//!   cut). It stands for the real pipeline without the detector's own misses;
//! - `detector`: the same with the configured detector's boxes on the rendered frames
//!   ([`crate::detector_boxes::DetectorBoxes`]) instead of truth boxes: the whole
//!   pipeline.
//!
//! **Scores**, per step: the estimated count (the tracker's count, see
//! [`ipc_types::config::GlobalCount`]) against the true count (every actor in the area)
//! and against the actors seen by at least one camera; CLEAR-MOT and identity metrics in
//! world coordinates (an actor and a counted track may pair within `match_m` metres,
//! py-motmetrics' rules through [`crate::mot::Accumulator::update_distances`]).
//!
//! Several [`global_tracker::FusionSettings`] can run side by side on the same simulated
//! inputs, so the paper's method and the options beyond it are compared on identical data.

use std::path::Path;

use global_tracker::{DroneInput, Fusion, FusionSettings};
use ipc_types::config::DeploymentConfig;
use ipc_types::{Detection, Origin, SimTruth, Stage, Target, Targets, TrackState, Tracks};
use localizer::{Localizer, Settings};
use sim::{SimError, Simulator};
use tracker::{Preset, Tracker};

use crate::localize::FrameDetector;
use crate::mot::{Accumulator, MotCounts, MotMetrics};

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
}

impl GlobalRun {
    /// Share of steps whose estimated count equals the number of actors in the area.
    pub fn count_share(&self) -> f64 {
        share(&self.frames, |f| f.estimated == f.truth)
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

/// Per-drone state of the `boxes` input.
struct DronePipe {
    tracker: Tracker,
    localizer: Localizer,
}

/// Runs the simulator of `cfg` for `opts.steps` steps and scores each of `variants`
/// (name, settings) on the same inputs; `detector` is used by [`InputMode::Detector`].
pub fn run_sim(
    cfg: &DeploymentConfig,
    opts: &GlobalRunOptions,
    variants: &[(String, FusionSettings)],
    mut detector: Option<&mut dyn FrameDetector>,
) -> Result<Vec<GlobalRun>, GlobalRunError> {
    if opts.mode == InputMode::Detector && detector.is_none() {
        return Err(GlobalRunError::NoDetector);
    }
    let mut sim = Simulator::new(cfg)?;
    let loc_settings: Settings = cfg.section()?;
    let mut pipes: Vec<DronePipe> = (0..sim.drone_count())
        .map(|i| DronePipe {
            tracker: Tracker::from_preset(Preset::Paper),
            localizer: Localizer::new(sim.drone_id(i), loc_settings),
        })
        .collect();
    let mut fusions: Vec<Fusion> = variants.iter().map(|(_, s)| Fusion::new(*s)).collect();
    let mut accs: Vec<Accumulator> = variants.iter().map(|_| Accumulator::new(0.0)).collect();
    let mut runs: Vec<GlobalRun> = variants
        .iter()
        .map(|(n, _)| GlobalRun {
            name: n.clone(),
            frames: Vec::new(),
            mot: MotCounts::default(),
        })
        .collect();
    let mut truth: Box<SimTruth> = Box::default();
    let mut tracks: Box<Tracks> = Box::default();
    let mut per_drone: Vec<Box<Targets>> = (0..sim.drone_count()).map(|_| Box::default()).collect();
    let mut dets: Vec<Detection> = Vec::new();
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
                                _reserved: 0,
                            });
                        }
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
                    p.tracker.update_into(&dets, opts.dt_s, &mut tracks);
                    tracks.trace.stamp(Stage::TrackerSend, 1);
                    // A refused message (not expected) leaves this drone without targets.
                    if p.localizer.process(&tracks, out).is_err() {
                        **out = Targets::default();
                    }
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
        let frame = FrameCounts {
            estimated: 0,
            truth: truth.actors.len() as u32,
            seen: seen.iter().filter(|s| **s).count() as u32,
            detections,
            all_cameras: (truth.actors.len() * sim.drone_count()) as u32,
        };
        for ((f, acc), run) in fusions.iter_mut().zip(&mut accs).zip(&mut runs) {
            let r = f.step(time_ns, opts.dt_s, &inputs);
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
            run.frames.push(FrameCounts {
                estimated: r.count as u32,
                ..frame
            });
        }
    }
    for (acc, run) in accs.into_iter().zip(&mut runs) {
        run.mot = acc.finish();
    }
    Ok(runs)
}

/// Colours of the figure's lines, as the paper's Figures 22-25.
pub const ESTIMATED: [u8; 3] = [214, 39, 40];
pub const TRUTH: [u8; 3] = [255, 127, 14];
pub const DETECTIONS: [u8; 3] = [44, 160, 44];
pub const ALL_CAMERAS: [u8; 3] = [31, 119, 180];

/// The paper's figure as a PNG: per step the estimated count (red), the true count
/// (orange), the sum of all cameras' detections (green) and the detections if every
/// camera saw every actor (blue); grey grid lines every actor.
pub fn count_png(frames: &[FrameCounts], path: &Path) -> Result<(), image::ImageError> {
    let (w, h, margin) = (960u32, 400u32, 24u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let top = frames
        .iter()
        .map(|f| {
            f.all_cameras
                .max(f.detections)
                .max(f.estimated)
                .max(f.truth)
        })
        .max()
        .unwrap_or(1)
        .max(1) as f64
        + 1.0;
    let (pw, ph) = ((w - 2 * margin) as f64, (h - 2 * margin) as f64);
    let n = frames.len().max(2) as f64 - 1.0;
    let px = |k: usize| margin as f64 + k as f64 / n * pw;
    let py = |v: u32| (h - margin) as f64 - v as f64 / top * ph;
    for v in 0..=top as u32 {
        let y = py(v).round() as u32;
        for x in margin..w - margin {
            img.put_pixel(x, y.min(h - 1), image::Rgb([225, 225, 225]));
        }
    }
    for x in margin..w - margin {
        img.put_pixel(x, h - margin, image::Rgb([0, 0, 0]));
    }
    for y in margin..=h - margin {
        img.put_pixel(margin - 1, y, image::Rgb([0, 0, 0]));
    }
    let series: [(Series, [u8; 3]); 4] = [
        (|f| f.all_cameras, ALL_CAMERAS),
        (|f| f.detections, DETECTIONS),
        (|f| f.truth, TRUTH),
        (|f| f.estimated, ESTIMATED),
    ];
    for (value, colour) in series {
        for k in 1..frames.len() {
            line(
                &mut img,
                (px(k - 1), py(value(&frames[k - 1]))),
                (px(k), py(value(&frames[k]))),
                colour,
            );
        }
    }
    img.save(path)
}

/// One line of the figure: its value per step.
type Series = fn(&FrameCounts) -> u32;

/// A 2-pixel line from `a` to `b`.
fn line(img: &mut image::RgbImage, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        for (dx, dy) in [(0.0, 0.0), (0.0, 1.0)] {
            let (xi, yi) = ((x + dx).round() as i64, (y + dy).round() as i64);
            if xi >= 0 && yi >= 0 && (xi as u32) < img.width() && (yi as u32) < img.height() {
                img.put_pixel(xi as u32, yi as u32, image::Rgb(c));
            }
        }
    }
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
        for c in [ESTIMATED, TRUTH, DETECTIONS, ALL_CAMERAS] {
            let n = img.pixels().filter(|p| p.0 == c).count();
            assert!(n > 500, "{c:?}: {n}");
        }
    }
}
