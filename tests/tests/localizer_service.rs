//! `skyweave-localizer --drone 0` as a real process, fed frame by frame by `tracks-feed`
//! (two people at known foot points, a box above the horizon and a grazing one; the feeder
//! sends a frame once the targets of the previous one came back, and prints every `targets`
//! message and heartbeat it receives). Also the file mode (`--jsonl`) as a process, and the
//! whole chain ingest -> detector (fixture) -> tracker -> localizer -> `loc-recorder`, whose
//! records `skyweave-eval localize --records` reads.

use std::io::Write;
use std::process::Stdio;
use std::time::Duration;

use skyweave_tests::fabric::{
    FABRIC, command, config, expect_answers, restart_under_feed, run_to_exit, spawn_service,
};
use skyweave_tests::lines::{collect_until_done, expect_counters, health_counter, parse_line};
use skyweave_tests::proc::{Namespace, Proc, bin};

const T: Duration = Duration::from_secs(20);

fn localizer(ns: &Namespace, name: &str) -> Proc {
    spawn_service(
        ns,
        name,
        "skyweave-localizer",
        &config(FABRIC),
        &["--drone", "0"],
    )
}

fn feeder(ns: &Namespace, args: &[&str]) -> Proc {
    let mut p = spawn_service(ns, "tracks-feed", "tracks-feed", &config(FABRIC), args);
    p.expect_ready("tracks-feed", T);
    p
}

/// One `targets ...` line of the feeder.
#[derive(Debug)]
struct Line {
    seq: u64,
    origin_ok: bool,
    trace_ok: bool,
    horizon: u32,
    grazing: u32,
    /// `(track id, error m)`.
    targets: Vec<(u64, f64)>,
}

fn parse(line: &str) -> Option<Line> {
    let f = parse_line(line);
    if f.kind != "targets" {
        return None;
    }
    let targets = match f.get("targets")? {
        "-" => Vec::new(),
        list => list
            .split(',')
            .map(|t| {
                let (id, err) = t.split_once(':')?;
                Some((id.parse().ok()?, err.parse().ok()?))
            })
            .collect::<Option<_>>()?,
    };
    Some(Line {
        seq: f.num("seq")?,
        origin_ok: f.get("origin_ok")? == "1",
        trace_ok: f.get("trace_ok")? == "1",
        horizon: f.num("horizon")?,
        grazing: f.num("grazing")?,
        targets,
    })
}

/// The feeder's `targets` lines until `done`.
fn collect(feed: &mut Proc) -> Vec<Line> {
    collect_until_done(feed, "targets", T, parse)
}

fn check_frame(l: &Line) {
    assert!(l.origin_ok, "origin not carried: {l:?}");
    assert!(l.trace_ok, "trace not carried or not stamped: {l:?}");
    assert_eq!((l.horizon, l.grazing), (1, 1), "{l:?}");
    let ids: Vec<u64> = l.targets.iter().map(|t| t.0).collect();
    assert_eq!(ids, [1, 2], "{l:?}");
    for &(id, err) in &l.targets {
        // Only the f32 box corners round: well under a millimetre at 36 m.
        assert!(err < 1e-3, "track {id} {err} m off: {l:?}");
    }
}

#[test]
fn tracks_become_targets_at_the_true_foot_points_with_origin_and_refusals_counted() {
    let ns = Namespace::new();
    let _loc = localizer(&ns, "localizer");
    let mut feed = feeder(
        &ns,
        &[
            "--frames",
            "24",
            "--bad",
            "5:corrupt",
            "--bad",
            "9:drone",
            "--bad",
            "13:camera",
            "--skip",
            "20",
            "--skip",
            "21",
            "--health",
            "localizer-0",
        ],
    );
    let lines = collect(&mut feed);
    let seqs: Vec<u64> = lines.iter().map(|l| l.seq).collect();
    assert_eq!(
        seqs,
        (1..=24)
            .filter(|s| ![20, 21].contains(s))
            .collect::<Vec<_>>(),
        "one targets message per good frame, none for the bad or never sent ones"
    );
    for l in &lines {
        check_frame(l);
    }
    let health = expect_counters(
        &mut feed,
        T,
        &[
            ("messages_in", 25),
            ("messages_gap", 2),
            ("messages_out", 22),
            ("targets_out", 44),
            ("rejected_horizon", 22),
            ("rejected_grazing", 22),
            ("corrupt_list", 1),
            ("wrong_drone", 1),
            ("invalid_camera", 1),
        ],
    );
    // Still the same process, still beating.
    let pid = health_counter(&health, "pid");
    let beat = health_counter(&health, "beat");
    feed.expect_line("a later heartbeat of the same localizer", T, |l| {
        health_counter(l, "pid") == pid && health_counter(l, "beat") > beat
    });
}

#[test]
fn a_localizer_killed_mid_stream_is_restarted_and_publishes_again_within_a_second() {
    let ns = Namespace::new();
    let first = localizer(&ns, "localizer-a");
    let mut feed = feeder(&ns, &["--reply-timeout-ms", "50"]);
    let back = restart_under_feed(&mut feed, first, "targets", T, || {
        localizer(&ns, "localizer-b")
    });
    let took = back.took;
    eprintln!("the restarted localizer published after {took:?}");
    assert!(
        took < Duration::from_secs(1),
        "the restarted localizer took {took:?} to publish"
    );
    let l = parse(&back.answer).expect("targets line");
    check_frame(&l);
    for l in expect_answers(&mut feed, "targets", 10, l.seq, T) {
        check_frame(&parse(&l).expect("targets line"));
    }
}

#[test]
fn sigterm_ends_the_localizer_with_exit_0() {
    let ns = Namespace::new();
    let mut loc = localizer(&ns, "localizer");
    let mut feed = feeder(&ns, &["--frames", "3"]);
    feed.expect_line("done", T, |l| l == "done");
    loc.signal(libc::SIGTERM);
    assert_eq!(loc.wait(T).code(), Some(0));
}

#[test]
fn a_localizer_for_a_drone_missing_from_the_config_exits_2_naming_file_and_flag() {
    let ns = Namespace::new();
    let out = run_to_exit(command(
        &ns,
        "skyweave-localizer",
        &config(FABRIC),
        &["--drone", "9"],
    ));
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    let line = out.error_line();
    assert!(
        line.contains("fabric.toml") && line.contains("--drone") && line.contains("id = 9"),
        "{line}"
    );
}

#[test]
fn jsonl_mode_answers_every_line_and_goes_on_after_bad_ones() {
    let good = r#"{"u": 320, "v": 180, "pose": {"x": 1, "y": 2, "z": 10, "roll": 0, "pitch": 0, "yaw": 0}, "off_nadir_deg": 45, "camera": {"fx": 320, "fy": 320, "cx": 320, "cy": 180, "width": 640, "height": 360, "mount": "gimbal"}}"#;
    let horizon = good.replace("45,", "90,");
    let input = format!("{good}\n{{\"u\": 1\n{horizon}\n{good}\n");
    let mut child = std::process::Command::new(bin("skyweave-localizer"))
        .arg("--jsonl")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4, "{lines:?}");
    for i in [0, 3] {
        assert!(
            (lines[i]["x"].as_f64().unwrap() - 11.0).abs() < 1e-9,
            "{lines:?}"
        );
        assert!(
            (lines[i]["y"].as_f64().unwrap() - 2.0).abs() < 1e-9,
            "{lines:?}"
        );
    }
    assert_eq!(lines[1]["line"], 2);
    assert!(lines[1]["error"].is_string());
    assert_eq!(lines[2], serde_json::json!({"error": "horizon", "line": 3}));
    // A file that cannot be opened: exit 2.
    let out = std::process::Command::new(bin("skyweave-localizer"))
        .args(["--jsonl", "/nonexistent/in.jsonl"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn the_whole_chain_from_the_simulator_to_recorded_targets() {
    const STEPS: u64 = 40;
    const FRAMES: u64 = 5;
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    // One drone, small frames, the detector fixture (one constant box on drone 0).
    let cfg = dir.path().join("chain.toml");
    std::fs::write(
        &cfg,
        format!(
            "[fabric]\nrate_hz = 10.0\nhealth_interval_ms = 200\n\n[camera]\nwidth = 128\nheight = 72\n\n\
             [ingest]\npacing = \"consumers\"\nmax_steps = {STEPS}\n\n\
             [sim]\nseed = 7\nactors = 3\ntrees = 0\nhalf_extent = [8.0, 8.0]\n\n\
             [detector]\nmodel = \"services/detector/tests/fixtures/yolov8.onnx\"\nintra_threads = 1\n\
             batch_timeout_ms = 2000\n\n\
             [[drone]]\nid = 0\nstart = [10.0, 10.0, 15.0]\nyaw_deg = -135.0\n"
        ),
    )
    .expect("write config");
    let cfg = cfg.display().to_string();
    let spawn = |program: &str, extra: &[&str]| spawn_service(&ns, program, program, &cfg, extra);
    let records = dir.path().join("records.jsonl");
    let frames = FRAMES.to_string();
    let mut rec = spawn(
        "loc-recorder",
        &["--out", records.to_str().unwrap(), "--frames", &frames],
    );
    rec.expect_ready("loc-recorder", T);
    let _loc = spawn("skyweave-localizer", &["--drone", "0"]);
    let _trk = spawn("skyweave-tracker", &["--drone", "0"]);
    let mut det = spawn("skyweave-detector", &[]);
    det.expect_ready("detector", T);
    // Give the tracker and the localizer time to subscribe; frames before are dropped.
    std::thread::sleep(Duration::from_millis(500));
    let _ingest = spawn("skyweave-ingest", &[]);
    rec.expect_line("done", Duration::from_secs(60), |l| l.starts_with("done "));
    assert!(rec.wait(T).success());

    let f = std::fs::File::open(&records).expect("records");
    let (recs, bad) =
        skyweave_eval::localize::read_records(std::io::BufReader::new(f)).expect("read");
    assert!(bad.is_empty(), "{bad:?}");
    assert_eq!(recs.len(), FRAMES as usize);
    for r in &recs {
        assert_eq!(r.drone, 0);
        assert_eq!(r.actors.len(), 3, "{r:?}");
        // The fixture's one box on drone 0 became one track, one target on the ground.
        assert_eq!(r.targets.len(), 1, "{r:?}");
        let t = r.targets[0];
        assert!(t.x.is_finite() && t.y.is_finite(), "{r:?}");
        // Drone at (10, 10), 15 m up, facing the origin: the target is in front of it.
        assert!(((t.x - 10.0).hypot(t.y - 10.0)) < 60.0, "{r:?}");
    }
    let seqs: Vec<u64> = recs.iter().map(|r| r.seq).collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
}
