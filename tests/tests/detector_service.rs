//! The detector as a process: four drones' frames from `skyweave-ingest` through the
//! `yolov8.onnx` fixture model (constant boxes, see tools/make-detector-fixtures.py) to
//! `drone/{d}/detections`, read by the `det-listen` helper; a late drone, a bad frame size,
//! SIGKILL and restart, and what makes it refuse to start.

use std::path::Path;
use std::time::{Duration, Instant};

use skyweave_tests::fabric::{Exit, command, run_to_exit, spawn_service};
use skyweave_tests::lines::{expect_health, health_counter, parse_line};
use skyweave_tests::proc::{Namespace, Proc};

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

fn detector(ns: &Namespace, config: &str) -> Proc {
    let mut p = spawn_service(ns, "detector", "skyweave-detector", config, &[]);
    p.expect_ready("detector", T);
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

fn parse_det(l: &str) -> Option<Det> {
    let f = parse_line(l);
    if f.kind != "det" {
        return None;
    }
    Some(Det {
        drone: f.word(0)?.parse().ok()?,
        seq: f.num("seq")?,
        n: f.num("n")?,
        z: f.num("z")?,
        camw: f.num("camw")?,
        trace_ok: f.get("trace")? == "ok",
        boxes: f.get("boxes").unwrap_or("").to_string(),
    })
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
    let _ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &cfg, &[]);
    let _det = detector(&ns, &cfg);
    let mut listen = spawn_service(&ns, "listen", "det-listen", &cfg, &[]);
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
    let h = expect_health(&mut listen, "full batches", T, |l| {
        health_counter(l, "batches_full").is_some_and(|n| n >= 3)
    });
    assert!(
        health_counter(&h, "frames_in").is_some_and(|n| n >= 12),
        "{h}"
    );
    assert_eq!(health_counter(&h, "frames_invalid"), Some(0), "{h}");
    assert!(
        health_counter(&h, "detections_out").is_some_and(|n| n >= 3 * 4),
        "{h}"
    );
    assert!(health_counter(&h, "infer_us").is_some(), "{h}");
}

#[test]
fn a_drone_that_never_publishes_does_not_stall_the_others() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    // The timeout is longer than a frame period (100 ms): were every batch to wait for the
    // missing drone, the others would get a detection every 300 ms at best.
    let det_cfg = write_config(dir.path(), "det.toml", 4, "batch_timeout_ms = 300", None);
    let ingest_cfg = write_config(dir.path(), "ingest.toml", 3, "", None);
    let _ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &ingest_cfg, &[]);
    let _det = detector(&ns, &det_cfg);
    let mut listen = spawn_service(&ns, "listen", "det-listen", &det_cfg, &[]);
    // Past the first timed-out batches.
    expect_health(&mut listen, "partial batches", T, |l| {
        health_counter(l, "batches_partial").is_some_and(|n| n >= 4)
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
    let h = expect_health(&mut listen, "counters", T, |_| true);
    assert_eq!(health_counter(&h, "batches_full"), Some(0), "{h}");
    assert!(
        health_counter(&h, "quadrants_empty").is_some_and(|n| n >= 20),
        "{h}"
    );
    assert_eq!(health_counter(&h, "drones_absent"), Some(1), "{h}");
}

#[test]
fn a_frame_of_the_wrong_size_is_counted_and_the_batch_goes_on() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let det_cfg = write_config(dir.path(), "det.toml", 4, "batch_timeout_ms = 60", None);
    let ingest_cfg = write_config(dir.path(), "ingest.toml", 4, "", Some((64, 36)));
    let _ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &ingest_cfg, &[]);
    let _det = detector(&ns, &det_cfg);
    let mut listen = spawn_service(&ns, "listen", "det-listen", &det_cfg, &[]);
    let dets = collect(&mut listen, T, |d| {
        [0u32, 2, 3]
            .iter()
            .all(|k| d.iter().filter(|x| x.drone == *k).count() >= 3)
    });
    assert!(
        dets.iter().all(|d| d.drone != 1),
        "drone 1's frames are the wrong size"
    );
    expect_health(&mut listen, "invalid frames counted", T, |l| {
        health_counter(l, "frames_invalid").is_some_and(|n| n >= 3)
    });
}

#[test]
fn a_detector_killed_with_sigkill_and_restarted_resumes() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = write_config(dir.path(), "four.toml", 4, "batch_timeout_ms = 80", None);
    let _ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &cfg, &[]);
    let mut det = detector(&ns, &cfg);
    let mut listen = spawn_service(&ns, "listen", "det-listen", &cfg, &[]);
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

fn detector_exit(config: &str, env: &[(&str, &str)]) -> Exit {
    let ns = Namespace::new();
    let mut c = command(&ns, "skyweave-detector", config, &[]);
    c.envs(env.iter().copied());
    run_to_exit(c)
}

#[test]
fn a_detector_that_cannot_start_exits_2_naming_the_file_and_the_fix() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = write_config(dir.path(), "missing.toml", 4, "", None);
    let text = std::fs::read_to_string(&missing)
        .unwrap()
        .replace(FIXTURE, "models/no-such.onnx");
    std::fs::write(&missing, text).unwrap();
    let out = detector_exit(&missing, &[]);
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    let l = out.error_line();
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
    let out = detector_exit(&bad.display().to_string(), &[]);
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    let l = out.error_line();
    assert!(
        l.contains("bad-layout.onnx") && l.contains("no known layout"),
        "{l}"
    );

    let good = write_config(dir.path(), "good.toml", 4, "", None);
    let out = detector_exit(
        &good,
        &[("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")],
    );
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    let l = out.error_line();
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
    let out = detector_exit(&cuda, &[]);
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    let l = out.error_line();
    assert!(l.contains("cuda"), "{l}");
}
