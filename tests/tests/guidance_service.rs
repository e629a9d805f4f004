//! The closed loop as real processes in one fabric: `skyweave-ingest` simulates
//! `configs/scenarios/follow-walker.toml` (one drone, one walker) in real time,
//! `skyweave-detector` finds the walker with the bundled model, `skyweave-tracker` follows
//! the first confirmed track, `skyweave-guidance` steers, and ingest applies the commands.
//! `cmd-listen` prints every `drone/0/command` and the health of ingest and guidance.
//! Guidance is then SIGKILLed and restarted while the others run: commands resume.

use std::time::{Duration, Instant};

use skyweave_tests::fabric::spawn_service;
use skyweave_tests::lines::parse_line;
use skyweave_tests::proc::{Namespace, repo};

const MODEL: &str = "models/person-832.onnx";
/// Model load and the first inferences on a loaded two-core machine.
const T: Duration = Duration::from_secs(60);

/// The scenario at 10 frames per second (a quarter of the CPU of 30: the detector shares
/// two cores with the rest), the detector on one frame per inference, and health every
/// 100 ms.
fn write_config(dir: &std::path::Path) -> String {
    let text = std::fs::read_to_string(repo().join("configs/scenarios/follow-walker.toml"))
        .expect("scenario");
    let rate = "rate_hz = 30.0";
    let health = "health_interval_ms = 500";
    assert!(
        text.contains(rate) && text.contains(health) && !text.contains("[detector]"),
        "follow-walker.toml changed"
    );
    let text = text
        .replace(rate, "rate_hz = 10.0")
        .replace(health, "health_interval_ms = 100")
        + &format!("\n[detector]\nmodel = \"{MODEL}\"\nmode = \"single\"\n");
    let p = dir.join("guidance-service.toml");
    std::fs::write(&p, text).expect("write config");
    p.display().to_string()
}

/// Counter `name` of unit `unit` in a `health UNIT pid=P ...` line of cmd-listen.
fn counter(line: &str, unit: &str, name: &str) -> Option<u64> {
    let l = parse_line(line);
    (l.kind == "health" && l.word(0) == Some(unit))
        .then(|| l.num(name))
        .flatten()
}

/// The `pid` of a `health ...` line.
fn pid(line: &str) -> Option<&str> {
    parse_line(line).get("pid")
}

fn is_follow(line: &str) -> bool {
    let l = parse_line(line);
    line.starts_with("cmd 0 ") && l.get("mode") == Some("follow")
}

#[test]
fn guidance_follows_the_walker_through_the_fabric_and_comes_back_after_sigkill() {
    assert!(repo().join(MODEL).is_file(), "{MODEL} is missing");
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = write_config(dir.path());
    let mut listen = spawn_service(
        &ns,
        "cmd-listen",
        "cmd-listen",
        &cfg,
        &["--health", "ingest", "--health", "guidance-0"],
    );
    listen.expect_ready("cmd-listen", T);
    let mut det = spawn_service(&ns, "detector", "skyweave-detector", &cfg, &[]);
    det.expect_ready("detector", T);
    let _trk = spawn_service(&ns, "tracker", "skyweave-tracker", &cfg, &["--drone", "0"]);
    let guidance = spawn_service(
        &ns,
        "guidance",
        "skyweave-guidance",
        &cfg,
        &["--drone", "0"],
    );
    let _ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &cfg, &[]);

    // The walker is detected, confirmed and followed.
    let first = listen.expect_line("a follow command", T, is_follow);
    let f = parse_line(&first);
    assert_eq!(f.get("trace"), Some("ok"), "{first}");
    let target: u64 = f.num("target").expect("target id");
    assert_ne!(target, 0, "{first}");
    // Ingest applies them: its counter grows past the commands seen so far.
    let applied = |l: &str| counter(l, "ingest", "commands_applied");
    let a0 = applied(&listen.expect_line("ingest health", T, |l| applied(l).is_some()))
        .expect("counter");
    let l = listen.expect_line("ingest applying commands", T, |l| {
        applied(l).is_some_and(|n| n >= a0 + 10)
    });
    // ... and measures the whole loop: capture of the frame -> command applied.
    let loop_us = counter(&l, "ingest", "command_latency_us").expect("loop latency counter");
    assert!(loop_us > 0 && loop_us < 10_000_000, "{l}");
    // Still following a little later: a closed loop, not one lucky frame.
    let mut follows = 0;
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        let l = listen.expect_line("commands", T, |l| l.starts_with("cmd 0 "));
        follows += is_follow(&l) as u32;
    }
    assert!(
        follows >= 5,
        "{follows} follow commands in 3 s: {:?}",
        listen.seen.iter().rev().take(10).collect::<Vec<_>>()
    );
    // Guidance's own counters agree.
    let g = listen.expect_line("guidance health", T, |l| {
        counter(l, "guidance-0", "mode_follow").is_some_and(|n| n > 0)
    });
    assert!(
        counter(&g, "guidance-0", "commands_out").is_some_and(|n| n > 0),
        "{g}"
    );

    // SIGKILL: the others keep running; a restarted guidance is back in the flow.
    guidance.signal(libc::SIGKILL);
    drop(guidance);
    let killed_pid = pid(&g).expect("pid").to_string();
    let mut again = spawn_service(
        &ns,
        "guidance-again",
        "skyweave-guidance",
        &cfg,
        &["--drone", "0"],
    );
    let restarted = Instant::now();
    // Commands from the new process: its health carries a new pid, and follow commands
    // flow again.
    listen.expect_line("health of the restarted guidance", T, |l| {
        l.starts_with("health guidance-0 ")
            && pid(l).is_some_and(|p| p != killed_pid)
            && counter(l, "guidance-0", "mode_follow").is_some_and(|n| n > 0)
    });
    listen.expect_line("a follow command after the restart", T, is_follow);
    eprintln!(
        "guidance restarted: follow commands again {:.2} s after the restart",
        restarted.elapsed().as_secs_f64()
    );
    let a1 = applied(&listen.expect_line("ingest health", T, |l| applied(l).is_some()))
        .expect("counter");
    listen.expect_line("ingest applying the new commands", T, |l| {
        applied(l).is_some_and(|n| n >= a1 + 10)
    });
    // SIGTERM ends it cleanly.
    again.signal(libc::SIGTERM);
    assert!(
        again.wait(T).success(),
        "guidance did not exit 0 on SIGTERM"
    );
}
