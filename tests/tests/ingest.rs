//! The ingest service as a process: shared-memory budget, clean shutdown, bad config, restart.

use std::time::Duration;

use skyweave_tests::proc::{Namespace, Proc, bin, repo};

const T: Duration = Duration::from_secs(30);

fn default_config() -> String {
    repo().join("configs/default.toml").display().to_string()
}

fn ingest(ns: &Namespace, config: &str) -> Proc {
    let mut c = ns.command(bin("skyweave-ingest"));
    c.arg("--config").arg(config);
    Proc::spawn("ingest", c)
}

fn probe(ns: &Namespace, name: &str) -> Proc {
    let mut c = ns.command(bin("skyweave"));
    c.args([
        "probe",
        "--config",
        &default_config(),
        "--every",
        "500ms",
        "--name",
        name,
    ]);
    Proc::spawn(name, c)
}

/// Waits until the probe reports frames on drone `d`.
fn sees_frames(p: &mut Proc, d: u32) {
    let prefix = format!("skyweave/drone/{d}/frame: ");
    p.expect_line("frames arriving", T, |l| {
        l.strip_prefix(&prefix)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse::<u64>().ok())
            .is_some_and(|n| n > 0)
    });
}

#[test]
fn four_drones_with_every_frame_subscriber_fit_in_64_mb_of_dev_shm() {
    let ns = Namespace::new();
    let _ingest = ingest(&ns, &default_config());
    // As many subscribers per frame topic as the config sizes for (frame_subscribers = 4).
    let mut probes: Vec<Proc> = (0..4).map(|k| probe(&ns, &format!("probe-{k}"))).collect();
    for p in probes.iter_mut() {
        for d in 0..4 {
            sees_frames(p, d);
        }
    }
    // Pages are allocated as samples are first used; the apparent sizes are what the fabric
    // can grow to when every sample of every pool is in use, and that must fit too.
    let used = ns.shm_bytes();
    let reserved = ns.shm_apparent_bytes();
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    eprintln!(
        "/dev/shm of the fabric: {:.1} MiB in use, {:.1} MiB reserved",
        mib(used),
        mib(reserved)
    );
    assert!(
        reserved < 64 << 20,
        "the fabric can take {reserved} bytes of /dev/shm, over 64 MiB"
    );
    assert!(used <= reserved);
    let cfg =
        ipc_types::DeploymentConfig::load(std::path::Path::new(&default_config())).expect("config");
    let estimate = cfg.fabric.shm_estimate(&[640 * 360 * 3; 4]);
    eprintln!("estimate for the whole fabric: {:.1} MiB", mib(estimate));
    assert!(
        reserved <= estimate,
        "the budget estimate {estimate} is below what ingest and probes already take"
    );
    assert!(
        reserved > 4 * 640 * 360 * 3,
        "implausibly small: {reserved} bytes"
    );
}

#[test]
fn sigterm_ends_ingest_with_exit_0_and_releases_its_shared_memory() {
    let ns = Namespace::new();
    let mut p = probe(&ns, "probe");
    let mut i = ingest(&ns, &default_config());
    sees_frames(&mut p, 0);
    i.signal(libc::SIGTERM);
    assert_eq!(i.wait(T).code(), Some(0));
    p.signal(libc::SIGTERM);
    assert_eq!(p.wait(T).code(), Some(0));
    let left: Vec<_> = ns
        .shm_files()
        .into_iter()
        .filter(|f| !f.ends_with(".global_mgmt"))
        .collect();
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn ingest_killed_and_restarted_comes_back_into_the_flow() {
    let ns = Namespace::new();
    let mut p = probe(&ns, "probe");
    let first = ingest(&ns, &default_config());
    sees_frames(&mut p, 2);
    first.signal(libc::SIGKILL);
    drop(first);
    // Drain the probe's reports from before the restart: wait for a window with no frames.
    p.expect_line("a window without frames", T, |l| {
        l.starts_with("skyweave/drone/2/frame: 0 msgs")
    });
    let _second = ingest(&ns, &default_config());
    sees_frames(&mut p, 2);
}

#[test]
fn ingest_with_a_bad_config_exits_2_naming_the_key() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bad.toml");
    std::fs::write(
        &path,
        "[sim]\nactors = 100000\n[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n",
    )
    .expect("write");
    let out = ns
        .command(bin("skyweave-ingest"))
        .arg("--config")
        .arg(&path)
        .output()
        .expect("run");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("bad.toml") && stderr.contains("sim.actors"),
        "{stderr}"
    );
}
