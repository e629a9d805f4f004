//! The service manager's protocol as a real service speaks it: `skyweave-tracker` started
//! with `NOTIFY_SOCKET` and `WATCHDOG_USEC` (what systemd's `Type=notify` and `WatchdogSec=`
//! give it, and what `skyweave up` gives it) sends `READY=1`, then `WATCHDOG=1` with a
//! `STATUS=` of its counters from its event loop, and `STOPPING=1` on SIGTERM.

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

use skyweave_tests::fabric::{FABRIC, command, config};
use skyweave_tests::proc::{Namespace, Proc};

const T: Duration = Duration::from_secs(20);

/// Datagrams on `sock` until `until` holds for one, or `timeout`.
fn receive_until(
    sock: &UnixDatagram,
    timeout: Duration,
    mut until: impl FnMut(&str) -> bool,
) -> Vec<String> {
    let deadline = Instant::now() + timeout;
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while Instant::now() < deadline {
        if let Ok(n) = sock.recv(&mut buf) {
            let d = String::from_utf8_lossy(&buf[..n]).to_string();
            let done = until(&d);
            got.push(d);
            if done {
                return got;
            }
        }
    }
    panic!("no datagram as expected within {timeout:?}; got {got:?}");
}

#[test]
fn a_service_tells_its_manager_ready_alive_status_and_stopping() {
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("notify");
    let sock = UnixDatagram::bind(&path).expect("bind");
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut c = command(&ns, "skyweave-tracker", &config(FABRIC), &["--drone", "0"]);
    c.env("NOTIFY_SOCKET", &path).env("WATCHDOG_USEC", "400000");
    let mut p = Proc::spawn("tracker", c);

    let first = receive_until(&sock, T, |d| d.contains("READY=1"));
    let ready = first.last().expect("a datagram");
    assert!(ready.lines().any(|l| l.starts_with("STATUS=")), "{ready}");
    p.expect_ready("tracker-0", T);

    // Pings at half the watchdog (200 ms): several within a second, each with the counters.
    let t0 = Instant::now();
    let mut pings = 0;
    let alive = receive_until(&sock, T, |d| {
        if d.lines().any(|l| l == "WATCHDOG=1") {
            pings += 1;
        }
        pings == 4
    });
    let took = t0.elapsed();
    assert!(took < Duration::from_secs(5), "4 pings took {took:?}");
    let last = alive.last().expect("a ping");
    let status = last
        .lines()
        .find_map(|l| l.strip_prefix("STATUS="))
        .unwrap_or_else(|| panic!("no STATUS= beside the ping: {last:?}"));
    assert!(status.contains("selections=0"), "{status}");

    p.signal(libc::SIGTERM);
    receive_until(&sock, T, |d| d.lines().any(|l| l == "STOPPING=1"));
    assert_eq!(p.wait(T).code(), Some(0));
}

#[test]
fn without_a_manager_a_service_sends_nothing_and_runs_as_before() {
    let ns = Namespace::new();
    let mut c = command(&ns, "skyweave-tracker", &config(FABRIC), &["--drone", "0"]);
    c.env_remove("NOTIFY_SOCKET").env("WATCHDOG_USEC", "400000");
    let mut p = Proc::spawn("tracker", c);
    p.expect_ready("tracker-0", T);
    p.signal(libc::SIGTERM);
    assert_eq!(p.wait(T).code(), Some(0));
}
