//! Helpers of the workspace integration tests: deterministic sample messages (so a receiving
//! process can check what a sending process wrote), and process handling.

use ipc_types::*;

/// A message type whose `i`-th test sample both processes can build.
pub trait TestSample: Sized {
    fn make(i: u64) -> Self;
}

fn origin(i: u64) -> Origin {
    Origin {
        drone: (i % 4) as u32,
        _reserved: 0,
        seq: i,
        capture_ns: 1_000_000 + i,
        pose: Pose {
            x: i as f64 * 0.5,
            y: -(i as f64),
            z: 20.0 + i as f64,
            roll: 0.01,
            pitch: -0.02,
            yaw: 1.5,
        },
        camera: CameraInfo::from_hfov(640, 360, 1.5, 0.9),
    }
}

fn trace(i: u64) -> Trace {
    let mut t = Trace::default();
    t.stamp(Stage::Capture, 1_000_000 + i);
    t.stamp(Stage::IngestSend, 2_000_000 + i);
    t
}

fn bbox(i: u64, k: usize) -> BoxPx {
    let f = (i as f32) + k as f32 * 3.25;
    BoxPx::new(f, f + 1.0, f + 10.5, f + 30.25)
}

impl TestSample for FrameHeader {
    fn make(i: u64) -> Self {
        let (w, h) = (64 + (i as u32 % 3) * 16, 48);
        FrameHeader {
            origin: origin(i),
            trace: trace(i),
            width: w,
            height: h,
            stride: w * 3,
            pixel_format: PixelFormat::Rgb8 as u32,
            payload_len: (w * h * 3) as u64,
        }
    }
}

/// Pixels of the `i`-th test frame.
pub fn frame_pixels(i: u64, out: &mut [u8]) {
    for (k, b) in out.iter_mut().enumerate() {
        *b = ((k as u64).wrapping_mul(31).wrapping_add(i * 7) % 251) as u8;
    }
}

impl TestSample for Detections {
    fn make(i: u64) -> Self {
        let mut m = Detections {
            origin: origin(i),
            trace: trace(i),
            ..Default::default()
        };
        for k in 0..(i as usize % 7 + 1) {
            m.detections.push(Detection {
                bbox: bbox(i, k),
                score: 0.5 + k as f32 * 0.01,
                class_id: k as u32 % 2,
            });
        }
        m
    }
}

impl TestSample for Tracks {
    fn make(i: u64) -> Self {
        let mut m = Tracks {
            origin: origin(i),
            trace: trace(i),
            ..Default::default()
        };
        m.follow = FollowState {
            status: FollowStatus::Reacquiring as u32,
            frames_missing: 3,
            followed_id: 7,
            candidate_id: 9,
            last_box: bbox(i, 0),
            switches: 1,
            _reserved: 0,
        };
        for k in 0..(i as usize % 5 + 1) {
            m.tracks.push(Track {
                id: k as u64 + 1,
                bbox: bbox(i, k),
                vx: 1.5,
                vy: -2.0,
                score: 0.9,
                state: TrackState::Confirmed as u32,
                age: i as u32,
                hits: k as u32,
                frames_since_update: 0,
                class_id: 0,
            });
        }
        m
    }
}

impl TestSample for Targets {
    fn make(i: u64) -> Self {
        let mut m = Targets {
            origin: origin(i),
            trace: trace(i),
            rejected_horizon: 1,
            rejected_grazing: 2,
            ..Default::default()
        };
        for k in 0..(i as usize % 4 + 1) {
            m.targets.push(Target {
                track_id: k as u64,
                x: k as f64 * 1.25,
                y: -(i as f64),
                z: 0.0,
                cov: [0.1, 0.01, 0.01, 0.2],
                bbox: bbox(i, k),
                track_state: TrackState::Confirmed as u32,
                _reserved: 0,
            });
        }
        m
    }
}

impl TestSample for GlobalTracks {
    fn make(i: u64) -> Self {
        let mut m = GlobalTracks {
            step: i,
            time_ns: 5 + i,
            trace: trace(i),
            count: 3,
            drones_mask: 0b1011,
            ..Default::default()
        };
        for k in 0..3u64 {
            let mut g = GlobalTrack {
                global_id: 100 + k,
                x: k as f64,
                y: i as f64,
                vx: 0.5,
                vy: -0.5,
                cov: [1.0, 0.0, 0.0, 1.0],
                ..Default::default()
            };
            g.contributors.push(Contributor {
                drone: 1,
                _reserved: 0,
                track_id: k + 10,
            });
            g.contributors.push(Contributor {
                drone: 3,
                _reserved: 0,
                track_id: k + 20,
            });
            m.tracks.push(g);
        }
        m
    }
}

impl TestSample for GuidanceCommand {
    fn make(i: u64) -> Self {
        GuidanceCommand {
            origin: origin(i),
            trace: trace(i),
            vx: 1.0,
            vy: -1.0,
            vz: 0.0,
            yaw_rate: 0.25,
            mode: GuidanceMode::Follow as u32,
            _reserved: 0,
            target_id: i,
        }
    }
}

impl TestSample for TargetSelection {
    fn make(i: u64) -> Self {
        TargetSelection {
            drone: 2,
            _reserved: 0,
            track_id: i + 1,
            time_ns: 77 + i,
        }
    }
}

impl TestSample for SimTruth {
    fn make(i: u64) -> Self {
        let mut m = SimTruth {
            seq: i,
            capture_ns: 9 + i,
            sim_time: i as f64 / 30.0,
            ..Default::default()
        };
        for k in 0..6u32 {
            m.actors.push(ActorTruth {
                id: k,
                x: k as f64,
                y: -(k as f64),
                vx: 1.0,
                vy: 0.0,
                height: 1.8,
                width: 0.5,
                ..Default::default()
            });
        }
        for d in 0..4u32 {
            let mut dt = DroneTruth {
                drone: d,
                pose: origin(i).pose,
                ..Default::default()
            };
            dt.boxes.push(TruthBox {
                actor_id: d,
                visible_fraction: 0.75,
                bbox: bbox(i, d as usize),
                full_bbox: bbox(i, 0),
            });
            m.drones.push(dt);
        }
        m
    }
}

impl TestSample for Health {
    fn make(i: u64) -> Self {
        let mut h = Health {
            service: FixedStr::new("peer"),
            pid: 42,
            started_ns: 1,
            now_ns: 2 + i,
            heartbeat: i,
            ..Default::default()
        };
        h.counters.push(Counter {
            name: FixedStr::new("frames_in"),
            value: i * 10,
        });
        h
    }
}

pub mod proc {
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
}
