//! `skyweave up`: starts the config's services, restarts a killed one by its policy, gives up
//! on one that keeps failing, ends all on SIGTERM, and writes its summary.

use std::time::Duration;

use skyweave_tests::fabric::FABRIC;
use skyweave_tests::proc::{Namespace, Proc, bin, repo};

const T: Duration = Duration::from_secs(30);

fn write_config(dir: &std::path::Path, services: &str) -> std::path::PathBuf {
    let base = std::fs::read_to_string(repo().join(FABRIC)).expect("base config");
    let path = dir.join("up.toml");
    std::fs::write(&path, format!("{base}\n{services}")).expect("write config");
    path
}

fn up(ns: &Namespace, config: &std::path::Path, summary: &std::path::Path, extra: &[&str]) -> Proc {
    let mut c = ns.command(bin("skyweave"));
    c.arg("up")
        .arg(config)
        .arg("--summary")
        .arg(summary)
        .args(extra);
    Proc::spawn("up", c)
}

fn pid_in(line: &str) -> Option<i32> {
    line.split("started pid ").nth(1)?.trim().parse().ok()
}

#[test]
fn a_killed_service_is_restarted_and_sigterm_ends_everything_cleanly() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let peer = bin("fabric-peer").display().to_string();
    let config = write_config(
        dir.path(),
        &format!(
            "[[service]]\nname = \"stream\"\nprogram = \"{peer}\"\nargs = [\"--config\", \"{{config}}\", \"stream\", \"--rate\", \"100\"]\n\n\
             [[service]]\nname = \"listen\"\nprogram = \"{peer}\"\nargs = [\"--config\", \"{{config}}\", \"listen\"]\n"
        ),
    );
    let summary = dir.path().join("summary.json");
    let mut sup = up(&ns, &config, &summary, &[]);
    let first = sup.expect_line("the stream's pid", T, |l| {
        l.starts_with("[stream] started pid")
    });
    let first_pid = pid_in(&first).expect("pid");
    sup.expect_line("frames reaching the listener", T, |l| {
        l.starts_with("[listen] frame ")
    });
    // SAFETY: kill(2) on a process of this test's fabric.
    unsafe { libc::kill(first_pid, libc::SIGKILL) };
    let second = sup.expect_line("the restarted stream", T, |l| {
        l.starts_with("[stream] started pid")
    });
    assert_ne!(pid_in(&second), Some(first_pid));
    // The listener, untouched, receives the new stream (its sequence starts again).
    sup.expect_line("frames of the new stream", T, |l| {
        l.strip_prefix("[listen] frame ")
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse::<u64>().ok())
            .is_some_and(|n| n < 50)
    });
    sup.signal(libc::SIGTERM);
    assert_eq!(sup.wait(T).code(), Some(0));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary")).expect("json");
    let svc = |name: &str| {
        s["services"]
            .as_array()
            .and_then(|a| a.iter().find(|x| x["name"] == name))
            .cloned()
            .expect(name)
    };
    assert_eq!(svc("stream")["restarts"], 1);
    assert_eq!(svc("listen")["restarts"], 0);
    assert_eq!(
        svc("listen")["last_exit"],
        "Code(0)",
        "SIGTERM should end the children cleanly"
    );
    let left = ns.leftover_shm();
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn a_service_that_keeps_failing_hits_the_start_limit() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(
        dir.path(),
        "[[service]]\nname = \"broken\"\nprogram = \"/bin/false\"\nrestart_sec = 0.05\nstart_limit_burst = 3\n",
    );
    let summary = dir.path().join("summary.json");
    let mut sup = up(&ns, &config, &summary, &["--for", "20s"]);
    // It gives up (exit 1) well before --for ends.
    assert_eq!(sup.wait(T).code(), Some(1));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary")).expect("json");
    let b = &s["services"][0];
    assert_eq!(b["state"], "failed");
    assert_eq!(b["starts"], 3);
    assert!(s["ran_s"].as_f64().is_some_and(|t| t < 15.0), "{s}");
}

/// Readiness and the watchdog come from the services' own notify datagrams (the protocol
/// systemd reads): a stopped (SIGSTOP) service stops pinging, and `skyweave up` kills and
/// restarts it; the one beside it is untouched.
#[test]
fn a_hung_service_is_caught_by_the_watchdog_and_restarted() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let peer = bin("fabric-peer").display().to_string();
    let config = write_config(
        dir.path(),
        &format!(
            "[[service]]\nname = \"stream\"\nprogram = \"{peer}\"\nwatchdog_sec = 1.0\nargs = [\"--config\", \"{{config}}\", \"stream\", \"--rate\", \"100\"]\n\n\
             [[service]]\nname = \"listen\"\nprogram = \"{peer}\"\nwatchdog_sec = 1.0\nargs = [\"--config\", \"{{config}}\", \"listen\"]\n"
        ),
    );
    let summary = dir.path().join("summary.json");
    let mut sup = up(&ns, &config, &summary, &[]);
    let first = sup.expect_line("the stream's pid", T, |l| {
        l.starts_with("[stream] started pid")
    });
    let first_pid = pid_in(&first).expect("pid");
    sup.expect_line("the stream ready", T, |l| l == "[stream] peer-stream ready");
    sup.expect_line("frames reaching the listener", T, |l| {
        l.starts_with("[listen] frame ")
    });
    // Past a few watchdog intervals, a running service is not touched.
    std::thread::sleep(Duration::from_millis(2500));
    // SAFETY: kill(2) on a process of this test's fabric.
    unsafe { libc::kill(first_pid, libc::SIGSTOP) };
    let second = sup.expect_line("the restarted stream", T, |l| {
        l.starts_with("[stream] started pid")
    });
    assert_ne!(pid_in(&second), Some(first_pid));
    sup.expect_line("the new stream ready", T, |l| {
        l == "[stream] peer-stream ready"
    });
    sup.signal(libc::SIGTERM);
    assert_eq!(sup.wait(T).code(), Some(0));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary")).expect("json");
    let svc = |name: &str| {
        s["services"]
            .as_array()
            .and_then(|a| a.iter().find(|x| x["name"] == name))
            .cloned()
            .expect(name)
    };
    // The restart was the watchdog's (SIGSTOP alone ends nothing), and both starts were
    // seen ready through their READY=1.
    let stream = svc("stream");
    assert_eq!(stream["watchdog_kills"], 1, "{stream}");
    assert_eq!(stream["restarts"], 1, "{stream}");
    assert_eq!(
        stream["ready_ms"].as_array().map(Vec::len),
        Some(2),
        "{stream}"
    );
    let listen = svc("listen");
    assert_eq!(listen["watchdog_kills"], 0, "{listen}");
    assert_eq!(listen["restarts"], 0, "{listen}");
    // Its STATUS= line carries its counters.
    assert!(
        listen["status"].as_str().is_some_and(|st| st.contains('=')),
        "{listen}"
    );
}

/// `[[service]] nice` is the process's scheduling priority (systemd's `Nice=`), and a value
/// out of its range is refused at load, naming the key.
#[test]
fn a_service_runs_at_its_nice_value_and_an_impossible_one_is_refused() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    // nice(1) without a command prints the niceness it runs at.
    let config = write_config(
        dir.path(),
        "[[service]]\nname = \"prio\"\nprogram = \"/usr/bin/nice\"\nrestart = \"no\"\nnice = 7\n",
    );
    let summary = dir.path().join("summary.json");
    let mut sup = up(&ns, &config, &summary, &["--for", "20s"]);
    sup.expect_line("the service's niceness", T, |l| l.trim() == "[prio] 7");
    sup.signal(libc::SIGTERM);
    assert_eq!(sup.wait(T).code(), Some(0));

    let bad = write_config(
        dir.path(),
        "[[service]]\nname = \"prio\"\nprogram = \"/usr/bin/nice\"\nnice = 25\n",
    );
    let mut c = ns.command(bin("skyweave"));
    c.arg("up").arg(&bad);
    let r = skyweave_tests::fabric::run_to_exit(c);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("up.toml") && r.stderr.contains("service[0].nice"),
        "the refusal names the file and the key: {}",
        r.stderr
    );
}
