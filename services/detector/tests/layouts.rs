//! Each output layout decoded through ONNX Runtime with the fixture models of
//! `tools/make-detector-fixtures.py` (see its docstring for the boxes they emit), mapped back
//! into the drones' own pixels.

use std::path::PathBuf;

use detector::decode::Layout;
use detector::pipeline::PipelineError;
use detector::{DetectorConfig, DetectorMode, Model, ModelError, OutputLayout, Pipeline};
use ipc_types::{BoxPx, Detection};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn open(name: &str) -> Result<Model, ModelError> {
    Model::open(&DetectorConfig {
        model: fixture(name),
        intra_threads: 1,
        ..DetectorConfig::default()
    })
}

fn settings(mode: DetectorMode) -> DetectorConfig {
    // The fixtures are standard YOLO exports: their usual threshold, not the bundled
    // model's (a 0.5 box must pass).
    DetectorConfig {
        mode,
        conf_threshold: 0.25,
        ..DetectorConfig::default()
    }
}

fn pipeline(name: &str, mode: DetectorMode, drones: usize) -> Pipeline {
    let model = open(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    Pipeline::new(model, &vec![(640, 360); drones], &settings(mode))
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn run(p: &mut Pipeline, present: &[bool]) -> Vec<Vec<Detection>> {
    let mut out = Vec::new();
    p.infer(present, &mut out).expect("inference");
    out
}

type Want = (f32, f32, f32, f32, f32, u32);

fn check(got: &[Detection], want: &[Want], what: &str) {
    let g: Vec<Want> = got
        .iter()
        .map(|d| {
            (
                d.bbox.x1, d.bbox.y1, d.bbox.x2, d.bbox.y2, d.score, d.class_id,
            )
        })
        .collect();
    assert_eq!(g.len(), want.len(), "{what}: got {g:?}, want {want:?}");
    for (a, b) in g.iter().zip(want) {
        let close = [(a.0, b.0), (a.1, b.1), (a.2, b.2), (a.3, b.3), (a.4, b.4)]
            .iter()
            .all(|(x, y)| (x - y).abs() < 1e-3);
        assert!(close && a.5 == b.5, "{what}: got {g:?}, want {want:?}");
    }
}

// The fixture boxes in the drones' pixels for a 2x2 mosaic of four 640x360 frames
// (letterboxed 64x36 at y = 14: 20 drone pixels per model pixel).
const A: Want = (160.0, 80.0, 240.0, 240.0, 0.9, 0);
const B: Want = (160.0, 120.0, 320.0, 280.0, 0.8, 1);
const C: Want = (360.0, 160.0, 440.0, 320.0, 0.7, 0);
/// G crosses into quadrant 2 and is clipped at x = 0 of drone 3.
const G: Want = (0.0, 80.0, 160.0, 240.0, 0.5, 1);

fn check_standard(name: &str, layout: Layout) {
    let mut p = pipeline(name, DetectorMode::Mosaic, 4);
    assert_eq!(p.layout(), layout, "{name}");
    let out = run(&mut p, &[true; 4]);
    check(&out[0], &[A], &format!("{name} drone 0"));
    check(&out[1], &[B], &format!("{name} drone 1"));
    check(&out[2], &[], &format!("{name} drone 2"));
    check(&out[3], &[C, G], &format!("{name} drone 3"));
}

#[test]
fn yolov8_layout_with_ultralytics_metadata() {
    check_standard("yolov8.onnx", Layout::Yolov8 { classes: 2 });
    let m = open("yolov8.onnx").unwrap();
    assert_eq!(m.meta.names, vec!["person", "car"]);
    assert_eq!(m.meta.imgsz, Some((64, 64)));
    assert_eq!(m.meta.stride, Some(32));
    assert_eq!((m.input_w, m.input_h, m.batch), (64, 64, None));
}

#[test]
fn end2end_layout() {
    check_standard("end2end.onnx", Layout::End2end);
}

#[test]
fn yolov7_end2end_layout() {
    check_standard("yolov7-end2end.onnx", Layout::Yolov7End2end);
}

#[test]
fn yolov5_layout_multiplies_objectness_and_class_score() {
    // One class: every box is class 0, B scores 0.8 x 0.5.
    let mut p = pipeline("yolov5.onnx", DetectorMode::Mosaic, 4);
    assert_eq!(p.layout(), Layout::Yolov5 { classes: 1 });
    let out = run(&mut p, &[true; 4]);
    check(&out[0], &[A], "drone 0");
    check(&out[1], &[(B.0, B.1, B.2, B.3, 0.4, 0)], "drone 1");
    check(&out[2], &[], "drone 2");
    check(&out[3], &[C, (G.0, G.1, G.2, G.3, G.4, 0)], "drone 3");
}

#[test]
fn configured_layout_overrides_and_is_checked() {
    let model = open("end2end.onnx").unwrap();
    let d = DetectorConfig {
        layout: OutputLayout::Yolov5,
        ..settings(DetectorMode::Mosaic)
    };
    // [1, 10, 6] read as a one-class YOLOv5 output: allowed when asked for.
    let p = Pipeline::new(model, &[(640, 360); 4], &d).unwrap();
    assert_eq!(p.layout(), Layout::Yolov5 { classes: 1 });
    let model = open("end2end.onnx").unwrap();
    let d = DetectorConfig {
        layout: OutputLayout::Yolov7End2end,
        ..settings(DetectorMode::Mosaic)
    };
    assert!(matches!(
        Pipeline::new(model, &[(640, 360); 4], &d),
        Err(PipelineError::Layout { .. })
    ));
}

#[test]
fn a_late_drone_gets_nothing_and_the_others_their_boxes() {
    let mut p = pipeline("yolov8.onnx", DetectorMode::Mosaic, 4);
    let out = run(&mut p, &[true, false, true, true]);
    check(&out[0], &[A], "drone 0");
    check(&out[1], &[], "drone 1 (absent)");
    check(&out[3], &[C, G], "drone 3");
}

#[test]
fn class_filter_keeps_only_the_listed_classes() {
    let model = open("yolov8.onnx").unwrap();
    let mut d = settings(DetectorMode::Mosaic);
    d.classes = vec![1];
    let mut p = Pipeline::new(model, &[(640, 360); 4], &d).unwrap();
    let out = run(&mut p, &[true; 4]);
    check(&out[0], &[], "drone 0");
    check(&out[1], &[B], "drone 1");
    check(&out[3], &[G], "drone 3");
}

/// Batch and single mode: each drone letterboxed alone into 64x64 (64x36 at y = 14, 10 drone
/// pixels per model pixel); the fixture emits the same boxes for every image.
fn check_per_drone(mode: DetectorMode) {
    let mut p = pipeline("yolov8.onnx", mode, 2);
    assert_eq!(p.plan().images, 2);
    let out = run(&mut p, &[true, true]);
    let want = [
        (80.0, 40.0, 120.0, 120.0, 0.9, 0),
        (400.0, 60.0, 480.0, 140.0, 0.8, 1),
        (500.0, 260.0, 540.0, 340.0, 0.7, 0),
        (280.0, 220.0, 400.0, 300.0, 0.5, 1),
    ];
    check(&out[0], &want, &format!("{mode:?} drone 0"));
    check(&out[1], &want, &format!("{mode:?} drone 1"));
}

#[test]
fn batch_mode_runs_every_drone_in_one_dynamic_batch() {
    check_per_drone(DetectorMode::Batch);
}

#[test]
fn single_mode_runs_each_drone_alone() {
    check_per_drone(DetectorMode::Single);
}

#[test]
fn grid_mode_gives_one_drone_the_whole_input_as_single_mode_does() {
    // The paper's mosaic would put it in a quarter; the grid letterboxes it alone, so the
    // fixture's boxes come back at single mode's scale.
    let mut p = pipeline("yolov8.onnx", DetectorMode::Grid, 1);
    assert_eq!(p.plan().images, 1);
    let grid = run(&mut p, &[true]);
    let mut s = pipeline("yolov8.onnx", DetectorMode::Single, 1);
    let single = run(&mut s, &[true]);
    assert_eq!(grid[0].len(), 4, "{:?}", grid[0]);
    assert_eq!(grid, single);
}

#[test]
fn a_model_whose_output_fits_no_layout_is_refused_naming_the_file() {
    let model = open("bad-layout.onnx").unwrap();
    let e = Pipeline::new(model, &[(640, 360); 4], &settings(DetectorMode::Mosaic))
        .err()
        .expect("must fail");
    let msg = e.to_string();
    assert!(matches!(e, PipelineError::Layout { .. }), "{msg}");
    assert!(
        msg.contains("bad-layout.onnx") && msg.contains("[1, 2, 3, 4]"),
        "{msg}"
    );
}

#[test]
fn a_missing_model_is_refused_naming_the_file() {
    let e = open("no-such-model.onnx").err().expect("must fail");
    let msg = e.to_string();
    assert!(matches!(e, ModelError::Missing { .. }), "{msg}");
    assert!(
        msg.contains("no-such-model.onnx") && msg.contains("detector.model"),
        "{msg}"
    );
}

#[test]
fn boxes_stay_inside_each_drones_frame() {
    let mut p = pipeline("yolov8.onnx", DetectorMode::Mosaic, 4);
    for d in run(&mut p, &[true; 4]).iter().flatten() {
        let inside = d.bbox.clipped(0.0, 0.0, 640.0, 360.0);
        assert_eq!(inside, d.bbox);
        assert!(d.bbox.is_valid(), "{:?}", d.bbox);
    }
    let _ = BoxPx::default();
}
