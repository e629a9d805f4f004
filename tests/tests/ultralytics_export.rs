//! A real user's model through the detector (issue 17): ultralytics builds a one-class YOLOv8n
//! from its own yaml (untrained) and exports it with its own `model.export(format="onnx",
//! imgsz=832)` (tools/peer-ultralytics/export_untrained.py, in `target/venv-ultralytics`, made
//! by `cargo xtask setup`). `skyweave-detector` loads that file unchanged with `layout =
//! "auto"` in a real fabric: `skyweave-ingest` renders four drones' 640x360 frames for a few
//! steps, the detector runs the export on their 2x2 mosaic, `det-recorder` joins its
//! detections with the sim truth, and `skyweave-eval detect` scores them.
//!
//! Only what holds for an untrained model is asserted: it loads, the layout is found to be
//! ultralytics' (`[1, 4 + 1, anchors]`, one class), its outputs decode to boxes inside the
//! frames, every frame is answered and the processes end cleanly. Its scores are whatever
//! the random initialisation gives, so the threshold is 0.001 and no accuracy is asserted.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use skyweave_eval::det_files::{read_ground_truth, read_predictions};
use skyweave_tests::fabric::{command, spawn_service};
use skyweave_tests::proc::{Namespace, Proc, bin, repo};

const STEPS: u64 = 6;
const DRONES: u64 = 4;
/// The export (torch and ultralytics import, build, trace, onnxslim): about 10 s alone.
const EXPORT: Duration = Duration::from_secs(180);
/// Ready lines (the model's load and warm-up).
const T: Duration = Duration::from_secs(120);
/// The run: `STEPS` 832 inferences of YOLOv8n (about 14 GFLOPs each) on the CPU.
const RUN: Duration = Duration::from_secs(300);

/// The ultralytics venv's python, or a failure that says how to make it.
fn venv_python() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target
    let target = exe
        .ancestors()
        .nth(3)
        .expect("target dir above the test binary");
    let py = target.join("venv-ultralytics/bin/python");
    assert!(
        py.is_file(),
        "the ultralytics test environment is missing ({} not found): run `cargo xtask setup` \
         (it runs tools/peer-ultralytics/setup.sh)",
        py.display()
    );
    py
}

/// Runs the export; returns the ONNX file it wrote.
fn export(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).expect("export dir");
    let mut child = Command::new(venv_python())
        .arg(repo().join("tools/peer-ultralytics/export_untrained.py"))
        .arg("--out")
        .arg(dir)
        .args(["--imgsz", "832"])
        .env("YOLO_OFFLINE", "1")
        .env("YOLO_CONFIG_DIR", dir.join("ultralytics-config"))
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start export_untrained.py");
    let end = Instant::now() + EXPORT;
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait for the export") {
            break s;
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the ultralytics export took more than {EXPORT:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = child.wait_with_output().expect("export output");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        status.success(),
        "export_untrained.py failed ({status}):\n{stdout}\n{stderr}"
    );
    let path = stdout
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("onnx "))
        .unwrap_or_else(|| panic!("no `onnx PATH` line:\n{stdout}\n{stderr}"));
    let path = PathBuf::from(path);
    assert!(path.is_file(), "{} was not written", path.display());
    path
}

/// Four drones looking inward at 640x360 (the default deployment's cameras), ingest paced by
/// its consumer for `STEPS` steps, buffers deep enough that the recorder may fall a whole
/// run behind, the export at threshold 0.001 with the layout left to the detector.
fn write_config(dir: &Path, model: &Path) -> PathBuf {
    let buffer = STEPS + 4;
    let mut s = format!(
        "[fabric]\nrate_hz = 30.0\nframe_subscribers = 2\nframe_buffer = {buffer}\n\
         message_subscribers = 4\nmessage_buffer = {buffer}\nhealth_interval_ms = 500\n\
         shm_budget_mib = 256\n\n\
         [camera]\nwidth = 640\nheight = 360\nhfov_deg = 90.0\noff_nadir_deg = 53.2392\n\
         mount = \"gimbal\"\n\n\
         [ingest]\nsource = \"sim\"\npacing = \"consumers\"\nmax_steps = {STEPS}\n\n\
         [sim]\nseed = 42\nhalf_extent = [25.0, 25.0]\nactors = 6\ntrees = 4\nground = \"park\"\n\n\
         [detector]\nmodel = \"{}\"\nmode = \"mosaic\"\nlayout = \"auto\"\nintra_threads = 2\n\
         batch_timeout_ms = 5000\nconf_threshold = 0.001\niou_threshold = 0.45\n\
         max_detections = 256\nflip_tta = false\n\n",
        model.display()
    );
    for (id, x, y, yaw) in [
        (0, 15.0, 15.0, -135.0),
        (1, -15.0, 15.0, -45.0),
        (2, -15.0, -15.0, 45.0),
        (3, 15.0, -15.0, 135.0),
    ] {
        s.push_str(&format!(
            "[[drone]]\nid = {id}\nstart = [{x:.1}, {y:.1}, 15.0]\nyaw_deg = {yaw:.1}\n\n"
        ));
    }
    let p = dir.join("ultralytics-export.toml");
    std::fs::write(&p, s).expect("write config");
    p
}

/// The detector with its stderr (its log) written to `log`: the description line names the
/// layout it found. (`Proc` takes stdout, for the ready line, and lets stderr through.)
fn spawn_detector(ns: &Namespace, config: &str, log: &Path) -> Proc {
    let inner = command(ns, "skyweave-detector", config, &[]);
    let mut c = Command::new("sh");
    c.arg("-c")
        .arg("exec \"$0\" \"$@\" 2>\"$SKYWEAVE_TEST_LOG\"")
        .arg(inner.get_program())
        .args(inner.get_args())
        .env("SKYWEAVE_TEST_LOG", log)
        .env("RUST_LOG", "info");
    for (k, v) in inner.get_envs() {
        match v {
            Some(v) => c.env(k, v),
            None => c.env_remove(k),
        };
    }
    if let Some(d) = inner.get_current_dir() {
        c.current_dir(d);
    }
    Proc::spawn("skyweave-detector", c)
}

#[test]
fn an_ultralytics_yolov8n_export_runs_unchanged_through_the_detector_and_eval() {
    let dir = tempfile::tempdir().expect("tempdir");
    let model = export(&dir.path().join("export"));
    let cfg = write_config(dir.path(), &model);
    let cfg = cfg.to_str().expect("utf-8 path");

    let ns = Namespace::new();
    let out = dir.path().join("rec");
    let frames = (STEPS * DRONES).to_string();
    let mut rec = spawn_service(
        &ns,
        "det-recorder",
        "det-recorder",
        cfg,
        &[
            "--out",
            out.to_str().expect("utf-8 path"),
            "--frames",
            &frames,
            "--idle-exit-s",
            "60",
        ],
    );
    rec.expect_ready("det-recorder", T);
    let log_path = dir.path().join("detector.log");
    let mut det = spawn_detector(&ns, cfg, &log_path);
    det.expect_ready("detector", T);
    let read_log = || std::fs::read_to_string(&log_path).unwrap_or_default();
    // Logged (unbuffered stderr) before the ready line is printed.
    let log = read_log();
    let found = log
        .lines()
        .find(|l| l.contains("detector: 4 drones"))
        .unwrap_or_else(|| panic!("no `detector: 4 drones, layout ...` line in its log:\n{log}"));
    // YOLOv8 layout, one class, at the export's own input size (strides 8, 16, 32 at 832:
    // 104^2 + 52^2 + 26^2 = 14196 anchors, which the model's output shape says).
    assert!(
        found.contains("layout Yolov8 { classes: 1 }, input 832x832"),
        "the detector's description line: {found:?}\n{log}"
    );
    let mut ingest = spawn_service(&ns, "skyweave-ingest", "skyweave-ingest", cfg, &[]);
    let done = rec.expect_line("done", RUN, |l| l.starts_with("done "));
    assert_eq!(done, format!("done {frames}"));
    assert!(rec.wait(T).success(), "det-recorder failed");
    assert!(ingest.wait(T).success(), "ingest ended badly");
    det.signal(libc::SIGTERM);
    assert!(det.wait(T).success(), "the detector ended badly");
    let log = read_log();
    assert!(
        !log.contains("ERROR") && !log.contains("WARN"),
        "the detector logged trouble:\n{log}"
    );

    let gt = read_ground_truth(&out.join("labels")).expect("labels");
    let preds = read_predictions(&out.join("predictions"), &gt).expect("predictions");
    assert!(
        gt.malformed.is_empty() && preds.malformed.is_empty(),
        "{:?} {:?}",
        gt.malformed,
        preds.malformed
    );
    assert_eq!(gt.images as u64, STEPS * DRONES);
    // Every frame got an answer with boxes decoded from the export (at 0.001 an untrained
    // head scores above the threshold nearly everywhere), each inside its frame (the
    // recorder normalises by the frame size: [0, 1]).
    assert!(
        preds.boxes.len() as u64 >= STEPS * DRONES,
        "{} boxes in {} frames",
        preds.boxes.len(),
        gt.images
    );
    let files = std::fs::read_dir(out.join("predictions"))
        .expect("predictions dir")
        .count() as u64;
    assert_eq!(files, STEPS * DRONES);
    for b in &preds.boxes {
        let [x1, y1, x2, y2] = [b.bbox.x1, b.bbox.y1, b.bbox.x2, b.bbox.y2];
        assert!(
            x1.is_finite() && y1.is_finite() && x2.is_finite() && y2.is_finite(),
            "{b:?}"
        );
        assert!(
            x1 >= -1e-4 && y1 >= -1e-4 && x2 <= 1.0 + 1e-4 && y2 <= 1.0 + 1e-4,
            "a box outside its frame: {b:?}"
        );
        assert!(x2 >= x1 && y2 >= y1, "{b:?}");
        assert!((0.001..=1.0).contains(&b.score), "{b:?}");
    }

    // skyweave-eval detect on the same files, as a user runs it.
    let eval = Command::new(bin("skyweave-eval"))
        .arg("detect")
        .arg(out.join("labels"))
        .arg(out.join("predictions"))
        .output()
        .expect("run skyweave-eval");
    let text = String::from_utf8_lossy(&eval.stdout);
    assert!(
        eval.status.success(),
        "skyweave-eval detect failed: {text}\n{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    eprintln!("skyweave-eval detect on the untrained export:\n{text}");
    let header = format!(
        "{} images, {} ground-truth boxes, {} predictions;",
        gt.images,
        gt.boxes.len(),
        preds.boxes.len()
    );
    assert!(
        text.starts_with(&header),
        "skyweave-eval detect did not read the recorder's files as the test did ({header}):\n{text}"
    );
    assert!(
        text.lines().any(|l| l.starts_with("all ")),
        "no `all` row:\n{text}"
    );
}
