//! The detector as a process: four drones' frames from `skyweave-ingest` through the
//! `yolov8.onnx` fixture model (constant boxes, see tools/make-detector-fixtures.py) to
//! `drone/{d}/detections`, read by the `det-listen` helper; a late drone, a bad frame size,
//! SIGKILL and restart, and what makes it refuse to start.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use skyweave_tests::proc::{Namespace, Proc, bin};

const T: Duration = Duration::from_secs(30);
const FIXTURE: &str = "services/detector/tests/fixtures/yolov8.onnx";

const DRONES: [&str; 4] = [
    "[[drone]]\nid = 0\nstart = [10.0, 10.0, 15.0]\nyaw_deg = -135.0\n",
    "[[drone]]\nid = 1\nstart = [-10.0, 10.0, 15.0]\nyaw_deg = -45.0\n",
    "[[drone]]\nid = 2\nstart = [-10.0, -10.0, 15.0]\nyaw_deg = 45.0\n",
    "[[drone]]\nid = 3\nstart = [10.0, -10.0, 15.0]\nyaw_deg = 135.0\n",
];

/// A small deployment: 10 Hz, 128x72 cameras, the fixture model; `drones` of the four;
/// `detector` extra lines of `[detector]`; `drone1_camera` a camera of drone 1's own.
fn write_config(
    dir: &Path,
    name: &str,
    drones: usize,
    detector: &str,
    drone1_camera: Option<(u32, u32)>,
) -> String {
    let mut s = format!(
        "[fabric]\nrate_hz = 10.0\nhealth_interval_ms = 200\n\n[camera]\nwidth = 128\nheight = 72\n\n\
         [sim]\nactors = 2\ntrees = 0\n\n[detector]\nmodel = \"{FIXTURE}\"\nintra_threads = 1\nconf_threshold = 0.25\n{detector}\n"
    );
    for (i, d) in DRONES.iter().take(drones).enumerate() {
        s.push_str(d);
        if i == 1
            && let Some((w, h)) = drone1_camera
        {
            s.push_str(&format!("camera = {{ width = {w}, height = {h} }}\n"));
        }
    }
    let p = dir.join(name);
    std::fs::write(&p, s).expect("write config");
    p.display().to_string()
}

fn spawn(ns: &Namespace, program: &str, name: &str, config: &str) -> Proc {
    let mut c = ns.command(bin(program));
    c.arg("--config").arg(config);
    Proc::spawn(name, c)
}

fn detector(ns: &Namespace, config: &str) -> Proc {
    let mut p = spawn(ns, "skyweave-detector", "detector", config);
    p.expect_line("ready", T, |l| l.starts_with("detector ready"));
    p
}

/// A `det ...` line of det-listen.
#[derive(Debug)]
struct Det {
    drone: u32,
    seq: u64,
    n: usize,
    z: f64,
    camw: u32,
    trace_ok: bool,
    boxes: String,
}

fn field<'a>(l: &'a str, key: &str) -> Option<&'a str> {
    l.split_whitespace()
        .find_map(|w| w.strip_prefix(key)?.strip_prefix('='))
}

fn parse_det(l: &str) -> Option<Det> {
    let mut w = l.split_whitespace();
    if w.next()? != "det" {
        return None;
    }
    Some(Det {
        drone: w.next()?.parse().ok()?,
        seq: field(l, "seq")?.parse().ok()?,
        n: field(l, "n")?.parse().ok()?,
        z: field(l, "z")?.parse().ok()?,
        camw: field(l, "camw")?.parse().ok()?,
        trace_ok: field(l, "trace")? == "ok",
        boxes: field(l, "boxes").unwrap_or("").to_string(),
    })
}

fn counter(l: &str, key: &str) -> Option<u64> {
    l.strip_prefix("health ")?;
    field(l, key)?.parse().ok()
}

/// Reads det-listen lines for `dur` (or until `enough` says so); returns the detections.
fn collect(p: &mut Proc, dur: Duration, enough: impl Fn(&[Det]) -> bool) -> Vec<Det> {
    let end = Instant::now() + dur;
    let mut out = Vec::new();
    while Instant::now() < end && !enough(&out) {
        let left = end.saturating_duration_since(Instant::now());
        let l = p.expect_line("a line", left.max(Duration::from_millis(1)) + T, |_| true);
        if let Some(d) = parse_det(&l) {
            out.push(d);
        }
    }
    out
}

fn health_where(p: &mut Proc, what: &str, pred: impl Fn(&str) -> bool) -> String {
    p.expect_line(what, T, |l| l.starts_with("health ") && pred(l))
}

// The fixture's boxes in a 128x72 drone's pixels (the 256x144 mosaic letterboxed into 64x64:
// 4 drone pixels per model pixel).
const BOXES: [&str; 4] = [
    "32.0,16.0,48.0,48.0,0.90,0",
    "32.0,24.0,64.0,56.0,0.80,1",
    "",
    "72.0,32.0,88.0,64.0,0.70,0;0.0,16.0,32.0,48.0,0.50,1",
];

#[test]
fn four_drones_get_their_own_detections_with_the_frames_origin() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = write_config(dir.path(), "four.toml", 4, "batch_timeout_ms = 80", None);
    let _ingest = spawn(&ns, "skyweave-ingest", "ingest", &cfg);
    let _det = detector(&ns, &cfg);
    let mut listen = spawn(&ns, "det-listen", "listen", &cfg);
    let dets = collect(&mut listen, T, |d| {
        (0..4).all(|k| d.iter().filter(|x| x.drone == k).count() >= 3)
    });
    for k in 0..4u32 {
        let mine: Vec<&Det> = dets.iter().filter(|d| d.drone == k).collect();
        assert!(mine.len() >= 3, "drone {k}: {mine:?}");
        for d in &mine {
            assert!(
                d.trace_ok,
                "drone {k}: trace or capture time not carried: {d:?}"
            );
            assert_eq!(d.camw, 128, "drone {k}: camera not carried: {d:?}");
            assert!(
                (d.z - 15.0).abs() < 0.5,
                "drone {k}: pose not carried: {d:?}"
            );
            assert!(d.seq > 0);
            assert_eq!(d.boxes, BOXES[k as usize], "drone {k}: {d:?}");
            assert_eq!(
                d.n,
                BOXES[k as usize]
                    .split(';')
                    .filter(|s| !s.is_empty())
                    .count()
            );
        }
        // One batch per ingest step: a drone's sequence numbers rise.
        assert!(
            mine.windows(2).all(|w| w[1].seq > w[0].seq),
            "drone {k}: {mine:?}"
        );
    }
    let h = health_where(&mut listen, "full batches", |l| {
        counter(l, "batches_full").is_some_and(|n| n >= 3)
    });
    assert!(counter(&h, "frames_in").is_some_and(|n| n >= 12), "{h}");
    assert_eq!(counter(&h, "frames_invalid"), Some(0), "{h}");
    assert!(
        counter(&h, "detections_out").is_some_and(|n| n >= 3 * 4),
        "{h}"
    );
    assert!(counter(&h, "infer_us").is_some(), "{h}");
}

#[test]
fn a_drone_that_never_publishes_does_not_stall_the_others() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    // The timeout is longer than a frame period (100 ms): were every batch to wait for the
    // missing drone, the others would get a detection every 300 ms at best.
    let det_cfg = write_config(dir.path(), "det.toml", 4, "batch_timeout_ms = 300", None);
    let ingest_cfg = write_config(dir.path(), "ingest.toml", 3, "", None);
    let _ingest = spawn(&ns, "skyweave-ingest", "ingest", &ingest_cfg);
    let _det = detector(&ns, &det_cfg);
    let mut listen = spawn(&ns, "det-listen", "listen", &det_cfg);
    // Past the first timed-out batches.
    health_where(&mut listen, "partial batches", |l| {
        counter(l, "batches_partial").is_some_and(|n| n >= 4)
    });
    let t0 = Instant::now();
    let dets = collect(&mut listen, Duration::from_secs(3), |_| false);
    let secs = t0.elapsed().as_secs_f64();
    assert!(
        dets.iter().all(|d| d.drone != 3),
        "drone 3 never sent a frame"
    );
    for k in 0..3u32 {
        let n = dets.iter().filter(|d| d.drone == k).count();
        assert!(
            n as f64 >= 6.0 * secs,
            "drone {k}: {n} detections in {secs:.1} s at 10 Hz"
        );
        assert!(
            dets.iter()
                .filter(|d| d.drone == k)
                .all(|d| d.boxes == BOXES[k as usize] && d.trace_ok)
        );
    }
    let h = health_where(&mut listen, "counters", |_| true);
    assert_eq!(counter(&h, "batches_full"), Some(0), "{h}");
    assert!(
        counter(&h, "quadrants_empty").is_some_and(|n| n >= 20),
        "{h}"
    );
    assert_eq!(counter(&h, "drones_absent"), Some(1), "{h}");
}

#[test]
fn a_frame_of_the_wrong_size_is_counted_and_the_batch_goes_on() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let det_cfg = write_config(dir.path(), "det.toml", 4, "batch_timeout_ms = 60", None);
    let ingest_cfg = write_config(dir.path(), "ingest.toml", 4, "", Some((64, 36)));
    let _ingest = spawn(&ns, "skyweave-ingest", "ingest", &ingest_cfg);
    let _det = detector(&ns, &det_cfg);
    let mut listen = spawn(&ns, "det-listen", "listen", &det_cfg);
    let dets = collect(&mut listen, T, |d| {
        [0u32, 2, 3]
            .iter()
            .all(|k| d.iter().filter(|x| x.drone == *k).count() >= 3)
    });
    assert!(
        dets.iter().all(|d| d.drone != 1),
        "drone 1's frames are the wrong size"
    );
    health_where(&mut listen, "invalid frames counted", |l| {
        counter(l, "frames_invalid").is_some_and(|n| n >= 3)
    });
}

#[test]
fn a_detector_killed_with_sigkill_and_restarted_resumes() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = write_config(dir.path(), "four.toml", 4, "batch_timeout_ms = 80", None);
    let _ingest = spawn(&ns, "skyweave-ingest", "ingest", &cfg);
    let mut det = detector(&ns, &cfg);
    let mut listen = spawn(&ns, "det-listen", "listen", &cfg);
    let before = collect(&mut listen, T, |d| {
        d.iter().filter(|x| x.drone == 0).count() >= 3
    });
    let last = before.iter().map(|d| d.seq).max().unwrap_or(0);
    det.signal(libc::SIGKILL);
    det.wait(T);
    let restarted = Instant::now();
    let _det2 = detector(&ns, &cfg);
    let after = collect(&mut listen, T, |d| {
        (0..4).all(|k| d.iter().any(|x| x.drone == k && x.seq > last))
    });
    let took = restarted.elapsed();
    for k in 0..4u32 {
        assert!(
            after
                .iter()
                .any(|d| d.drone == k && d.seq > last && d.boxes == BOXES[k as usize]),
            "drone {k} got nothing new after the restart: {after:?}"
        );
    }
    assert!(took < Duration::from_secs(5), "back after {took:?}");
    eprintln!("detector back in the flow {took:?} after the restart");
}

fn run_to_exit(config: &str, env: &[(&str, &str)]) -> (Option<i32>, String) {
    let ns = Namespace::new();
    let mut c: Command = ns.command(bin("skyweave-detector"));
    c.arg("--config").arg(config);
    for (k, v) in env {
        c.env(k, v);
    }
    let out = c.output().expect("run detector");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn error_line(stderr: &str) -> String {
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "one error line expected: {stderr}");
    errors[0].to_string()
}

#[test]
fn a_detector_that_cannot_start_exits_2_naming_the_file_and_the_fix() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = write_config(dir.path(), "missing.toml", 4, "", None);
    let text = std::fs::read_to_string(&missing)
        .unwrap()
        .replace(FIXTURE, "models/no-such.onnx");
    std::fs::write(&missing, text).unwrap();
    let (code, err) = run_to_exit(&missing, &[]);
    assert_eq!(code, Some(2), "{err}");
    let l = error_line(&err);
    assert!(
        l.contains("models/no-such.onnx") && l.contains("detector.model"),
        "{l}"
    );

    let bad = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(&missing).unwrap().replace(
        "models/no-such.onnx",
        "services/detector/tests/fixtures/bad-layout.onnx",
    );
    std::fs::write(&bad, text).unwrap();
    let (code, err) = run_to_exit(&bad.display().to_string(), &[]);
    assert_eq!(code, Some(2), "{err}");
    let l = error_line(&err);
    assert!(
        l.contains("bad-layout.onnx") && l.contains("no known layout"),
        "{l}"
    );

    let good = write_config(dir.path(), "good.toml", 4, "", None);
    let (code, err) = run_to_exit(
        &good,
        &[("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")],
    );
    assert_eq!(code, Some(2), "{err}");
    let l = error_line(&err);
    assert!(
        l.contains("/nonexistent/libonnxruntime.so") && l.contains("cargo xtask setup"),
        "{l}"
    );

    let cuda = write_config(
        dir.path(),
        "cuda.toml",
        4,
        "execution_provider = \"cuda\"",
        None,
    );
    let (code, err) = run_to_exit(&cuda, &[]);
    assert_eq!(code, Some(2), "{err}");
    let l = error_line(&err);
    assert!(l.contains("cuda"), "{l}");
}
