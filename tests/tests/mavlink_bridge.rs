//! `skyweave-mavlink --drone 0` as a real process between the fabric and a stand-in
//! autopilot written with pymavlink (`tests/mavlink/peer.py`, an implementation we did not
//! write): `command-feed` publishes known ENU commands, the peer decodes the bridge's bytes
//! and prints them as JSON lines, which are checked against the NED values the MAVLink
//! spec asks for; the peer's LOCAL_POSITION_NED, ATTITUDE and GLOBAL_POSITION_INT come
//! back as `drone/0/pose` in ENU. A garbage datagram is counted and the bridge goes on; a
//! bridge killed with SIGKILL is restarted and the traffic resumes. And ingest's images
//! source puts the bridged pose into its frames while it is fresh, the CSV's after.
//!
//! pymavlink lives in `target/venv-mavlink`, made by `cargo xtask setup`.

use std::f64::consts::FRAC_PI_2;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;
use skyweave_tests::fabric::{FABRIC, command, config, run_to_exit, spawn_service};
use skyweave_tests::lines::parse_line;
use skyweave_tests::proc::{Namespace, Proc, repo};

const T: Duration = Duration::from_secs(20);

/// The venv's python, or a failure that says how to make it.
fn venv_python() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target
    let target = exe
        .ancestors()
        .nth(3)
        .expect("target dir above the test binary");
    let py = target.join("venv-mavlink/bin/python");
    let fix = "run `cargo xtask setup` (it creates target/venv-mavlink with \
               tests/mavlink/requirements.txt)";
    assert!(
        py.is_file(),
        "the pymavlink test environment is missing ({} not found): {fix}",
        py.display()
    );
    let ok = Command::new(&py)
        .args(["-c", "import pymavlink.dialects.v20.common"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "{} cannot import pymavlink: {fix}", py.display());
    py
}

/// Starts the pymavlink peer; returns it with its UDP port.
fn peer(ns: &Namespace, args: &[&str]) -> (Proc, u16) {
    let mut c = ns.command(venv_python());
    c.arg(repo().join("tests/mavlink/peer.py")).args(args);
    let mut p = Proc::spawn("peer", c);
    let l = p.expect_line("listening", T, |l| l.contains("\"listening\""));
    let port = json(&l)["port"].as_u64().expect("port") as u16;
    (p, port)
}

fn bridge(ns: &Namespace, name: &str, port: u16) -> Proc {
    let udp = format!("127.0.0.1:{port}");
    let args = ["--drone", "0", "--udp", &udp, "--bind", "127.0.0.1:0"];
    spawn_service(ns, name, "skyweave-mavlink", &config(FABRIC), &args)
}

fn feed(ns: &Namespace, args: &[&str]) -> Proc {
    feed_with(ns, &config(FABRIC), "mavlink-0", args)
}

fn feed_with(ns: &Namespace, config: &str, health: &str, args: &[&str]) -> Proc {
    let args = [&["--health", health], args].concat();
    spawn_service(ns, "command-feed", "command-feed", config, &args)
}

fn json(line: &str) -> Value {
    serde_json::from_str(line).unwrap_or_else(|e| panic!("peer printed no JSON ({e}): {line}"))
}

fn num(line: &str, name: &str) -> Option<f64> {
    parse_line(line).num(name)
}

fn f(v: &Value, k: &str) -> f64 {
    v["fields"][k]
        .as_f64()
        .unwrap_or_else(|| panic!("no number {k} in {v}"))
}

/// A decoded message of the peer; panics on a line that says pymavlink refused bytes.
fn peer_msg(line: &str) -> Option<Value> {
    let v = json(line);
    match v["event"].as_str() {
        Some("msg") => Some(v),
        Some("bad") => panic!("pymavlink could not decode what the bridge sent: {v}"),
        _ => None,
    }
}

/// Checks what every message from the bridge must carry, and a set-point's frame and mask.
fn check_common(v: &Value) {
    assert_eq!(v["src_system"], 255, "our system id is the GCS's: {v}");
    assert_eq!(v["src_component"], 190, "MAV_COMP_ID_MISSIONPLANNER: {v}");
    if v["type"] == "SET_POSITION_TARGET_LOCAL_NED" {
        assert_eq!(
            v["fields"]["type_mask"], v["expected_mask"],
            "mask vs pymavlink's constants: {v}"
        );
        assert_eq!(v["fields"]["type_mask"], 1479, "{v}");
        assert_eq!(
            v["fields"]["coordinate_frame"], v["frame_local_ned"],
            "MAV_FRAME_LOCAL_NED: {v}"
        );
        assert_eq!(
            (
                &v["fields"]["target_system"],
                &v["fields"]["target_component"]
            ),
            (&Value::from(1), &Value::from(1)),
            "{v}"
        );
        for k in ["x", "y", "z", "yaw", "afx", "afy", "afz"] {
            assert_eq!(f(v, k), 0.0, "{k} is ignored and sent as 0: {v}");
        }
    }
}

fn ned(v: &Value) -> [f64; 4] {
    [f(v, "vx"), f(v, "vy"), f(v, "vz"), f(v, "yaw_rate")]
}

fn close(a: &[f64], b: &[f64]) -> bool {
    // The wire carries f32.
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
}

/// The pose the peer's defaults stand for, in ENU: LOCAL_POSITION_NED (10, -4, -25) m
/// north/east/down and (1, 2, -0.5) m/s, ATTITUDE roll 0.1, pitch -0.2, heading 0.5 rad,
/// GLOBAL_POSITION_INT 47.3977419, 8.5455938, 488 m MSL, 25 m above home.
fn check_pose(l: &str) {
    let want = [
        ("valid", 7.0),
        ("x", -4.0),
        ("y", 10.0),
        ("z", 25.0),
        ("roll", 0.1),
        ("pitch", -0.2),
        ("yaw", FRAC_PI_2 - 0.5),
        ("vx", 2.0),
        ("vy", 1.0),
        ("vz", 0.5),
        ("lat", 47.3977419),
        ("lon", 8.5455938),
        ("alt", 488.0),
        ("rel_alt", 25.0),
        ("system", 1.0),
    ];
    for (k, w) in want {
        let got = num(l, k).unwrap_or_else(|| panic!("no {k} in {l}"));
        assert!((got - w).abs() < 1e-6, "{k} = {got}, want {w}: {l}");
    }
}

#[test]
fn setpoints_decode_in_pymavlink_as_ned_and_the_autopilot_pose_comes_back_in_enu() {
    let ns = Namespace::new();
    let (mut peer, port) = peer(&ns, &["--garbage", "--foreign-sysid", "7"]);
    let _bridge = bridge(&ns, "bridge", port);
    let mut feed = feed(
        &ns,
        &[
            // `=`: a value may start with a minus sign.
            "--command=1.5,-2,0.5,0.3,follow",
            "--command=-1,0.25,-0.75,-0.6,search",
            "--command=3,4,1,0.7,hold",
            "--command=nan,0,0,0,follow",
            "--command=0,0,0,0,9",
        ],
    );
    feed.expect_ready("command-feed", T);

    // ENU (vx, vy, vz, yaw rate CCW) -> NED (north, east, down, yaw rate CW); hold is zero.
    let want: [(&str, [f64; 4]); 3] = [
        ("follow", [-2.0, 1.5, -0.5, -0.3]),
        ("search", [0.25, -1.0, 0.75, 0.6]),
        ("hold", [0.0, 0.0, 0.0, 0.0]),
    ];
    let mut seen = [false; 3];
    let mut heartbeat = false;
    let mut setpoints = 0;
    while !(seen.iter().all(|&s| s) && heartbeat) {
        let l = peer.expect_line("set-points of all three modes and a heartbeat", T, |l| {
            l.contains("\"msg\"") || l.contains("\"bad\"")
        });
        let Some(v) = peer_msg(&l) else { continue };
        check_common(&v);
        match v["type"].as_str() {
            Some("HEARTBEAT") => {
                assert_eq!(v["fields"]["type"], v["gcs"], "MAV_TYPE_GCS: {v}");
                assert_eq!(
                    v["fields"]["autopilot"], v["autopilot_invalid"],
                    "MAV_AUTOPILOT_INVALID: {v}"
                );
                assert_eq!(v["fields"]["mavlink_version"], 3, "{v}");
                heartbeat = true;
            }
            Some("SET_POSITION_TARGET_LOCAL_NED") => {
                setpoints += 1;
                let got = ned(&v);
                let i = want
                    .iter()
                    .position(|(_, w)| close(&got, w))
                    .unwrap_or_else(|| panic!("set-point {got:?} is none of {want:?}: {v}"));
                seen[i] = true;
            }
            other => panic!("the bridge sent an unexpected {other:?}: {v}"),
        }
    }
    eprintln!("decoded {setpoints} set-points");

    // The pose, once every part arrived; the foreign system's x = 999 never shows.
    let l = feed.expect_line("a complete pose", T, |l| {
        l.starts_with("pose ") && num(l, "valid") == Some(7.0)
    });
    check_pose(&l);
    for l in feed.seen.iter().filter(|l| l.starts_with("pose ")) {
        assert!(
            num(l, "x").is_some_and(|x| x.abs() < 100.0),
            "another system's position was taken: {l}"
        );
    }

    // Garbage, the foreign system and the two bad commands are counted; the bridge goes on.
    let h = feed.expect_line("health with the refusals counted", T, |l| {
        l.starts_with("health ")
            && num(l, "malformed_datagrams") == Some(1.0)
            && num(l, "foreign_system").is_some_and(|n| n >= 1.0)
            && num(l, "commands_not_finite").is_some_and(|n| n >= 1.0)
            && num(l, "commands_unknown_mode").is_some_and(|n| n >= 1.0)
            && num(l, "heartbeats_sent").is_some_and(|n| n >= 1.0)
            && num(l, "autopilot_heartbeats").is_some_and(|n| n >= 1.0)
    });
    let (pid, poses) = (num(&h, "pid"), num(&h, "poses_out").unwrap_or(0.0));
    feed.expect_line("more poses from the same bridge", T, |l| {
        l.starts_with("health ")
            && num(l, "pid") == pid
            && num(l, "poses_out").is_some_and(|n| n > poses)
    });
    let l = feed.expect_line("a later pose", T, |l| l.starts_with("pose "));
    check_pose(&l);
}

#[test]
fn a_bridge_killed_with_sigkill_is_restarted_and_the_traffic_resumes() {
    let ns = Namespace::new();
    let (mut peer, port) = peer(&ns, &["--garbage"]);
    let mut first = bridge(&ns, "bridge-a", port);
    let mut feed = feed(&ns, &["--command=0.5,1,0,0.2,follow"]);
    feed.expect_ready("command-feed", T);
    let want = [1.0, 0.5, 0.0, -0.2];
    let setpoint_from = |peer: &mut Proc, what: &str, not_port: Option<u64>| -> u64 {
        let l = peer.expect_line(what, T, |l| {
            l.contains("SET_POSITION_TARGET_LOCAL_NED")
                && serde_json::from_str::<Value>(l)
                    .is_ok_and(|v| Some(v["from_port"].as_u64().unwrap_or(0)) != not_port)
        });
        let v = peer_msg(&l).expect("a message");
        check_common(&v);
        assert!(close(&ned(&v), &want), "{v}");
        v["from_port"].as_u64().expect("port")
    };
    let old_port = setpoint_from(&mut peer, "a set-point from the first bridge", None);
    feed.expect_line("a pose through the first bridge", T, |l| {
        l.starts_with("pose ") && num(l, "valid") == Some(7.0)
    });

    first.signal(libc::SIGKILL);
    first.wait(T);
    let started = Instant::now();
    let mut second = bridge(&ns, "bridge-b", port);
    let new_pid = second.pid() as f64;
    setpoint_from(
        &mut peer,
        "a set-point from the restarted bridge",
        Some(old_port),
    );
    let h = feed.expect_line("health of the restarted bridge with poses out", T, |l| {
        l.starts_with("health ")
            && num(l, "pid") == Some(new_pid)
            && num(l, "poses_out").is_some_and(|n| n >= 1.0)
            && num(l, "setpoints_sent").is_some_and(|n| n >= 1.0)
    });
    eprintln!(
        "the restarted bridge carried set-points and poses after {:?}",
        started.elapsed()
    );
    assert_eq!(
        num(&h, "malformed_datagrams"),
        Some(1.0),
        "the peer's garbage to the new address is counted too: {h}"
    );
    let l = feed.expect_line("a pose through the restarted bridge", T, |l| {
        l.starts_with("pose ") && num(l, "valid") == Some(7.0)
    });
    check_pose(&l);
    second.signal(libc::SIGTERM);
    assert_eq!(
        second.wait(T).code(),
        Some(0),
        "SIGTERM ends the bridge with 0"
    );
}

#[test]
fn ingest_puts_the_bridged_pose_into_image_frames_while_it_is_fresh() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let img1 = dir.path().join("seq/img1");
    std::fs::create_dir_all(&img1).expect("mkdir");
    let mut csv = String::from("frame,x,y,z,roll,pitch,yaw\n");
    for i in 1..=5u8 {
        let img = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([i * 40, x as u8, y as u8]));
        img.save(img1.join(format!("{i:06}.png"))).expect("png");
        csv += &format!("{i},{i},0,30,0,0,0\n");
    }
    let poses = dir.path().join("poses.csv");
    std::fs::write(&poses, csv).expect("csv");
    // The autopilot (it waits for the bridge), and its link in the drone's config this time.
    let (_peer, port) = peer(&ns, &[]);
    let config = dir.path().join("images.toml");
    std::fs::write(
        &config,
        format!(
            "[fabric]\nhealth_interval_ms = 100\n\n[camera]\nwidth = 64\nheight = 48\n\n\
             [ingest]\nsource = \"images\"\npacing = \"realtime\"\nimages_loop = true\n\
             images_dir = \"{}\"\nimages_pose_csv = \"{}\"\nimages_drone = 0\n\
             pose_max_age_ms = 300\n\n[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n\
             mavlink = {{ udp = \"127.0.0.1:{port}\", bind = \"127.0.0.1:0\" }}\n",
            dir.path().join("seq").display(),
            poses.display()
        ),
    )
    .expect("config");
    let config = config.display().to_string();
    let mut listen = spawn_service(&ns, "listen", "fabric-peer", &config, &["listen"]);
    listen.expect_ready("peer-listen", T);
    let _ingest = spawn_service(&ns, "ingest", "skyweave-ingest", &config, &[]);
    // `frame SEQ stale N missed M x X`: X is the pose's east coordinate.
    let x_of = |l: &str| -> Option<f64> { l.rsplit(' ').next()?.parse().ok() };
    let seq_of = |l: &str| -> u64 {
        l.split(' ')
            .nth(1)
            .and_then(|s| s.parse().ok())
            .unwrap_or(0)
    };
    let l = listen.expect_line("a frame with the CSV pose", T, |l| l.starts_with("frame "));
    assert!(
        x_of(&l).is_some_and(|x| (1.0..=5.0).contains(&x)),
        "before any bridge, the CSV pose: {l}"
    );

    let mut bridge = spawn_service(
        &ns,
        "bridge",
        "skyweave-mavlink",
        &config,
        &["--drone", "0"],
    );
    // command-feed reports ingest's health (its hold commands go to the peer as well).
    let mut feed = feed_with(&ns, &config, "ingest", &["--command=0,0,0,0,hold"]);
    // The peer's LOCAL_POSITION_NED y = -4 m east is the world's x = -4.
    let l = listen.expect_line("a frame with the bridged pose", T, |l| {
        l.starts_with("frame ") && x_of(l) == Some(-4.0)
    });
    let live_seq = seq_of(&l);
    feed.expect_line("ingest counting live poses", T, |l| {
        l.starts_with("health ") && num(l, "pose_live").is_some_and(|n| n >= 1.0)
    });

    // The bridge dies: within pose_max_age_ms the frames fall back to the CSV pose.
    bridge.signal(libc::SIGKILL);
    bridge.wait(T);
    let l = listen.expect_line("a frame with the CSV pose again", T, |l| {
        l.starts_with("frame ")
            && seq_of(l) > live_seq
            && x_of(l).is_some_and(|x| (1.0..=5.0).contains(&x))
    });
    let back_seq = seq_of(&l);
    let h = feed.expect_line("ingest counting stale poses after the kill", T, |l| {
        l.starts_with("health ") && num(l, "pose_stale").is_some_and(|n| n >= 1.0)
    });
    assert!(num(&h, "pose_live").is_some_and(|n| n >= 1.0), "{h}");
    eprintln!("frames {live_seq}.. carried the bridged pose, {back_seq}.. the CSV's again");
}

#[test]
fn a_bridge_without_an_autopilot_endpoint_exits_2_naming_the_setting() {
    let ns = Namespace::new();
    let cfg = config(FABRIC);
    let out = run_to_exit(command(&ns, "skyweave-mavlink", &cfg, &["--drone", "0"]));
    let err = &out.stderr;
    assert_eq!(out.code, Some(2), "{err}");
    assert!(
        err.contains("--udp HOST:PORT") && err.contains("mavlink = { udp"),
        "the line names the flag and the config key: {err}"
    );
    let out = run_to_exit(command(
        &ns,
        "skyweave-mavlink",
        &cfg,
        &["--drone", "0", "--udp", "127.0.0.1:99999"],
    ));
    let err = &out.stderr;
    assert_eq!(out.code, Some(2), "{err}");
    assert!(err.contains("127.0.0.1:99999"), "{err}");
}
