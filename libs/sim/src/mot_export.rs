//! MOTChallenge export of simulated sequences: ground truth from the simulator and
//! detections made from it the way a detector would get them wrong ([`export_mot`]), or
//! a real detector's boxes of the rendered frames ([`export_mot_detected`]), to score the
//! trackers against sim truth.
//!
//! Layout under `dir`, one sequence per drone (`D` = drone id, config order):
//! * `drone{D}/gt/gt.txt`: `frame, id, left, top, width, height, 1, -1, -1, -1` with
//!   `id = actor_id + 1` (MOTChallenge ids start at 1) and the actor's visible box
//!   (`TruthBox::bbox`), for every truth box the dataset exporter would label
//!   ([`crate::dataset::labelled`]: `visible_fraction >= 0.3`, at least 2 px wide and high);
//! * `drone{D}/det/det.txt`: `frame, -1, left, top, width, height, score, -1, -1, -1`, the
//!   ground truth corrupted by [`DetectionNoise`];
//! * `drone{D}/seqinfo.ini`: name, frame rate, length and image size.
//!
//! Frame `k` (from 1) is the simulator state after `k` steps of `1 / fabric.rate_hz`; every
//! step is a frame. Boxes are written with two decimals, scores with three
//! ([`algorithms::mot::MotLine`]). The export is a pure function of the config (its
//! `sim.seed` included), `steps` and the noise (its `seed` included): the same inputs give
//! byte-identical files.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use algorithms::mot::{Conf, MotLine};
use ipc_types::config::DeploymentConfig;
use ipc_types::{BoxPx, TruthBox};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::dataset::labelled;
use crate::settings::SimConfig;
use crate::simulator::{SimError, Simulator};

/// How synthetic detections differ from the truth. Each truth box in `gt.txt` is, in order:
/// missed with probability `miss_rate` (independently per box and frame); otherwise
/// detected with its centre shifted by a gaussian of standard deviation `jitter` times the
/// box's width (x) and height (y) and its width and height each scaled by
/// `1 + N(0, jitter)` (clipped to the frame), scoring uniformly in `true_score` weighted
/// towards the top for well visible actors (`lo + (hi - lo) * (u + visible_fraction) / 2`);
/// and, with probability `duplicate_rate`, detected a second time with twice the jitter
/// and a score in `duplicate_score` (what survives a detector's NMS). Each frame also gets
/// a Poisson(`false_per_frame`) number of false positives: boxes the size of one of the
/// frame's truth boxes (scaled by 0.8 to 1.25; 1/8 of the frame high and 0.45 as wide as
/// high when there is none) anywhere in the frame (the cameras look at the ground area
/// only), scoring in `false_score`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectionNoise {
    /// Seeds the noise together with `sim.seed` (each drone draws its own stream).
    pub seed: u64,
    /// Standard deviation of centre and size errors, fraction of the box size. Default 0.05.
    pub jitter: f32,
    /// Probability that a truth box is not detected. Default 0.10.
    pub miss_rate: f32,
    /// Mean false positives per frame. Default 0.2.
    pub false_per_frame: f32,
    /// Probability that a detected box is detected twice. Default 0.02.
    pub duplicate_rate: f32,
    /// Score range of true detections. Default [0.6, 0.99].
    pub true_score: [f32; 2],
    /// Score range of false positives. Default [0.3, 0.6].
    pub false_score: [f32; 2],
    /// Score range of duplicates. Default [0.1, 0.4].
    pub duplicate_score: [f32; 2],
}

impl Default for DetectionNoise {
    fn default() -> Self {
        Self {
            seed: 0,
            jitter: 0.05,
            miss_rate: 0.10,
            false_per_frame: 0.2,
            duplicate_rate: 0.02,
            true_score: [0.6, 0.99],
            false_score: [0.3, 0.6],
            duplicate_score: [0.1, 0.4],
        }
    }
}

impl DetectionNoise {
    /// A good detector: jitter 2 %, miss 3 %, 0.05 false positives per frame, no duplicates.
    pub fn light() -> Self {
        Self {
            jitter: 0.02,
            miss_rate: 0.03,
            false_per_frame: 0.05,
            duplicate_rate: 0.0,
            ..Self::default()
        }
    }

    /// A poor one: jitter 10 %, miss 25 %, 1 false positive per frame, 10 % duplicates.
    pub fn heavy() -> Self {
        Self {
            jitter: 0.10,
            miss_rate: 0.25,
            false_per_frame: 1.0,
            duplicate_rate: 0.10,
            ..Self::default()
        }
    }

    /// The named presets: `light`, `default`, `heavy`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "light" => Some(Self::light()),
            "default" => Some(Self::default()),
            "heavy" => Some(Self::heavy()),
            _ => None,
        }
    }

    /// Checks that rates are probabilities, jitter and the false-positive mean are finite
    /// and not negative, and score ranges are ordered within [0, 1].
    pub fn validate(&self) -> Result<(), MotExportError> {
        let bad = |what: &str, v: String| Err(MotExportError::Noise(format!("{what} {v}")));
        for (what, p) in [
            ("miss_rate", self.miss_rate),
            ("duplicate_rate", self.duplicate_rate),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return bad(what, format!("{p} is not in [0, 1]"));
            }
        }
        for (what, v) in [
            ("jitter", self.jitter),
            ("false_per_frame", self.false_per_frame),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(what, format!("{v} is not a finite value >= 0"));
            }
        }
        for (what, [lo, hi]) in [
            ("true_score", self.true_score),
            ("false_score", self.false_score),
            ("duplicate_score", self.duplicate_score),
        ] {
            if !(0.0 <= lo && lo <= hi && hi <= 1.0) {
                return bad(what, format!("[{lo}, {hi}] is not a range within [0, 1]"));
            }
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MotExportError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("detection noise: {0}")]
    Noise(String),
    #[error("frame {frame}: detector: {detail}")]
    Detector { frame: u64, detail: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// What an export wrote, summed over the drones.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MotExportSummary {
    /// Sequences (one per drone).
    pub sequences: usize,
    /// Frames per sequence.
    pub frames: u64,
    /// Lines in the `gt.txt` files.
    pub gt_boxes: usize,
    /// Lines in the `det.txt` files (`true + duplicates + false`).
    pub detections: usize,
    /// Truth boxes detected.
    pub true_detections: usize,
    /// Truth boxes missed.
    pub missed: usize,
    pub duplicates: usize,
    pub false_positives: usize,
}

impl std::fmt::Display for MotExportSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} sequences of {} frames: {} truth boxes, {} detections ({} true, {} missed, \
             {} duplicates, {} false)",
            self.sequences,
            self.frames,
            self.gt_boxes,
            self.detections,
            self.true_detections,
            self.missed,
            self.duplicates,
            self.false_positives
        )
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> MotExportError + '_ {
    move |source| MotExportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A standard normal draw (Box-Muller; two uniforms per call, so streams stay aligned).
fn gauss(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// A Poisson draw (Knuth; `lambda` is small here).
fn poisson(rng: &mut ChaCha8Rng, lambda: f32) -> usize {
    if lambda <= 0.0 {
        return 0;
    }
    let limit = (-(lambda as f64)).exp();
    let mut p = 1.0f64;
    let mut k = 0usize;
    loop {
        p *= rng.random::<f64>();
        if p <= limit || k >= 1000 {
            return k;
        }
        k += 1;
    }
}

fn in_range([lo, hi]: [f32; 2], u: f32) -> f32 {
    lo + (hi - lo) * u.clamp(0.0, 1.0)
}

/// `b` with gaussian centre and size errors of `sigma` (fraction of its size), clipped to a
/// `w` x `h` frame; `None` when less than a pixel is left.
fn jittered(rng: &mut ChaCha8Rng, b: &BoxPx, sigma: f32, w: f32, h: f32) -> Option<BoxPx> {
    let (bw, bh) = (b.width(), b.height());
    let (cx, cy) = b.centre();
    let (dx, dy, sw, sh) = (gauss(rng), gauss(rng), gauss(rng), gauss(rng));
    let cx = cx + dx * sigma * bw;
    let cy = cy + dy * sigma * bh;
    let nw = bw * (1.0 + sw * sigma).max(0.2);
    let nh = bh * (1.0 + sh * sigma).max(0.2);
    let out = BoxPx::new(
        (cx - nw / 2.0).max(0.0),
        (cy - nh / 2.0).max(0.0),
        (cx + nw / 2.0).min(w),
        (cy + nh / 2.0).min(h),
    );
    (out.width() >= 1.0 && out.height() >= 1.0).then_some(out)
}

fn line(out: &mut String, frame: u64, id: i64, bbox: &BoxPx, conf: Conf) {
    let line = MotLine {
        frame,
        id,
        bbox,
        conf,
    };
    let _ = writeln!(out, "{line}");
}

/// The noise stream of drone `drone_id`.
fn rng_for(settings: &SimConfig, noise: &DetectionNoise, drone_id: u32) -> ChaCha8Rng {
    let seed = settings.seed ^ noise.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x4D4F_5445;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(drone_id as u64);
    rng
}

/// Detections of one frame of a `w` x `h` camera from its labelled truth boxes, appended
/// to `det` as MOTChallenge lines.
fn detect_frame(
    rng: &mut ChaCha8Rng,
    noise: &DetectionNoise,
    frame: u64,
    truth: &[TruthBox],
    (w, h): (f32, f32),
    det: &mut String,
    summary: &mut MotExportSummary,
) {
    for b in truth {
        // Fixed draws per box whatever happens, so one box's fate does not shift the rest.
        let miss = rng.random::<f32>() < noise.miss_rate;
        let box_ = jittered(rng, &b.bbox, noise.jitter, w, h);
        let u = rng.random::<f32>();
        let dup = rng.random::<f32>() < noise.duplicate_rate;
        let dup_box = jittered(rng, &b.bbox, 2.0 * noise.jitter, w, h);
        let du = rng.random::<f32>();
        let Some(d) = box_.filter(|_| !miss) else {
            summary.missed += 1;
            continue;
        };
        let score = in_range(noise.true_score, (u + b.visible_fraction) / 2.0);
        line(det, frame, -1, &d, Conf::Score(score));
        summary.true_detections += 1;
        if let Some(d2) = dup_box.filter(|_| dup) {
            let score = in_range(noise.duplicate_score, du);
            line(det, frame, -1, &d2, Conf::Score(score));
            summary.duplicates += 1;
        }
    }
    for _ in 0..poisson(rng, noise.false_per_frame) {
        let (bw, bh) = if truth.is_empty() {
            (0.45 * h / 8.0, h / 8.0)
        } else {
            let t = &truth[rng.random_range(0..truth.len())].bbox;
            let s = rng.random_range(0.8f32..1.25);
            (t.width() * s, t.height() * s)
        };
        let (bw, bh) = (bw.min(w - 1.0), bh.min(h - 1.0));
        let x = rng.random_range(0.0..(w - bw).max(f32::EPSILON));
        let y = rng.random_range(0.0..(h - bh).max(f32::EPSILON));
        let score = in_range(noise.false_score, rng.random::<f32>());
        line(
            det,
            frame,
            -1,
            &BoxPx::new(x, y, x + bw, y + bh),
            Conf::Score(score),
        );
        summary.false_positives += 1;
    }
}

/// Simulates `steps` steps of `cfg` in the world of `settings` (its `[sim]` section) and
/// writes one MOTChallenge sequence per drone under `dir` as described in the module docs.
pub fn export_mot(
    cfg: &DeploymentConfig,
    settings: &SimConfig,
    dir: &Path,
    steps: u64,
    noise: &DetectionNoise,
) -> Result<MotExportSummary, MotExportError> {
    noise.validate()?;
    let sim = Simulator::with_settings(cfg, settings)?;
    let mut rngs: Vec<ChaCha8Rng> = (0..sim.drone_count())
        .map(|i| rng_for(settings, noise, sim.drone_id(i)))
        .collect();
    let mut summary = write_sequences(
        cfg,
        sim,
        dir,
        steps,
        |_, i, frame, truth, size, det, summary| {
            detect_frame(&mut rngs[i], noise, frame, truth, size, det, summary);
            Ok(())
        },
    )?;
    summary.detections = summary.true_detections + summary.duplicates + summary.false_positives;
    Ok(summary)
}

/// A real detector's boxes of one drone's frame, in its pixels, with their scores.
pub type DetectedBoxes = Vec<(BoxPx, f32)>;

/// [`export_mot`] with the detections of a real detector instead of corrupted truth:
/// `detect` renders and detects every drone of the current step (drone index order) and
/// its boxes become `det.txt`. The summary counts them all as `detections` (which of
/// them are true is for the evaluation to say). A detector that answers for another
/// number of drones than the simulator has is an error naming the frame.
pub fn export_mot_detected(
    cfg: &DeploymentConfig,
    settings: &SimConfig,
    dir: &Path,
    steps: u64,
    mut detect: impl FnMut(&mut Simulator) -> Result<Vec<DetectedBoxes>, String>,
) -> Result<MotExportSummary, MotExportError> {
    let sim = Simulator::with_settings(cfg, settings)?;
    let mut per_drone: Vec<DetectedBoxes> = Vec::new();
    write_sequences(cfg, sim, dir, steps, |sim, i, frame, _, _, det, summary| {
        if i == 0 {
            per_drone = detect(sim).map_err(|detail| MotExportError::Detector { frame, detail })?;
            if per_drone.len() != sim.drone_count() {
                return Err(MotExportError::Detector {
                    frame,
                    detail: format!(
                        "boxes for {} drones, the simulator has {}",
                        per_drone.len(),
                        sim.drone_count()
                    ),
                });
            }
        }
        for (b, score) in &per_drone[i] {
            line(det, frame, -1, b, Conf::Score(*score));
            summary.detections += 1;
        }
        Ok(())
    })
}

/// Steps `sim`, writes the labelled truth boxes as `gt.txt` and whatever `detections`
/// appends as `det.txt` (called per drone index and frame, drone 0 first, after the step).
fn write_sequences(
    cfg: &DeploymentConfig,
    mut sim: Simulator,
    dir: &Path,
    steps: u64,
    mut detections: impl FnMut(
        &mut Simulator,
        usize,
        u64,
        &[TruthBox],
        (f32, f32),
        &mut String,
        &mut MotExportSummary,
    ) -> Result<(), MotExportError>,
) -> Result<MotExportSummary, MotExportError> {
    let dt = 1.0 / cfg.fabric.rate_hz;
    let n = sim.drone_count();
    let mut gt = vec![String::new(); n];
    let mut det = vec![String::new(); n];
    let mut summary = MotExportSummary {
        sequences: n,
        frames: steps,
        ..MotExportSummary::default()
    };
    let mut truth: Vec<TruthBox> = Vec::new();
    for frame in 1..=steps {
        sim.step(dt);
        for i in 0..n {
            let cam = sim.camera(i);
            truth.clear();
            truth.extend(sim.truth_boxes(i)?.iter().filter(|b| labelled(b)));
            for b in &truth {
                line(&mut gt[i], frame, b.actor_id as i64 + 1, &b.bbox, Conf::One);
            }
            summary.gt_boxes += truth.len();
            let size = (cam.width as f32, cam.height as f32);
            detections(&mut sim, i, frame, &truth, size, &mut det[i], &mut summary)?;
        }
    }
    for i in 0..n {
        let id = sim.drone_id(i);
        let cam = sim.camera(i);
        let seq = dir.join(format!("drone{id}"));
        for sub in ["gt", "det"] {
            let d = seq.join(sub);
            std::fs::create_dir_all(&d).map_err(io(&d))?;
        }
        let p = seq.join("gt/gt.txt");
        std::fs::write(&p, &gt[i]).map_err(io(&p))?;
        let p = seq.join("det/det.txt");
        std::fs::write(&p, &det[i]).map_err(io(&p))?;
        let p = seq.join("seqinfo.ini");
        let ini = format!(
            "[Sequence]\nname=drone{id}\nimDir=img1\nframeRate={}\nseqLength={steps}\n\
             imWidth={}\nimHeight={}\nimExt=.png\n",
            cfg.fabric.rate_hz, cam.width, cam.height
        );
        std::fs::write(&p, ini).map_err(io(&p))?;
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_bad_noise_is_refused() {
        for name in ["light", "default", "heavy"] {
            DetectionNoise::preset(name).unwrap().validate().unwrap();
        }
        assert!(DetectionNoise::preset("nope").is_none());
        let bad = DetectionNoise {
            miss_rate: 1.5,
            ..DetectionNoise::default()
        };
        assert!(matches!(bad.validate(), Err(MotExportError::Noise(_))));
        let bad = DetectionNoise {
            true_score: [0.9, 0.5],
            ..DetectionNoise::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn poisson_and_gauss_have_the_right_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 20_000;
        let mean = (0..n).map(|_| poisson(&mut rng, 0.2)).sum::<usize>() as f64 / n as f64;
        assert!((mean - 0.2).abs() < 0.02, "{mean}");
        let g: Vec<f64> = (0..n).map(|_| gauss(&mut rng) as f64).collect();
        let m = g.iter().sum::<f64>() / n as f64;
        let v = g.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64;
        assert!(m.abs() < 0.03 && (v - 1.0).abs() < 0.05, "{m} {v}");
    }
}
