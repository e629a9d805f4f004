//! Helpers of the workspace integration tests, written once for all of them:
//! - deterministic sample messages (so a receiving process can check what a sending process
//!   wrote): [`TestSample`], [`frame_pixels`];
//! - [`proc`]: starting, watching and killing processes in a private fabric;
//! - [`fabric`]: the configs, spawn helpers and exit checks of `tests/tests/*.rs`;
//! - [`lines`]: reading back the lines the test peers print ([`lines::parse_line`]);
//! - [`netns`]: two hosts on one machine (network namespaces joined by a veth pair);
//! - [`peer`]: what the test peers (`src/bin/*.rs`) print, and [`peer::feed`], the one loop
//!   of the scripted feeders.
//!
//! Readiness, the one rule: every process of a test, service or peer, says it is ready by the
//! runtime's line `{unit} ready` (printed once its loop runs), and tests wait for exactly
//! that line ([`proc::Proc::expect_ready`]); no peer prints a readiness line of its own.

use ipc_types::*;

pub mod fabric;
pub mod lines;
pub mod netns;
pub mod peer;
pub mod proc;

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
                frames_since_update: 0,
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
