//! `skyweave-gateway` on loopback (127.0.0.1): two sites on one machine, each its own fabric
//! (its own `SKYWEAVE_NAMESPACE`), joined by their gateways over Zenoh.
//! - Targets of four drones cross unchanged with their drone ids, without a gap, and the
//!   sending site's health arrives as `UNIT@SITE`; a SIGKILLed gateway, started again, is
//!   back in the flow.
//! - A site that owns one of another reachable site's drone ids does not start (exit 2, the
//!   clash named).
//! - With TLS and user/password authentication, a peer with a wrong password, or with none,
//!   gets nothing, while the peer with its credentials gets everything.
//! - Frames cross only as downscaled JPEGs, at their pace.
//! - A stopped peer does not slow the sending site's fabric, and the flow resumes after.
//! - A site on another monotonic clock (a time namespace) gets capture times on its own.
//!
//! (The two-host test with network namespaces and a cut link is tests/tests/gateway_netns.rs.)

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use skyweave_tests::fabric::{self, GLOBAL, command, run_to_exit, spawn_service};
use skyweave_tests::lines::parse_line;
use skyweave_tests::proc::{Namespace, Proc, repo};

const T: Duration = Duration::from_secs(20);

/// A port free on 127.0.0.1 now.
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0");
    l.local_addr().expect("local addr").port()
}

/// The four-drone test deployment with `gateway` as its `[gateway]` section, written to
/// `dir/name.toml`.
fn site_config(dir: &Path, name: &str, gateway: &str) -> String {
    let base = std::fs::read_to_string(fabric::config(GLOBAL)).expect("tests/configs/global.toml");
    let path = dir.join(format!("{name}.toml"));
    let quick = if gateway.contains("discover_ms") {
        ""
    } else {
        "discover_ms = 300\n"
    };
    let text = format!("{base}\n[gateway]\n{quick}{gateway}\n");
    std::fs::write(&path, text).expect("write config");
    path.display().to_string()
}

/// Site a (listening on `port`, sending `topics`, a TOML list's items, and `a_extra` in its
/// section) and site b (connecting to it, taking the same topics from a): their configs.
fn site_pair(dir: &Path, port: u16, topics: &str, a_extra: &str) -> (String, String) {
    let a = site_config(
        dir,
        "a",
        &format!("site = \"a\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\nout = [{topics}]\n{a_extra}"),
    );
    let b = site_config(
        dir,
        "b",
        &format!(
            "site = \"b\"\nconnect = [\"tcp/127.0.0.1:{port}\"]\ndrones = []\n\
             in = [{topics}]\nfrom = [\"a\"]"
        ),
    );
    (a, b)
}

/// Test peer `program` of site `ns`, started and ready (its unit is its program's name).
fn peer(ns: &Namespace, name: &str, program: &str, config: &str, args: &[&str]) -> Proc {
    let mut p = spawn_service(ns, name, program, config, args);
    p.expect_ready(program, T);
    p
}

fn gateway(ns: &Namespace, name: &str, config: &str) -> Proc {
    let mut p = spawn_service(ns, name, "skyweave-gateway", config, &[]);
    p.expect_ready("gateway", T);
    p
}

/// Reads `listener`'s lines until every drone has `n` targets after `after` (its last seq),
/// checking each crossed unchanged and in order (the gateway's own `in_gaps` tells whether
/// one was lost on the way: a listener that falls behind on a loaded machine may lose some
/// in its own buffer); returns the last seq of each drone.
fn expect_targets(listener: &mut Proc, n: usize, after: &BTreeMap<u32, u64>) -> BTreeMap<u32, u64> {
    let mut got: BTreeMap<u32, Vec<u64>> = BTreeMap::new();
    let deadline = Instant::now() + T;
    while (0..4).any(|d| got.get(&d).map_or(0, Vec::len) < n) {
        let left = deadline.saturating_duration_since(Instant::now());
        let l = listener.expect_line("targets", left, |l| l.starts_with("targets "));
        let l = parse_line(&l);
        let (d, seq) = (
            l.num::<u32>("drone").expect("drone"),
            l.num::<u64>("seq").expect("seq"),
        );
        assert_eq!(
            l.num::<u8>("ok"),
            Some(1),
            "drone {d} seq {seq} changed on the way"
        );
        if seq > after.get(&d).copied().unwrap_or(0) {
            got.entry(d).or_default().push(seq);
        }
    }
    for (d, seqs) in &got {
        assert!(
            seqs.windows(2).all(|w| w[1] > w[0]),
            "drone {d}: out of order: {seqs:?}"
        );
    }
    got.iter().map(|(d, s)| (*d, s[s.len() - 1])).collect()
}

/// The counter `name` of the last `health UNIT ...` line of `unit` that `listener` prints.
fn health_counter(listener: &mut Proc, unit: &str, name: &str, pred: impl Fn(u64) -> bool) -> u64 {
    let prefix = format!("health {unit} ");
    let l = listener.expect_line(&format!("{unit} health with {name}"), T, |l| {
        l.starts_with(&prefix) && parse_line(l).num::<u64>(name).is_some_and(&pred)
    });
    parse_line(&l).num::<u64>(name).unwrap_or(0)
}

#[test]
fn targets_cross_with_their_drone_ids_and_a_killed_gateway_resumes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let (a_cfg, b_cfg) = site_pair(dir.path(), port, r#""drone/*/targets", "health/*""#, "");
    let (a, b) = (Namespace::new(), Namespace::new());
    let health = ["--health", "gateway", "--health", "gateway@a"];
    let mut listener = peer(&b, "listener (site b)", "targets-peer", &b_cfg, &health);
    let _gw_b = gateway(&b, "gateway b", &b_cfg);
    let mut gw_a = gateway(&a, "gateway a", &a_cfg);
    let _feed = peer(&a, "feeder (site a)", "targets-peer", &a_cfg, &["--feed"]);

    let last = expect_targets(&mut listener, 50, &BTreeMap::new());
    // Site a's own gateway's health, republished on site b under its remote name.
    health_counter(&mut listener, "gateway@a", "out_msgs_targets", |v| v > 0);
    let in_msgs = health_counter(&mut listener, "gateway", "in_msgs_targets", |v| v >= 200);
    assert!(in_msgs >= 200, "{in_msgs}");
    for bad in [
        "bad_version",
        "bad_magic",
        "bad_message",
        "drone_clash",
        "in_dropped",
    ] {
        assert_eq!(
            health_counter(&mut listener, "gateway", bad, |_| true),
            0,
            "{bad}"
        );
    }

    // Killed and started again: the flow resumes.
    gw_a.signal(libc::SIGKILL);
    gw_a.wait(T);
    let _gw_a = gateway(&a, "gateway a (restarted)", &a_cfg);
    expect_targets(&mut listener, 20, &last);
}

/// Site b's gateway is stopped (SIGSTOP: a peer that takes nothing, its link still open)
/// for longer than Zenoh's `wait_before_close` (5 s) while site a feeds 4 drones at 500 Hz:
/// site a's fabric does not slow down (a listener there gets every step the feeder makes,
/// and a's gateway's heartbeat goes on at its pace), what a's gateway could not send is
/// counted, and once b's gateway runs again the flow to b resumes.
#[test]
fn a_stopped_peer_does_not_slow_the_sending_fabric() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let (a_cfg, b_cfg) = site_pair(dir.path(), port, r#""drone/*/targets""#, "out_queue = 64");
    let (a, b) = (Namespace::new(), Namespace::new());
    let mut on_b = peer(&b, "listener (site b)", "targets-peer", &b_cfg, &[]);
    let mut on_a = peer(
        &a,
        "listener (site a)",
        "targets-peer",
        &a_cfg,
        &["--health", "gateway"],
    );
    let gw_b = gateway(&b, "gateway b", &b_cfg);
    let _gw_a = gateway(&a, "gateway a", &a_cfg);
    let _feed = peer(
        &a,
        "feeder (site a)",
        "targets-peer",
        &a_cfg,
        &["--feed", "--period-ms", "2"],
    );
    let last_b = expect_targets(&mut on_b, 50, &BTreeMap::new());

    // Site a's listener reads along the whole time: what it got before the stop.
    let before = expect_targets(&mut on_a, 10, &BTreeMap::new());
    let beat = |l: &mut Proc| health_counter(l, "gateway", "beat", |_| true);
    let beat0 = beat(&mut on_a);
    gw_b.signal(libc::SIGSTOP);
    let stopped = Instant::now();
    let mut during = before.clone();
    let mut beats = vec![beat0];
    while stopped.elapsed() < Duration::from_secs(7) {
        during = expect_targets(&mut on_a, 100, &during);
        beats.push(beat(&mut on_a));
    }
    let (dropped, failed) = (
        health_counter(&mut on_a, "gateway", "out_dropped", |_| true),
        health_counter(&mut on_a, "gateway", "out_failed", |_| true),
    );
    gw_b.signal(libc::SIGCONT);
    // The feeder's steps during the stop (7 s at 500 Hz, 3500; at least a fifth of them
    // on a loaded machine) all reached site a's listener, in order (expect_targets).
    let steps = during[&0] - before[&0];
    eprintln!(
        "site b stopped {:.1} s: site a's listener took {steps} steps of each drone; a's \
         gateway: heartbeats {beats:?}, out_dropped {dropped}, out_failed {failed}",
        stopped.elapsed().as_secs_f64()
    );
    assert!(steps >= 700, "site a's fabric slowed: {steps} steps in 7 s");
    // A heartbeat every 200 ms: at least one a second while b was stopped.
    assert!(
        beats.last() >= Some(&(beat0 + 7)),
        "a's gateway's heartbeat slowed: {beats:?}"
    );
    // Flowing to b again, past what a's listener had seen before the stop ended: b's
    // gateway (no supervisor here) went on after SIGCONT, which ends epoll_wait with EINTR
    // (the runtime once took that for a stop signal and shut the service down).
    let resumed = BTreeMap::from_iter((0..4).map(|d| (d, during[&d].max(last_b[&d]))));
    expect_targets(&mut on_b, 20, &resumed);
}

/// `program` of site `ns` in a time namespace whose `CLOCK_MONOTONIC` is `ahead_s` ahead of
/// this one's: another host's clock (`unshare --time`; its child dies with it).
fn on_another_clock(
    ns: &Namespace,
    name: &str,
    ahead_s: u64,
    program: &str,
    config: &str,
    args: &[&str],
) -> Proc {
    let inner = command(ns, program, config, args);
    let mut c = ns.command("unshare".into());
    c.args([
        "--time",
        &format!("--monotonic={ahead_s}"),
        "--fork",
        "--kill-child",
        "--",
    ])
    .arg(inner.get_program())
    .args(inner.get_args());
    Proc::spawn(name, c)
}

/// Site b's gateway and listener run on a monotonic clock two hours ahead of site a's (a
/// time namespace: another host's clock, as after another boot). The targets arrive with
/// their capture times moved onto b's clock, by way of the wall clocks the hosts share:
/// their age on b is the crossing's, not two hours, and the rest of each message is as sent.
#[test]
fn another_hosts_capture_times_arrive_on_our_clock() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let (a_cfg, b_cfg) = site_pair(dir.path(), port, r#""drone/*/targets""#, "");
    let (a, b) = (Namespace::new(), Namespace::new());
    let ahead_s = 7200;
    let mut on_b = on_another_clock(
        &b,
        "listener (site b, 2 h ahead)",
        ahead_s,
        "targets-peer",
        &b_cfg,
        &[],
    );
    on_b.expect_ready("targets-peer", T);
    let mut gw_b = on_another_clock(
        &b,
        "gateway b (2 h ahead)",
        ahead_s,
        "skyweave-gateway",
        &b_cfg,
        &[],
    );
    gw_b.expect_ready("gateway", T);
    let _gw_a = gateway(&a, "gateway a", &a_cfg);
    let _feed = peer(
        &a,
        "feeder (site a)",
        "targets-peer",
        &a_cfg,
        &["--feed", "--stamp-now"],
    );

    let mut ages = Vec::new();
    while ages.len() < 40 {
        let l = on_b.expect_line("targets", T, |l| l.starts_with("targets "));
        let l = parse_line(&l);
        assert_eq!(l.num::<u8>("okp"), Some(1), "changed on the way: {:?}", l);
        ages.push(l.num::<i64>("age_ms").expect("age_ms"));
    }
    ages.sort_unstable();
    let (min, median, max) = (ages[0], ages[ages.len() / 2], ages[ages.len() - 1]);
    eprintln!(
        "site b, 2 h ahead: age of a's targets on b's clock {min}..{max} ms, median {median}"
    );
    // Unmoved they would be 7 200 000 ms old; moved, they are as old as the crossing (and
    // the wall clocks' disagreement, none here).
    assert!(min >= -1 && max < 5_000, "ages on b's clock: {ages:?}");
}

#[test]
fn a_site_with_another_sites_drone_id_does_not_start() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let a_cfg = site_config(
        dir.path(),
        "a",
        &format!("site = \"a\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\nout = [\"drone/*/targets\"]"),
    );
    let c_cfg = site_config(
        dir.path(),
        "c",
        &format!(
            "site = \"c\"\nconnect = [\"tcp/127.0.0.1:{port}\"]\ndrones = [3]\n\
             out = [\"drone/3/targets\"]\ndiscover_ms = 2000"
        ),
    );
    let (a, c) = (Namespace::new(), Namespace::new());
    let _gw_a = gateway(&a, "gateway a", &a_cfg);
    let exit = run_to_exit(command(&c, "skyweave-gateway", &c_cfg, &[]));
    assert_eq!(exit.code, Some(2), "{exit:?}");
    let line = exit.error_line();
    assert!(
        line.contains("[3]") && line.contains("\"a\"") && line.contains("(c)"),
        "{line}"
    );
}

#[test]
fn a_peer_without_the_credentials_gets_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let certs = dir.path().join("certs");
    let made = std::process::Command::new(repo().join("deploy/gateway-certs.sh"))
        .arg(&certs)
        .args(["site-a=127.0.0.1", "site-b=127.0.0.1", "site-x=127.0.0.1"])
        .output()
        .expect("deploy/gateway-certs.sh");
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    // Site x has a certificate of the station's CA, but its password is not in `users`.
    let users = std::fs::read_to_string(certs.join("users")).expect("users");
    let kept: Vec<&str> = users
        .lines()
        .filter(|l| !l.starts_with("site-x:"))
        .collect();
    std::fs::write(certs.join("users"), kept.join("\n") + "\n").expect("users");
    let c = |f: &str| certs.join(f).display().to_string();
    let tls = |site: &str| {
        format!(
            "tls_root_ca = {:?}\ntls_cert = {:?}\ntls_key = {:?}\n",
            c("ca.pem"),
            c(&format!("site-{site}.pem")),
            c(&format!("site-{site}.key"))
        )
    };
    let auth = |site: &str| {
        format!(
            "credentials = {:?}\nusers = {:?}\n",
            c(&format!("site-{site}.credentials")),
            c("users")
        )
    };
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let a_cfg = site_config(
        dir.path(),
        "a",
        &format!(
            "site = \"a\"\nlisten = [\"{endpoint}\"]\nout = [\"drone/*/targets\", \"health/*\"]\n{}{}",
            tls("a"),
            auth("a")
        ),
    );
    let receiver = |site: &str, extra: &str| {
        format!(
            "site = \"{site}\"\nconnect = [\"{endpoint}\"]\ndrones = []\nin = [\"drone/*/targets\"]\n\
             {}{extra}",
            tls(if site == "b" { "b" } else { "x" })
        )
    };
    let b_cfg = site_config(dir.path(), "b", &receiver("b", &auth("b")));
    let x_cfg = site_config(dir.path(), "x", &receiver("x", &auth("x")));
    let y_cfg = site_config(dir.path(), "y", &receiver("y", ""));
    let (a, b, x, y) = (
        Namespace::new(),
        Namespace::new(),
        Namespace::new(),
        Namespace::new(),
    );
    let mut listeners: Vec<Proc> = [(&b, &b_cfg, "b"), (&x, &x_cfg, "x"), (&y, &y_cfg, "y")]
        .into_iter()
        .map(|(ns, cfg, s)| {
            peer(
                ns,
                &format!("listener (site {s})"),
                "targets-peer",
                cfg,
                &["--health", "gateway"],
            )
        })
        .collect();
    let _gws: Vec<Proc> = [
        (&b, &b_cfg, "b"),
        (&x, &x_cfg, "x (wrong password)"),
        (&y, &y_cfg, "y (no credentials)"),
    ]
    .into_iter()
    .map(|(ns, cfg, s)| gateway(ns, &format!("gateway {s}"), cfg))
    .collect();
    let _gw_a = gateway(&a, "gateway a", &a_cfg);
    let _feed = peer(&a, "feeder (site a)", "targets-peer", &a_cfg, &["--feed"]);

    expect_targets(&mut listeners[0], 30, &BTreeMap::new());
    // By now the intruders had as long as site b; give them a second more, then look at
    // every heartbeat of their gateways so far.
    std::thread::sleep(Duration::from_secs(1));
    for l in &mut listeners[1..] {
        l.drain();
        let beats: Vec<String> = (l.seen.iter())
            .filter(|s| s.starts_with("health gateway "))
            .cloned()
            .collect();
        assert!(beats.len() >= 5, "{}: {} heartbeats", l.name, beats.len());
        for b in &beats {
            let h = parse_line(b);
            assert_eq!(
                h.num::<u64>("peers").unwrap_or(0),
                0,
                "{}: a session: {b}",
                l.name
            );
            assert_eq!(
                h.num::<u64>("in_msgs"),
                Some(0),
                "{}: received: {b}",
                l.name
            );
        }
        assert!(
            !l.seen.iter().any(|s| s.starts_with("targets ")),
            "{}: got targets",
            l.name
        );
    }
}

#[test]
fn frames_cross_only_as_downscaled_jpeg_at_their_pace() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let sim = std::fs::read_to_string(fabric::config("tests/configs/small-sim.toml"))
        .expect("small-sim.toml");
    let write = |name: &str, gateway: &str| {
        let path = dir.path().join(format!("{name}.toml"));
        std::fs::write(
            &path,
            format!("{sim}\n[gateway]\ndiscover_ms = 300\n{gateway}\n"),
        )
        .expect("write");
        path.display().to_string()
    };
    let a_cfg = write(
        "a",
        &format!(
            "site = \"a\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\nout = [\"drone/*/frame\"]\n\
             frame_width = 160\nframe_rate_hz = 4.0"
        ),
    );
    let b_cfg = write(
        "b",
        &format!(
            "site = \"b\"\nconnect = [\"tcp/127.0.0.1:{port}\"]\ndrones = []\nin = [\"drone/*/frame\"]"
        ),
    );
    let (a, b) = (Namespace::new(), Namespace::new());
    let mut listener = peer(
        &b,
        "frame-listen (site b)",
        "frame-listen",
        &b_cfg,
        &["--health", "gateway"],
    );
    let _gw_b = gateway(&b, "gateway b", &b_cfg);
    let _gw_a = gateway(&a, "gateway a", &a_cfg);
    let mut ingest = spawn_service(&a, "ingest (site a)", "skyweave-ingest", &a_cfg, &[]);
    ingest.expect_ready("ingest", T);
    // The camera is 640x360 at 10 Hz; what crosses is 160x90, at most 4 a second per drone.
    let first = listener.expect_line("a frame", T, |l| l.starts_with("frame "));
    let started = Instant::now();
    let mut frames = vec![first];
    while started.elapsed() < Duration::from_secs(2) {
        frames.push(listener.expect_line("frames", T, |l| l.starts_with("frame ")));
    }
    let secs = started.elapsed().as_secs_f64();
    let mut per_drone: BTreeMap<u32, u32> = BTreeMap::new();
    for f in &frames {
        let l = parse_line(f);
        assert_eq!(
            (l.num::<u32>("w"), l.num::<u32>("h")),
            (Some(160), Some(90)),
            "{f}"
        );
        assert_eq!(l.get("trace"), Some("ok"), "{f}");
        let d = l.word(0).and_then(|w| w.parse().ok()).expect("drone");
        *per_drone.entry(d).or_default() += 1;
    }
    for (d, n) in &per_drone {
        assert!(
            f64::from(*n) <= 4.0 * secs + 2.0,
            "drone {d}: {n} frames in {secs:.1} s"
        );
    }
    assert!(frames.len() >= 4, "{} frames in {secs:.1} s", frames.len());
}
