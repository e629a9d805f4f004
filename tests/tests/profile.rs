//! `skyweave profile` and `skyweave probe` against `skyweave up` of
//! tests/configs/small-sim.toml (two simulated drones, the whole pipeline): the profile joins
//! every stage of the frames, writes its summary, a Chrome trace with the units' real pids
//! and flows, and the breakdown PNG; the probe beside it measures a message topic's hop from
//! that topic's own send stamp, not from the capture.

use std::collections::BTreeMap;
use std::time::Duration;

use skyweave_tests::proc::{Namespace, Proc, bin};

const CONFIG: &str = "tests/configs/small-sim.toml";

/// `skyweave up`, ended with SIGTERM (its children with it) when dropped.
struct Up(Proc);

impl Drop for Up {
    fn drop(&mut self) {
        self.0.signal(libc::SIGTERM);
        let _ = self.0.wait(Duration::from_secs(20));
    }
}

/// Waits for the readiness line of every unit (`[unit] unit ready`), in whatever order.
fn wait_ready(up: &mut Proc, units: &[&str]) {
    let mut left: Vec<String> = units.iter().map(|u| format!("[{u}] {u} ready")).collect();
    while !left.is_empty() {
        let what = format!("{left:?}");
        let l = up.expect_line(&what, Duration::from_secs(90), |l| {
            left.iter().any(|w| w == l)
        });
        left.retain(|w| *w != l);
    }
}

/// The unit a process of fabric `ns` runs, from its environment and command line
/// (`skyweave-tracker --config C --drone 1` -> `tracker-1`).
fn unit_of(pid: i32, ns: &str) -> Option<String> {
    let env = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
    let want = format!("SKYWEAVE_NAMESPACE={ns}");
    if !env.split(|&b| b == 0).any(|v| v == want.as_bytes()) {
        return None;
    }
    let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let args: Vec<String> = cmd
        .split(|&b| b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    let program = args
        .first()?
        .rsplit('/')
        .next()?
        .strip_prefix("skyweave-")?;
    let drone = args
        .iter()
        .position(|a| a == "--drone")
        .and_then(|i| args.get(i + 1));
    Some(match drone {
        Some(d) => format!("{program}-{d}"),
        None => program.to_string(),
    })
}

/// Starts the fabric and waits until every unit is ready; the pid of each unit.
fn up(ns: &Namespace) -> (Up, BTreeMap<String, i32>) {
    let mut c = ns.command(bin("skyweave"));
    c.args(["up", CONFIG]);
    let mut up = Up(Proc::spawn("up", c));
    let mut pids = BTreeMap::new();
    wait_ready(
        &mut up.0,
        &[
            "ingest",
            "detector",
            "tracker-0",
            "tracker-1",
            "localizer-0",
            "localizer-1",
            "guidance-0",
            "guidance-1",
            "global-tracker",
        ],
    );
    for pid in std::fs::read_dir("/proc")
        .expect("/proc")
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
    {
        if let Some(unit) = unit_of(pid, &ns.0) {
            pids.insert(unit, pid);
        }
    }
    (up, pids)
}

fn stage<'a>(summary: &'a serde_json::Value, list: &str, key: &str) -> &'a serde_json::Value {
    summary[list]
        .as_array()
        .and_then(|v| v.iter().find(|s| s["key"] == key))
        .unwrap_or_else(|| panic!("no {key} in {list}: {summary}"))
}

#[test]
fn profile_joins_every_stage_and_writes_summary_trace_and_breakdown() {
    let ns = Namespace::new();
    let (_up, pids) = up(&ns);
    let dir = tempfile::tempdir().expect("tempdir");
    // The probe runs beside the profile (one fabric for both: the machine has two cores).
    let probe = ns
        .command(bin("skyweave"))
        .args([
            "probe",
            "--config",
            CONFIG,
            "--for",
            "10s",
            "--every",
            "20s",
            "drone/0/tracks",
            "global/tracks",
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("probe starts");
    let out = ns
        .command(bin("skyweave"))
        .args(["profile", "--config", CONFIG, "--for", "12s", "--out"])
        .arg(dir.path())
        .output()
        .expect("profile runs");
    let probe = probe.wait_with_output().expect("probe ends");
    probe_hops_start_at_the_send_stamp(&String::from_utf8_lossy(&probe.stdout));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let text = std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json");
    let s: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    assert_eq!(s["drones"], 2);
    assert!(s["frames_joined"].as_u64().unwrap_or(0) > 0, "{s}");
    // Every stage of a frame's path was seen, each named by its two stamps.
    for key in [
        "ingest",
        "hop.frame",
        "detector.wait",
        "detector.preprocess",
        "detector.inference",
        "detector.decode",
        "hop.detections",
        "tracker",
        "hop.tracks.localizer",
        "localizer",
        "hop.tracks.guidance",
        "guidance",
        "hop.targets",
        "global",
        "command.apply",
    ] {
        let st = stage(&s, "stages", key);
        assert!(st["samples"].as_u64().unwrap_or(0) > 0, "{key}: {st}");
        let line = stdout
            .lines()
            .find(|l| l.split_whitespace().next() == Some(key))
            .unwrap_or_else(|| panic!("{key} not in the table:\n{stdout}"));
        assert!(line.contains(" .. "), "{line}");
    }
    // Nothing runs a MAVLink bridge: that stage has no samples, and says so.
    assert_eq!(stage(&s, "stages", "command.setpoint")["samples"], 0);
    // End to end includes the stages on the way: capture -> tracks is at least the tracker
    // plus the detector's inference, frame by frame, so in the medians too.
    let p50 = |list: &str, key: &str| {
        stage(&s, list, key)["p50_ms"]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}: no p50"))
    };
    assert!(p50("end_to_end", "e2e.tracks") >= p50("stages", "tracker"));
    assert!(p50("end_to_end", "e2e.tracks") >= p50("stages", "detector.inference"));
    assert!(p50("end_to_end", "e2e.command") >= p50("stages", "guidance"));
    assert!(stage(&s, "end_to_end", "e2e.global")["samples"].as_u64() > Some(0));
    let b = &s["breakdown"];
    assert!(b["inference_ms"].as_f64() > Some(0.0), "{b}");
    assert!(s["profiler_cpu_percent"].as_f64().is_some());
    // The detector drops stale frames here (it is slower than 10 Hz in a debug build or on
    // two cores), and the profile says where.
    assert!(stdout.contains("dropped:"), "{stdout}");

    // The Chrome trace: one process per unit under its real pid, slices per stage, flows.
    let text = std::fs::read_to_string(dir.path().join("trace.json")).expect("trace.json");
    let t: serde_json::Value = serde_json::from_str(&text).expect("trace JSON");
    let ev = t["traceEvents"].as_array().expect("traceEvents");
    let named: BTreeMap<String, i64> = ev
        .iter()
        .filter(|e| e["ph"] == "M" && e["name"] == "process_name")
        .filter_map(|e| Some((e["args"]["name"].as_str()?.to_string(), e["pid"].as_i64()?)))
        .collect();
    for u in [
        "ingest",
        "detector",
        "tracker-0",
        "localizer-1",
        "guidance-0",
        "global-tracker",
    ] {
        assert_eq!(
            named.get(u).copied(),
            pids.get(u).map(|&p| i64::from(p)),
            "{u}: trace pid vs the pid `skyweave up` started"
        );
    }
    let slices = |name: &str| {
        ev.iter()
            .filter(|e| e["ph"] == "X" && e["name"] == name)
            .count()
    };
    for name in [
        "ingest",
        "detector.inference",
        "tracker",
        "localizer",
        "global",
    ] {
        assert!(slices(name) > 0, "no {name} slice");
    }
    let starts = ev.iter().filter(|e| e["ph"] == "s").count();
    let ends = ev.iter().filter(|e| e["ph"] == "f").count();
    assert!(
        starts > 0 && starts == ends,
        "{starts} flow starts, {ends} ends"
    );
    assert!(
        ev.iter()
            .all(|e| e["ph"] != "X" || e["dur"].as_f64() > Some(0.0))
    );

    let png = image::open(dir.path().join("breakdown.png")).expect("breakdown.png");
    assert_eq!((png.width(), png.height()), (1000, 560));
}

/// The probe's totals: on a message topic the hop is from the topic's own send stamp.
fn probe_hops_start_at_the_send_stamp(stdout: &str) {
    let totals = stdout.split("-- totals --").nth(1).expect("totals");
    for (topic, send) in [
        ("drone/0/tracks", "tracker.send"),
        ("global/tracks", "global.send"),
    ] {
        let line = totals
            .lines()
            .find(|l| l.contains(topic))
            .unwrap_or_else(|| panic!("{topic}:\n{stdout}"));
        assert!(line.contains(&format!("hop ({send} .. probe)")), "{line}");
        let num = |after: &str| -> f64 {
            line.split(after)
                .nth(1)
                .and_then(|r| r.split_whitespace().next())
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no {after:?} in {line}"))
        };
        let (hop, age) = (num("probe) p50 "), num("age (capture .. probe) p50 "));
        // A message's age includes the detector's whole batch; its last hop is far shorter
        // (before the fix the probe took the capture stamp for the send: hop == age).
        assert!(hop < age, "hop {hop} us is not below age {age} us: {line}");
    }
}
