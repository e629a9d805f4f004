//! The fabric across real processes and real shared memory.

use std::time::Duration;

use skyweave_tests::fabric::{FABRIC, command, config, run_to_exit, spawn_service};
use skyweave_tests::lines::parse_line;
use skyweave_tests::proc::{Namespace, Proc, bin};

const T: Duration = Duration::from_secs(20);

fn peer(ns: &Namespace, name: &str, args: &[&str]) -> Proc {
    spawn_service(ns, name, "fabric-peer", &config(FABRIC), args)
}

/// `SEQ` of a `frame SEQ ...` or `det SEQ` line of `kind`.
fn seq_of(line: &str, kind: &str) -> Option<u64> {
    let l = parse_line(line);
    if l.kind != kind {
        return None;
    }
    l.word(0)?.parse().ok()
}

#[test]
fn every_message_type_crosses_between_processes_intact() {
    let ns = Namespace::new();
    let mut rx = peer(&ns, "recv", &["recv-all", "--count", "5"]);
    rx.expect_ready("peer-recv", T);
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
    rx.expect_ready("peer-listen", T);
    let a = peer(&ns, "stream-a", &["stream", "--rate", "200"]);
    rx.expect_line("frame >= 20 from the first publisher", T, |l| {
        seq_of(l, "frame").is_some_and(|s| s >= 20)
    });
    a.signal(libc::SIGKILL);
    drop(a);
    let _b = peer(&ns, "stream-b", &["stream", "--rate", "200"]);
    // The new stream starts again at 1; the subscriber must see its low sequence numbers.
    rx.expect_line("frame < 10 from the restarted publisher", T, |l| {
        seq_of(l, "frame").is_some_and(|s| s < 10)
    });
    rx.expect_line("frame >= 20 from the restarted publisher", T, |l| {
        seq_of(l, "frame").is_some_and(|s| s >= 20)
    });
    rx.expect_line("detections from the restarted publisher", T, |l| {
        seq_of(l, "det").is_some_and(|s| s >= 20)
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
    second.expect_ready("listen-1", T);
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
    svc.expect_ready("peer-listen", T);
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
    rx.expect_ready("peer-listen", T);
    let mut tx = peer(&ns, "bad", &["send-bad-frame"]);
    let invalid = rx.expect_line("invalid frame", T, |l| l.starts_with("invalid "));
    assert!(invalid.contains("needs"), "{invalid}");
    rx.expect_line("the good frame after it", T, |l| {
        seq_of(l, "frame") == Some(2)
    });
    assert!(tx.wait(T).success());
    assert!(
        !rx.seen.iter().any(|l| seq_of(l, "frame") == Some(1)),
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
        let path = path.display().to_string();
        for program in ["skyweave", "fabric-peer"] {
            let c = if program == "skyweave" {
                let mut c = ns.command(bin(program));
                c.arg("probe").arg("--config").arg(&path);
                c
            } else {
                command(&ns, program, &path, &["listen"])
            };
            let out = run_to_exit(c);
            assert_eq!(out.code, Some(2), "{program} {file}: {}", out.stderr);
            let line = out.error_line();
            assert!(
                line.contains(file) && line.contains(key),
                "{program}: {line}"
            );
        }
    }
}
