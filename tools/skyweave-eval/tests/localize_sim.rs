//! Localization against simulator truth, in process: `configs/default.toml` (four drones at
//! the paper's 53.2392 degrees off nadir, six walkers), 60 steps. Simulator truth boxes
//! become tracks, the localizer library places them, each target is matched to its actor
//! through the truth boxes and measured against the actor's feet (`SimTruth`).
//!
//! - The geometry alone (each actor's exact foot point projected with the camera model and
//!   localized back) must come back within 1e-6 m.
//! - Boxes are not foot points: the bottom row of a box is the near side of the feet, in
//!   whole pixels, and with the paper's bottom-centre a tall figure seen off-centre by a
//!   tilted camera also leans in the image, so the box's centre column is off the feet's.
//!   Measured (2026-12, this seed, 60 steps of 1/30 s): bottom-centre mean about 0.21 m,
//!   max about 0.52 m, and a box computed from the figure's own shape (`figure_box`, no
//!   rendering) predicts the same within a few cm; the vertical-axis foot pixel (the
//!   default) about halves the mean. The bounds below sit above what was measured.

use std::path::Path;

use ipc_types::DeploymentConfig;
use localizer::{FootPoint, Settings};
use skyweave_eval::localize::{ErrorStats, SimRun, SimRunOptions, histogram_png, run_sim};

/// The default config, and its `[localizer]` with `foot_point`.
fn config(foot_point: FootPoint) -> (DeploymentConfig, Settings) {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.toml");
    let c = DeploymentConfig::load(&p).unwrap();
    let loc = Settings {
        foot_point,
        ..c.section().unwrap()
    };
    (c, loc)
}

fn run(foot_point: FootPoint) -> (SimRun, [ErrorStats; 4]) {
    let (cfg, loc) = config(foot_point);
    let r = run_sim(
        &cfg,
        &loc,
        &SimRunOptions {
            steps: 60,
            ..SimRunOptions::default()
        },
    )
    .unwrap();
    let stats = [
        &r.foot_point_errors,
        &r.truth_box_errors,
        &r.figure_box_errors,
        &r.residuals,
    ]
    .map(|e| ErrorStats::of(e).unwrap());
    for (name, s) in ["foot points", "truth boxes", "figure box", "residual"]
        .iter()
        .zip(&stats)
    {
        eprintln!("{foot_point:?} {name:<12} {s}");
    }
    (r, stats)
}

#[test]
fn foot_points_come_back_exactly_and_truth_boxes_within_the_figure_lean() {
    let (r, [foot, boxes, figure, residual]) = run(FootPoint::BottomCentre);
    eprintln!(
        "left out {} refused {} unmatched {} rejected {}",
        r.skipped_boxes, r.refused, r.unmatched, r.rejected_messages
    );
    assert!(boxes.n >= 500, "{boxes}");
    assert_eq!(foot.n, boxes.n, "every used box has its foot point checked");
    assert!(foot.max < 1e-6, "{foot}");
    assert_eq!((r.unmatched, r.rejected_messages, r.refused), (0, 0, 0));
    assert!(boxes.mean < 0.3 && boxes.max < 0.8, "{boxes}");
    // The figure's lean explains the truth-box error up to a few pixels' worth.
    assert!(
        (figure.mean - boxes.mean).abs() < 0.05,
        "{figure} vs {boxes}"
    );
    assert!(residual.median < 0.1, "{residual}");

    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("hist.png");
    histogram_png(&r.truth_box_errors, 40, boxes.max * 1.0001, &png).unwrap();
    assert!(std::fs::metadata(&png).unwrap().len() > 100);
}

#[test]
fn the_vertical_axis_foot_pixel_removes_the_lean_of_the_bottom_centre() {
    let (_, [_, paper, ..]) = run(FootPoint::BottomCentre);
    let (r, [foot, axis, figure, _]) = run(FootPoint::VerticalAxis);
    assert!(foot.max < 1e-6, "{foot}");
    assert_eq!(axis.n, paper.n);
    assert_eq!((r.unmatched, r.rejected_messages, r.refused), (0, 0, 0));
    // Measured: about half the bottom-centre's mean; what is left is the feet's depth
    // and the pixel rows, which the figure's own box predicts.
    assert!(
        axis.mean < 0.7 * paper.mean && axis.max < paper.max,
        "{axis} vs {paper}"
    );
    assert!((figure.mean - axis.mean).abs() < 0.05, "{figure} vs {axis}");
}

#[test]
fn the_localize_command_prints_the_tables_and_writes_the_histogram() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("h.png");
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.toml");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_skyweave-eval"))
        .arg("localize")
        .arg("--config")
        .arg(&cfg)
        .args(["--steps", "3", "--drones", "0,1", "--png"])
        .arg(&png)
        .arg("--write-records")
        .arg(dir.path().join("rec.jsonl"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for want in [
        "2 drone(s)",
        "foot points",
        "truth boxes",
        "geometric mean",
        "0.3-0.6",
        "histogram",
    ] {
        assert!(stdout.contains(want), "{want:?} missing: {stdout}");
    }
    assert!(image::open(&png).is_ok());
    let truth_line = stdout
        .lines()
        .find(|l| l.starts_with("truth boxes"))
        .unwrap()
        .to_string();

    // The records it wrote give the same truth-box figures when read back.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_skyweave-eval"))
        .args(["localize", "--records"])
        .arg(dir.path().join("rec.jsonl"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(stdout.contains("6 records"), "{stdout}");
    assert!(
        stdout.contains("0 unmatched, 0 malformed lines"),
        "{stdout}"
    );
    let targets_line = stdout.lines().find(|l| l.starts_with("targets")).unwrap();
    assert_eq!(
        targets_line["targets".len()..].trim(),
        truth_line["truth boxes".len()..].trim()
    );
}

/// The bundled detector's boxes over rendered frames (the `[detector]` of the default
/// config, run as the service runs it), raw and through the per-drone tracker. Measured
/// (450 steps of 1/30 s, conf 0.55): stride-8 model mean 0.270 m raw, 0.256 m tracked
/// (sort); stride-4 model (2026-12-15) 0.256 m raw, 0.238 m tracked (paper), median
/// 0.17 / 0.16 m; fine-tuned with flip TTA 0.235 / 0.224 m, median 0.16 / 0.15 m; stage 3
/// 0.232 / 0.220 m, median 0.17 / 0.16 m; 20 steps here, bounds above what was measured.
#[test]
fn detector_boxes_are_localized_within_a_few_decimetres() {
    use skyweave_eval::detector_boxes::DetectorBoxes;
    use skyweave_eval::localize::{FrameDetector, run_sim_with};
    let (cfg, loc) = config(FootPoint::VerticalAxis);
    let mut d = cfg.section::<detector::DetectorConfig>().unwrap();
    d.model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/person-832.onnx");
    let mut boxes = DetectorBoxes::new(&cfg, &d).expect("bundled detector (cargo xtask setup)");
    for track in [None, Some(tracker::Preset::Sort)] {
        let opts = SimRunOptions {
            steps: 20,
            track_detections: track,
            ..SimRunOptions::default()
        };
        let r = run_sim_with(
            &cfg,
            &loc,
            &opts,
            Some(&mut boxes as &mut dyn FrameDetector),
        )
        .unwrap();
        let s = ErrorStats::of(&r.detector_errors).unwrap();
        eprintln!(
            "{track:?}: {} detections, {} unmatched; {s}",
            r.detections, r.detector_unmatched
        );
        // Six walkers, four drones, 20 frames: most are found and matched.
        assert!(s.n >= 200, "{s}");
        assert!(s.median < 0.35 && s.mean < 0.45, "{s}");
        assert!(r.detections >= s.n);
    }
}
