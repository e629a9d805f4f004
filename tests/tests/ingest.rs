//! The ingest service as a process: shared-memory budget, clean shutdown, bad config, restart.

use std::time::Duration;

use skyweave_tests::fabric::{DEFAULT, command, config, run_to_exit, spawn_service};
use skyweave_tests::proc::{Namespace, Proc, bin};

const T: Duration = Duration::from_secs(30);

fn ingest(ns: &Namespace, config: &str) -> Proc {
    spawn_service(ns, "ingest", "skyweave-ingest", config, &[])
}

fn probe(ns: &Namespace, name: &str) -> Proc {
    let mut c = ns.command(bin("skyweave"));
    c.args([
        "probe",
        "--config",
        &config(DEFAULT),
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
    let _ingest = ingest(&ns, &config(DEFAULT));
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
        ipc_types::DeploymentConfig::load(std::path::Path::new(&config(DEFAULT))).expect("config");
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
    let mut i = ingest(&ns, &config(DEFAULT));
    sees_frames(&mut p, 0);
    i.signal(libc::SIGTERM);
    assert_eq!(i.wait(T).code(), Some(0));
    p.signal(libc::SIGTERM);
    assert_eq!(p.wait(T).code(), Some(0));
    let left = ns.leftover_shm();
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn ingest_killed_and_restarted_comes_back_into_the_flow() {
    let ns = Namespace::new();
    let mut p = probe(&ns, "probe");
    let first = ingest(&ns, &config(DEFAULT));
    sees_frames(&mut p, 2);
    first.signal(libc::SIGKILL);
    drop(first);
    // Drain the probe's reports from before the restart: wait for a window with no frames.
    p.expect_line("a window without frames", T, |l| {
        l.starts_with("skyweave/drone/2/frame: 0 msgs")
    });
    let _second = ingest(&ns, &config(DEFAULT));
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
    let out = run_to_exit(command(
        &ns,
        "skyweave-ingest",
        &path.display().to_string(),
        &[],
    ));
    let stderr = &out.stderr;
    assert_eq!(out.code, Some(2), "{stderr}");
    assert!(
        stderr.contains("bad.toml") && stderr.contains("sim.actors"),
        "{stderr}"
    );
}

#[test]
fn status_lists_the_live_ingest_node_and_its_health_counters() {
    let ns = Namespace::new();
    let mut p = probe(&ns, "probe");
    let _i = ingest(&ns, &config(DEFAULT));
    sees_frames(&mut p, 0);
    let out = ns
        .command(bin("skyweave"))
        .args(["status", "--config", &config(DEFAULT)])
        .output()
        .expect("status");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    let node = text
        .lines()
        .find(|l| l.trim_start().starts_with("ingest ") && l.ends_with("alive"));
    assert!(node.is_some(), "ingest not listed alive: {text}");
    let steps = text
        .lines()
        .find_map(|l| {
            l.trim()
                .strip_prefix("steps")
                .map(|v| v.trim().parse::<u64>())
        })
        .and_then(|v| v.ok());
    assert!(steps.is_some_and(|n| n > 0), "no steps counter: {text}");
    assert!(
        text.contains("d0.frame.msgs"),
        "the probe's counters are missing: {text}"
    );
}

#[test]
fn the_images_source_replays_a_folder_of_frames_with_their_poses() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let img1 = dir.path().join("seq/img1");
    std::fs::create_dir_all(&img1).expect("mkdir");
    for i in 1..=5u8 {
        let img = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([i * 40, x as u8, y as u8]));
        img.save(img1.join(format!("{i:06}.png"))).expect("png");
    }
    let poses = dir.path().join("poses.csv");
    std::fs::write(
        &poses,
        "frame,x,y,z,roll,pitch,yaw\n1,1,2,30,0,0,0.5\nnot,a,pose\n3,3,4,31,0,0,0.5\n",
    )
    .expect("csv");
    let config = dir.path().join("images.toml");
    std::fs::write(
        &config,
        format!(
            "[camera]\nwidth = 64\nheight = 48\n\n[ingest]\nsource = \"images\"\npacing = \"realtime\"\n\
             images_dir = \"{}\"\nimages_pose_csv = \"{}\"\nimages_drone = 0\n\n\
             [[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n",
            dir.path().join("seq").display(),
            poses.display()
        ),
    )
    .expect("config");
    let config = config.display().to_string();
    let mut listen = spawn_service(&ns, "listen", "fabric-peer", &config, &["listen"]);
    listen.expect_ready("peer-listen", T);
    let mut ingest = ingest(&ns, &config);
    // Five files, played once: frames 1..5 arrive, then ingest ends by itself with 0.
    listen.expect_line("frame 5", T, |l| l.starts_with("frame 5 "));
    assert_eq!(ingest.wait(T).code(), Some(0));
    assert!(
        !listen.seen.iter().any(|l| l.starts_with("invalid")),
        "{:?}",
        listen.seen
    );
    // Poses come from the CSV; frame 2 has none (its line is malformed, reported, skipped).
    let x_of = |seq: u32| {
        listen
            .seen
            .iter()
            .find(|l| l.starts_with(&format!("frame {seq} ")))
            .and_then(|l| l.rsplit(' ').next())
            .map(|x| x.to_string())
    };
    assert_eq!(x_of(1).as_deref(), Some("1"));
    assert_eq!(x_of(3).as_deref(), Some("3"));
}
