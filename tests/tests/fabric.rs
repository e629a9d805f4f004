//! The fabric across real processes and real shared memory.

use std::time::Duration;

use skyweave_tests::proc::{Namespace, Proc, bin, repo};

const T: Duration = Duration::from_secs(20);

fn config() -> String {
    repo()
        .join("tests/configs/fabric.toml")
        .display()
        .to_string()
}

fn peer(ns: &Namespace, name: &str, args: &[&str]) -> Proc {
    let mut c = ns.command(bin("fabric-peer"));
    c.arg("--config").arg(config()).args(args);
    Proc::spawn(name, c)
}

fn seq_of(line: &str, kind: &str) -> Option<u64> {
    line.strip_prefix(kind)?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[test]
fn every_message_type_crosses_between_processes_intact() {
    let ns = Namespace::new();
    let mut rx = peer(&ns, "recv", &["recv-all", "--count", "5"]);
    rx.expect_line("ready", T, |l| l == "ready");
    let mut tx = peer(&ns, "send", &["send-all", "--count", "5"]);
    assert!(tx.wait(T).success(), "sender failed");
    let status = rx.wait(T);
    assert!(status.success(), "receiver failed: {:?}", rx.seen);
    for kind in [
        "detections",
        "tracks",
        "targets",
        "command",
        "select",
        "global",
        "truth",
        "health",
        "frame",
    ] {
        assert!(
            rx.seen.contains(&format!("received {kind} 5")),
            "{kind} not received 5 times: {:?}",
            rx.seen
        );
    }
    assert!(rx.seen.iter().any(|l| l == "ok"));
}

#[test]
fn killed_publisher_is_restarted_and_the_subscriber_receives_the_new_stream() {
    let ns = Namespace::new();
    let mut rx = peer(&ns, "listen", &["listen"]);
    rx.expect_line("ready", T, |l| l == "ready");
    let a = peer(&ns, "stream-a", &["stream", "--rate", "200"]);
    rx.expect_line("frame >= 20 from the first publisher", T, |l| {
        seq_of(l, "frame ").is_some_and(|s| s >= 20)
    });
    a.signal(libc::SIGKILL);
    drop(a);
    let _b = peer(&ns, "stream-b", &["stream", "--rate", "200"]);
    // The new stream starts again at 1; the subscriber must see its low sequence numbers.
    rx.expect_line("frame < 10 from the restarted publisher", T, |l| {
        seq_of(l, "frame ").is_some_and(|s| s < 10)
    });
    rx.expect_line("frame >= 20 from the restarted publisher", T, |l| {
        seq_of(l, "frame ").is_some_and(|s| s >= 20)
    });
    rx.expect_line("detections from the restarted publisher", T, |l| {
        seq_of(l, "det ").is_some_and(|s| s >= 20)
    });
}

#[test]
fn killed_subscriber_is_restarted_and_reconnects() {
    let ns = Namespace::new();
    let _tx = peer(&ns, "stream", &["stream", "--rate", "200"]);
    let mut first = peer(&ns, "listen-1", &["listen", "--name", "listen-1"]);
    first.expect_line("a frame", T, |l| l.starts_with("frame "));
    first.signal(libc::SIGKILL);
    first.wait(T);
    let mut second = peer(&ns, "listen-2", &["listen", "--name", "listen-1"]);
    second.expect_line("ready", T, |l| l == "ready");
    let mut frames = 0;
    while frames < 20 {
        second.expect_line("a frame", T, |l| l.starts_with("frame "));
        frames += 1;
    }
}

#[test]
fn sigterm_ends_a_service_with_exit_0_and_releases_its_shared_memory() {
    let ns = Namespace::new();
    let mut svc = peer(&ns, "listen", &["listen"]);
    svc.expect_line("ready", T, |l| l == "ready");
    assert!(
        !ns.shm_files().is_empty(),
        "the service should hold shared memory while it runs"
    );
    svc.signal(libc::SIGTERM);
    let status = svc.wait(T);
    assert_eq!(status.code(), Some(0), "SIGTERM should end it with 0");
    // iceoryx2 keeps one process-wide management segment per fabric; everything of the node
    // and its services must be gone.
    let left = ns.leftover_shm();
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn a_frame_whose_header_disagrees_with_its_payload_is_counted_and_skipped() {
    let ns = Namespace::new();
    let mut rx = peer(&ns, "listen", &["listen"]);
    rx.expect_line("ready", T, |l| l == "ready");
    let mut tx = peer(&ns, "bad", &["send-bad-frame"]);
    let invalid = rx.expect_line("invalid frame", T, |l| l.starts_with("invalid "));
    assert!(invalid.contains("needs"), "{invalid}");
    rx.expect_line("the good frame after it", T, |l| {
        seq_of(l, "frame ") == Some(2)
    });
    assert!(tx.wait(T).success());
    assert!(
        !rx.seen.iter().any(|l| seq_of(l, "frame ") == Some(1)),
        "the bad frame was used"
    );
}

#[test]
fn a_bad_config_exits_2_naming_file_key_and_problem() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cases = [
        (
            "unknown.toml",
            "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\nspeeed = 3\n",
            "speeed",
        ),
        (
            "range.toml",
            "[fabric]\nrate_hz = -5.0\n[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n",
            "fabric.rate_hz",
        ),
        (
            "camera.toml",
            "[camera]\nhfov_deg = 400.0\n[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n",
            "camera.hfov_deg",
        ),
    ];
    for (file, text, key) in cases {
        let path = dir.path().join(file);
        std::fs::write(&path, text).expect("write config");
        for program in ["skyweave", "fabric-peer"] {
            let mut c = ns.command(bin(program));
            if program == "skyweave" {
                c.arg("probe").arg("--config").arg(&path);
            } else {
                c.arg("--config").arg(&path).arg("listen");
            }
            let out = c.output().expect("run");
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{program} {file}: {stderr}");
            let line = stderr
                .lines()
                .find(|l| l.starts_with("error:"))
                .unwrap_or_else(|| panic!("no error line: {stderr}"));
            assert!(
                line.contains(file) && line.contains(key),
                "{program}: {line}"
            );
        }
    }
}
