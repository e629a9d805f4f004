//! `skyweave top` in a real terminal: tmux runs it (160 x 50) against `skyweave up` of
//! tests/configs/small-sim.toml (two simulated drones, the whole pipeline); the captured
//! screen must list every unit as up with non-zero input and output rates and the global
//! tracker's live count, and `q` must quit it cleanly.

use std::process::Command;
use std::time::{Duration, Instant};

use skyweave_tests::proc::{Namespace, Proc, bin, repo};

const CONFIG: &str = "tests/configs/small-sim.toml";
const UNITS: [&str; 9] = [
    "ingest",
    "detector",
    "tracker-0",
    "tracker-1",
    "localizer-0",
    "localizer-1",
    "guidance-0",
    "guidance-1",
    "global-tracker",
];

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

/// A tmux server of its own (`-L`), killed when dropped.
struct Tmux(String);

impl Tmux {
    fn cmd(&self) -> Command {
        let mut c = Command::new("tmux");
        c.args(["-L", &self.0]);
        c
    }

    fn run(&self, args: &[&str]) -> String {
        let out = self.cmd().args(args).output().expect("tmux runs");
        assert!(
            out.status.success(),
            "tmux {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn screen(&self) -> String {
        self.run(&["capture-pane", "-p", "-t", "top"])
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd().arg("kill-server").output();
    }
}

/// `skyweave up`, ended with SIGTERM (its children with it) when dropped.
struct Up(Proc);

impl Drop for Up {
    fn drop(&mut self) {
        self.0.signal(libc::SIGTERM);
        let _ = self.0.wait(Duration::from_secs(20));
    }
}

/// The row of `unit` on `screen`, split into its columns.
fn row<'a>(screen: &'a str, unit: &str) -> Option<Vec<&'a str>> {
    screen
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .find(|c| c.first() == Some(&unit))
}

/// Columns: unit state pid restarts in/s out/s p50 p99 drops cpu rss.
fn flowing(screen: &str, unit: &str) -> bool {
    let Some(c) = row(screen, unit) else {
        return false;
    };
    let rate = |i: usize| c.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    c.get(1) == Some(&"up") && rate(4) > 0.0 && rate(5) > 0.0
}

#[test]
fn top_shows_every_unit_with_its_rates_and_quits_on_q() {
    let ns = Namespace::new();
    let mut c = ns.command(bin("skyweave"));
    c.args(["up", CONFIG]);
    let mut up = Up(Proc::spawn("up", c));
    wait_ready(&mut up.0, &UNITS);

    let tmux = Tmux(format!("skyweave-top-test-{}", std::process::id()));
    let top = bin("skyweave");
    let script = format!(
        "cd {} && SKYWEAVE_NAMESPACE={} {} top --config {CONFIG} --for 120s; echo \"top exited $?\"; sleep 60",
        repo().display(),
        ns.0,
        top.display()
    );
    tmux.run(&[
        "new-session",
        "-d",
        "-s",
        "top",
        "-x",
        "160",
        "-y",
        "50",
        &script,
    ]);

    // Rates need two refreshes and the debug-built detector a few seconds per batch at worst.
    let deadline = Instant::now() + Duration::from_secs(90);
    let mut screen = tmux.screen();
    while !(UNITS.iter().all(|u| flowing(&screen, u)) && screen.contains("live count")) {
        assert!(
            Instant::now() < deadline,
            "top never showed every unit flowing; the screen:\n{screen}"
        );
        std::thread::sleep(Duration::from_millis(500));
        screen = tmux.screen();
    }
    assert!(screen.contains("skyweave top: "), "{screen}");
    for u in UNITS {
        let c = row(&screen, u).expect("row");
        let pid: i32 = c[2].parse().expect("pid column");
        assert!(
            std::path::Path::new(&format!("/proc/{pid}")).exists(),
            "{u}: pid {pid} is no process:\n{screen}"
        );
        assert_eq!(c[3], "0", "{u} restarted:\n{screen}");
    }
    // The processes do work: the detector's CPU and RSS come from /proc.
    let det = row(&screen, "detector").expect("detector row");
    let rss: f64 = det[10].parse().expect("rss column");
    assert!(rss > 1.0, "detector RSS {rss} MiB:\n{screen}");
    // top's own unit is left out of its view.
    assert!(!screen.contains("top-"), "{screen}");

    tmux.run(&["send-keys", "-t", "top", "q"]);
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let s = tmux.screen();
        if s.contains("top exited") {
            assert!(s.contains("top exited 0"), "{s}");
            break;
        }
        assert!(Instant::now() < deadline, "q did not quit top:\n{s}");
        std::thread::sleep(Duration::from_millis(200));
    }
}
