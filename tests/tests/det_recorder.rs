//! The `det-recorder` helper through shared memory: `skyweave-ingest` (consumer pacing, a
//! fixed seed) -> `skyweave-detector` with the `yolov8.onnx` fixture (constant boxes, see
//! tools/make-detector-fixtures.py) -> the recorder, which joins sim truth and detections
//! by (drone, seq). Its truth labels must be those of ingest's dataset export for the same
//! steps, its predictions the fixture's boxes normalised, and `skyweave-eval`'s detection
//! reader must take both without a malformed line.

use std::path::Path;
use std::time::Duration;

use skyweave_tests::proc::{Namespace, Proc, bin};

const T: Duration = Duration::from_secs(60);
const FIXTURE: &str = "services/detector/tests/fixtures/yolov8.onnx";
const STEPS: u64 = 4;

/// Every step must reach the recorder from all four drones: a batch that times out is
/// partial and loses a drone's detections. The timeout is long so that a loaded CI machine
/// (all tests in parallel on two cores) cannot split a batch.
fn write_config(dir: &Path) -> String {
    let mut s = format!(
        "[fabric]\nrate_hz = 10.0\nhealth_interval_ms = 200\n\n[camera]\nwidth = 128\nheight = 72\n\n\
         [ingest]\npacing = \"consumers\"\nmax_steps = {STEPS}\n\n\
         [sim]\nseed = 7\nactors = 3\ntrees = 0\nhalf_extent = [8.0, 8.0]\n\n\
         [detector]\nmodel = \"{FIXTURE}\"\nintra_threads = 1\nbatch_timeout_ms = 10000\n\n"
    );
    for (id, x, y, yaw) in [
        (0, 10.0, 10.0, -135.0),
        (1, -10.0, 10.0, -45.0),
        (2, -10.0, -10.0, 45.0),
        (3, 10.0, -10.0, 135.0),
    ] {
        s.push_str(&format!(
            "[[drone]]\nid = {id}\nstart = [{x}, {y}, 15.0]\nyaw_deg = {yaw}\n"
        ));
    }
    let p = dir.join("recorder.toml");
    std::fs::write(&p, s).expect("write config");
    p.display().to_string()
}

fn spawn(ns: &Namespace, program: &str, config: &str, extra: &[&str]) -> Proc {
    let mut c = ns.command(bin(program));
    c.arg("--config").arg(config).args(extra);
    Proc::spawn(program, c)
}

// The fixture's box of each drone as a YOLO prediction line of a 128x72 frame
// (see detector_service.rs: the constant boxes in drone pixels).
const PRED: [&str; 4] = [
    "0 0.312500 0.444444 0.125000 0.444444 0.900000\n",
    "1 0.375000 0.555556 0.250000 0.444444 0.800000\n",
    "",
    "0 0.625000 0.666667 0.125000 0.444444 0.700000\n1 0.125000 0.444444 0.250000 0.444444 0.500000\n",
];

fn sorted_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .expect("list")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn recorder_joins_truth_and_detections_into_yolo_files() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = write_config(dir.path());
    let out = dir.path().join("rec");
    let frames = (STEPS * 4).to_string();
    let mut rec = spawn(
        &ns,
        "det-recorder",
        &cfg,
        &["--out", out.to_str().unwrap(), "--frames", &frames],
    );
    rec.expect_line("ready", T, |l| l.starts_with("recorder ready"));
    let mut det = spawn(&ns, "skyweave-detector", &cfg, &[]);
    det.expect_line("ready", T, |l| l.starts_with("detector ready"));
    let _ingest = spawn(&ns, "skyweave-ingest", &cfg, &[]);
    rec.expect_line("done", T, |l| l.starts_with("done "));
    assert_eq!(
        rec.seen.last().map(String::as_str),
        Some(&*format!("done {frames}"))
    );
    assert!(rec.wait(T).success());

    let names: Vec<String> = (1..=STEPS)
        .flat_map(|s| (0..4).map(move |d| format!("s{s:06}_d{d:02}.txt")))
        .collect();
    assert_eq!(sorted_files(&out.join("labels")), names);
    assert_eq!(sorted_files(&out.join("predictions")), names);
    for n in &names {
        let d: usize = n[9..11].parse().unwrap();
        let p = std::fs::read_to_string(out.join("predictions").join(n)).unwrap();
        assert_eq!(p, PRED[d], "{n}");
    }

    // The truth labels are the dataset export's for the same config and steps.
    let cfg = ipc_types::config::DeploymentConfig::load(Path::new(&cfg)).expect("config");
    let export = dir.path().join("export");
    ingest::dataset::export_dataset(&cfg, &export, STEPS, 1).expect("export");
    let mut boxes = 0;
    for n in &names {
        let mine = std::fs::read_to_string(out.join("labels").join(n)).unwrap();
        let theirs = std::fs::read_to_string(export.join("single/labels").join(n)).unwrap();
        assert_eq!(mine, theirs, "{n}");
        boxes += mine.lines().count();
    }
    assert!(boxes > 0, "the scene shows no one: the test checks nothing");

    let gt = skyweave_eval::det_files::read_ground_truth(&out.join("labels")).unwrap();
    let pr = skyweave_eval::det_files::read_predictions(&out.join("predictions"), &gt).unwrap();
    assert!(gt.malformed.is_empty() && pr.malformed.is_empty());
    assert_eq!((gt.images, gt.boxes.len()), (names.len(), boxes));
    assert_eq!(pr.boxes.len(), STEPS as usize * 4);
}
