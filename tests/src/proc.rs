//! Starting, watching and killing the processes of a test fabric.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ipc_types::ports::NAMESPACE_ENV;

/// A workspace binary, built by `cargo build --workspace --bins` (which `cargo xtask test`
/// runs first).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
    let p = dir.join(name);
    assert!(
        p.is_file(),
        "{} is missing: run `cargo build --workspace --bins` (cargo xtask test does)",
        p.display()
    );
    p
}

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("repo root")
        .to_path_buf()
}

/// A private fabric: processes started with it see only each other. Its shared-memory
/// files are removed when it is dropped.
pub struct Namespace(pub String);

impl Namespace {
    pub fn new() -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        Self(format!(
            "t{}x{}",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        ))
    }

    /// Its files in /dev/shm.
    pub fn shm_files(&self) -> Vec<String> {
        let prefix = format!("sw{}_", self.0);
        std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().to_string())
                    .filter(|n| n.starts_with(&prefix))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Its /dev/shm files other than iceoryx2's process-wide management segment, which
    /// outlives the processes: what a process that ended cleanly must not leave behind.
    pub fn leftover_shm(&self) -> Vec<String> {
        self.shm_files()
            .into_iter()
            .filter(|f| !f.ends_with(".global_mgmt"))
            .collect()
    }

    /// Bytes its files occupy in /dev/shm (allocated blocks, not apparent sizes).
    pub fn shm_bytes(&self) -> u64 {
        use std::os::unix::fs::MetadataExt;
        self.shm_files()
            .iter()
            .filter_map(|n| std::fs::metadata(format!("/dev/shm/{n}")).ok())
            .map(|m| m.blocks() * 512)
            .sum()
    }

    /// Bytes its files could occupy once every page is touched (apparent sizes).
    pub fn shm_apparent_bytes(&self) -> u64 {
        self.shm_files()
            .iter()
            .filter_map(|n| std::fs::metadata(format!("/dev/shm/{n}")).ok())
            .map(|m| m.len())
            .sum()
    }

    pub fn command(&self, program: PathBuf) -> Command {
        let mut c = Command::new(program);
        c.env(NAMESPACE_ENV, &self.0).current_dir(repo());
        c
    }
}

impl Default for Namespace {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Namespace {
    fn drop(&mut self) {
        for f in self.shm_files() {
            let _ = std::fs::remove_file(format!("/dev/shm/{f}"));
        }
        let prefix = format!("sw{}_", self.0);
        remove_matching(std::path::Path::new("/tmp/iceoryx2"), &prefix);
    }
}

fn remove_matching(dir: &std::path::Path, prefix: &str) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.filter_map(|e| e.ok()) {
        let p = e.path();
        if p.is_dir() {
            remove_matching(&p, prefix);
        } else if e.file_name().to_string_lossy().starts_with(prefix) {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// A child process whose stdout lines can be awaited.
pub struct Proc {
    pub name: String,
    child: Child,
    lines: mpsc::Receiver<String>,
    pub seen: Vec<String>,
}

impl Proc {
    pub fn spawn(name: &str, mut cmd: Command) -> Proc {
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .stdin(Stdio::null());
        let mut child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let out = child.stdout.take().expect("piped stdout");
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(|l| l.ok()) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        Proc {
            name: name.into(),
            child,
            lines: rx,
            seen: Vec::new(),
        }
    }

    /// Waits for a stdout line matching `pred`; panics with what was seen on timeout.
    pub fn expect_line(
        &mut self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&str) -> bool,
    ) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(l) => {
                    self.seen.push(l.clone());
                    if pred(&l) {
                        return l;
                    }
                }
                Err(_) => panic!(
                    "{}: no line {what} within {timeout:?}; last lines: {:?}",
                    self.name,
                    self.seen.iter().rev().take(10).collect::<Vec<_>>()
                ),
            }
        }
    }

    /// Takes every line printed so far into `seen` without waiting; returns how many.
    pub fn drain(&mut self) -> usize {
        let n = self.seen.len();
        while let Ok(l) = self.lines.try_recv() {
            self.seen.push(l);
        }
        self.seen.len() - n
    }

    /// Waits for the readiness line of unit `unit`: exactly `{unit} ready`, which the
    /// runtime prints once the unit's loop runs (services and test peers alike; none
    /// prints a readiness line of its own).
    pub fn expect_ready(&mut self, unit: &str, timeout: Duration) -> String {
        let want = format!("{unit} ready");
        self.expect_line(&want, timeout, |l| l == want)
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Waits for the process to end; panics after `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                // Keep what it printed last.
                while let Ok(l) = self.lines.try_recv() {
                    self.seen.push(l);
                }
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "{} did not end within {timeout:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
