//! The operator console (issue 14), against real processes:
//! - in headless Debian chromium (playwright-core, `tests/browser/console.mjs`) against a
//!   simulated four-drone fabric under `skyweave up` (flip TTA off, the console on a free
//!   loopback port): four feeds that update with the tracks' boxes drawn over them, the map
//!   with four drones and the count; a click on a box makes guidance follow that track (read
//!   back here from `drone/{d}/command`) and the page shows it; a WebSocket from another
//!   origin is refused; a killed tracker and a killed console show on the page, which
//!   recovers without a reload. The screenshot is kept as `target/console/console.png`.
//! - bound beyond loopback (an address of a private network namespace), a request and a
//!   WebSocket without the token are refused, a wrong origin is refused, the login sets an
//!   `HttpOnly; SameSite=Strict` cookie; a console without its token file, or whose port is
//!   taken, exits 2 with one clear line.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use skyweave_tests::fabric::{DEFAULT, Exit, FABRIC, command, run_to_exit, spawn_service};
use skyweave_tests::proc::{Namespace, Proc, bin, repo};

const T: Duration = Duration::from_secs(120);

fn free_port(ip: &str) -> u16 {
    TcpListener::bind((ip, 0))
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// configs/default.toml with flip TTA off (30 Hz on two cores), the console on `listen`,
/// and no probe.
fn fabric_config(dir: &Path, listen: &str) -> PathBuf {
    let text = std::fs::read_to_string(repo().join(DEFAULT)).expect("default config");
    let console = "listen = \"127.0.0.1:8080\"";
    assert!(
        text.contains(console),
        "default.toml's [console] listen moved"
    );
    // Whatever default.toml says of flip TTA (a comment may follow the value): off.
    let tta = text
        .lines()
        .find(|l| l.starts_with("flip_tta = "))
        .and_then(|l| l.split('#').next())
        .expect("default.toml sets detector.flip_tta")
        .trim()
        .to_string();
    let mut text = text
        .replace(&tta, "flip_tta = false")
        .replace(console, &format!("listen = \"{listen}\""));
    let probe = text
        .find("[[service]]\nname = \"probe\"")
        .expect("the probe service");
    text.truncate(probe);
    assert!(
        text.contains("name = \"console\""),
        "the console is a [[service]] of default.toml"
    );
    let p = dir.join("console.toml");
    std::fs::write(&p, text).expect("write config");
    p
}

fn browser_paths() -> (PathBuf, PathBuf) {
    let chromium = PathBuf::from("/usr/bin/chromium");
    let modules = repo().join("target/browser/node_modules");
    assert!(
        chromium.is_file() && modules.join("playwright-core/package.json").is_file(),
        "chromium or playwright-core is missing: run `cargo xtask setup`"
    );
    (chromium, modules)
}

fn step(line: &str, name: &str) -> Option<serde_json::Value> {
    line.strip_prefix(name)
        .and_then(|r| r.strip_prefix(' '))
        .and_then(|j| serde_json::from_str(j).ok())
}

#[test]
fn the_console_in_a_browser_against_four_simulated_drones() {
    let (chromium, modules) = browser_paths();
    let ns = Namespace::new();
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port("127.0.0.1");
    let config = fabric_config(dir.path(), &format!("127.0.0.1:{port}"));
    let mut up = ns.command(bin("skyweave"));
    up.arg("up").arg(&config);
    let mut up = Proc::spawn("skyweave up", up);
    // In whatever order they come.
    for want in ["[console] console ready", "[detector] detector ready"] {
        if !up.seen.iter().any(|l| l == want) {
            up.expect_line(want, T, |l| l == want);
        }
    }
    let cfg = config.display().to_string();
    let mut cmds = spawn_service(&ns, "cmd-listen", "cmd-listen", &cfg, &[]);
    cmds.expect_ready("cmd-listen", T);

    let shots = repo().join("target/console");
    std::fs::create_dir_all(&shots).expect("target/console");
    let shot = shots.join("console.png");
    let _ = std::fs::remove_file(&shot);
    let mut node = std::process::Command::new("node");
    node.arg(repo().join("tests/browser/console.mjs"))
        .env("CONSOLE_URL", format!("http://127.0.0.1:{port}/"))
        .env("NODE_MODULES", &modules)
        .env("CHROMIUM", &chromium)
        .env("SHOT", &shot)
        .env("PROFILE", dir.path().join("chromium-profile"));
    let mut node = Proc::spawn("browser", node);

    let feeds = node.expect_line("the feeds step", T, |l| {
        l.starts_with("step feeds") || l.starts_with("fail")
    });
    let feeds = step(&feeds, "step feeds").unwrap_or_else(|| panic!("{feeds}"));
    eprintln!("console: feeds {feeds}");
    assert_eq!(feeds["map"]["drones"], 4, "{feeds}");

    // The click: guidance of that drone follows the clicked track.
    let clicked = node.expect_line("the click", T, |l| {
        l.starts_with("clicked") || l.starts_with("fail")
    });
    let clicked = step(&clicked, "clicked").unwrap_or_else(|| panic!("{clicked}"));
    let (d, track) = (
        clicked["drone"].as_u64().expect("drone"),
        clicked["track"].as_u64().expect("track"),
    );
    let t0 = Instant::now();
    let want = format!("mode=follow target={track} ");
    cmds.expect_line(
        "a command following the clicked track",
        Duration::from_secs(20),
        |l| l.starts_with(&format!("cmd {d} ")) && l.contains(&want),
    );
    eprintln!(
        "console: drone {d} follows track {track}, read on drone/{d}/command {:?} after the click line",
        t0.elapsed()
    );

    let mut seen = Vec::new();
    for name in [
        "step follow",
        "step headless",
        "step map",
        "step origin",
        "step service_restart",
        "step console_restart",
    ] {
        let l = node.expect_line(name, T, |l| l.starts_with(name) || l.starts_with("fail"));
        let v = step(&l, name).unwrap_or_else(|| panic!("{l}"));
        eprintln!("console: {name} {v}");
        seen.push(v);
    }
    assert_eq!(seen[0]["track"], track, "{}", seen[0]);
    assert!(shot.is_file(), "no screenshot at {}", shot.display());
    assert_eq!(seen[3]["foreign"], "refused");
    assert!(seen[4]["restarts"].as_u64() >= Some(1), "{}", seen[4]);
    assert_ne!(seen[5]["old_pid"], seen[5]["new_pid"]);
    node.expect_line("done", T, |l| l == "done" || l.starts_with("fail"));
    assert!(node.seen.iter().any(|l| l == "done"), "{:?}", node.seen);
    assert!(node.wait(T).success());

    up.signal(libc::SIGTERM);
    assert_eq!(up.wait(T).code(), Some(0));
    cmds.signal(libc::SIGTERM);
    let _ = cmds.wait(T);
}

// ---------------------------------------------------------------------------------------
// Beyond loopback

/// One HTTP/1.1 request on a fresh connection; the status and the whole answer's head.
fn http(addr: SocketAddr, request: &str) -> (u16, String) {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    s.write_all(request.as_bytes()).expect("write");
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    while !buf.windows(4).any(|w| w == b"\r\n\r\n") {
        match s.read(&mut chunk) {
            Ok(0) | Err(_) => break,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
    let text = String::from_utf8_lossy(&buf).to_string();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no HTTP status in {text:?}"));
    (status, text)
}

fn get(addr: SocketAddr, path: &str, extra: &str) -> (u16, String) {
    http(
        addr,
        &format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n{extra}Connection: close\r\n\r\n"),
    )
}

fn ws(addr: SocketAddr, extra: &str) -> u16 {
    get(
        addr,
        "/ws",
        &format!(
            "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\
             Sec-WebSocket-Version: 13\r\n{extra}"
        ),
    )
    .0
}

/// Runs `f` on a thread in a new network namespace whose loopback carries `10.77.0.1` too:
/// an address beyond loopback that no traffic leaves the namespace from.
fn in_private_network<R: Send + 'static>(f: impl FnOnce(&str) -> R + Send + 'static) -> R {
    std::thread::spawn(move || {
        // SAFETY: unshare(2) on this thread only; children it starts inherit its namespace.
        let r = unsafe { libc::unshare(libc::CLONE_NEWNET) };
        assert_eq!(
            r,
            0,
            "unshare(CLONE_NEWNET) failed (root needed): {}",
            std::io::Error::last_os_error()
        );
        for args in [
            &["link", "set", "lo", "up"][..],
            &["addr", "add", "10.77.0.1/32", "dev", "lo"],
        ] {
            let ok = std::process::Command::new("ip")
                .args(args)
                .status()
                .expect("ip (iproute2)");
            assert!(ok.success(), "ip {args:?}");
        }
        f("10.77.0.1")
    })
    .join()
    .expect("the namespace thread")
}

fn console_config(dir: &Path, console: &str) -> String {
    let base = std::fs::read_to_string(repo().join(FABRIC)).expect("base config");
    let p = dir.join("console-token.toml");
    std::fs::write(&p, format!("{base}\n[console]\n{console}\n")).expect("write config");
    p.display().to_string()
}

fn cannot_start(ns: &Namespace, cfg: &str) -> Exit {
    run_to_exit(command(ns, "skyweave-console", cfg, &[]))
}

#[test]
fn beyond_loopback_the_console_needs_its_token_and_its_own_origin() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dir_path = dir.path().to_path_buf();
    in_private_network(move |ip| {
        let ns = Namespace::new();
        let port = free_port(ip);
        let listen = format!("listen = \"{ip}:{port}\"");
        // No token file named, then one that is not there: exit 2, one line naming it.
        let e = cannot_start(&ns, &console_config(&dir_path, &listen));
        assert_eq!(e.code, Some(2), "{}", e.stderr);
        assert!(
            e.error_line().contains("console.token_file"),
            "{}",
            e.stderr
        );
        let token_file = dir_path.join("token");
        let cfg = console_config(
            &dir_path,
            &format!("{listen}\ntoken_file = \"{}\"", token_file.display()),
        );
        let e = cannot_start(&ns, &cfg);
        assert_eq!(e.code, Some(2), "{}", e.stderr);
        assert!(
            e.error_line().contains("cannot read the token file"),
            "{}",
            e.stderr
        );

        let token = "s3cret-token-of-the-test-0123";
        std::fs::write(&token_file, format!("{token}\n")).expect("token");
        let mut c = spawn_service(&ns, "console", "skyweave-console", &cfg, &[]);
        c.expect_ready("console", T);
        let addr: SocketAddr = format!("{ip}:{port}").parse().expect("addr");

        // The port is taken now: a second console exits 2 naming console.listen.
        let e = cannot_start(&ns, &cfg);
        assert_eq!(e.code, Some(2), "{}", e.stderr);
        assert!(
            e.error_line().contains("cannot listen on")
                && e.error_line().contains("console.listen"),
            "{}",
            e.stderr
        );

        // Without the token: the page sends to the login, the API and the socket refuse.
        let (s, head) = get(addr, "/", "");
        assert_eq!(s, 303, "{head}");
        assert!(
            head.to_ascii_lowercase().contains("location: /login"),
            "{head}"
        );
        assert_eq!(get(addr, "/api/state", "").0, 401);
        assert_eq!(get(addr, "/app.js", "").0, 401);
        let origin = format!("Origin: http://{addr}\r\n");
        assert_eq!(ws(addr, &origin), 401, "a WebSocket without the token");
        assert_eq!(
            get(addr, "/api/state?token=s3cret-token-of-the-test-0123", "").0,
            401,
            "never from the URL"
        );
        // A wrong token is refused; the right one gives an HttpOnly, SameSite=Strict session.
        let login = |t: &str| {
            let body = format!("token={t}");
            http(
                addr,
                &format!(
                    "POST /login HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/x-www-form-urlencoded\r\n\
                     Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
                    body.len()
                ),
            )
        };
        assert_eq!(login("wrong-token-wrong-token").0, 401);
        let (s, head) = login(token);
        assert_eq!(s, 303, "{head}");
        let set = head
            .lines()
            .find(|l| l.to_ascii_lowercase().starts_with("set-cookie:"))
            .unwrap_or_else(|| panic!("no cookie: {head}"));
        assert!(
            set.contains("HttpOnly") && set.contains("SameSite=Strict"),
            "{set}"
        );
        let session = set
            .split_once(':')
            .and_then(|(_, v)| v.trim().split(';').next())
            .expect("cookie value")
            .to_string();
        let cookie = format!("Cookie: {session}\r\n");
        assert_eq!(get(addr, "/api/state", &cookie).0, 200);
        assert_eq!(
            get(
                addr,
                "/api/state",
                &format!("Authorization: Bearer {token}\r\n")
            )
            .0,
            200
        );
        // The socket with the session: its own origin is taken, another one refused.
        assert_eq!(ws(addr, &format!("{cookie}{origin}")), 101);
        assert_eq!(
            ws(addr, &format!("{cookie}Origin: http://evil.example\r\n")),
            403
        );
        assert_eq!(ws(addr, &cookie), 403, "no origin at all");

        c.signal(libc::SIGTERM);
        assert!(c.wait(T).success());
    });
}
