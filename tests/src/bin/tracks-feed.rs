//! A scripted tracker for the localizer's integration tests: publishes `drone/{D}/tracks`
//! frame by frame, each frame once the localizer answered the previous one on
//! `drone/{D}/targets` (or `--reply-timeout-ms` passed, so it keeps going while the
//! localizer is down), and prints what comes back.
//!
//! Each frame the drone (20 m up, camera 75 degrees off nadir, 640x360, 90 degree field of
//! view) has moved and turned by 0.3 rad (yaw goes through every quadrant); it sees two
//! people 30 m ahead, 4 m left and right, whose boxes' bottom-centres are their exact
//! projected foot points, a box above the horizon and a grazing one. Lines:
//!
//! - `targets seq=S origin_ok=0|1 trace_ok=0|1 horizon=H grazing=G targets=ID:ERR_M,...`
//!   (ERR_M: distance of the target from the person's true foot point, metres; origin and
//!   trace checked against what was sent for that frame);
//! - `bad S KIND` for a bad message sent before frame S;
//! - and the lines of every feeder (`connected`, `timeout S`, `skip S`, `done`, `health ...`:
//!   see [`skyweave_tests::peer::feed`]). Ready (the runtime's line): `tracks-feed ready`.

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use ipc_types::ports::Sender;
use ipc_types::*;
use nalgebra::Point3;
use skyweave_tests::peer::feed::{self, AnsweredArgs, Recent, Script, Step};
use skyweave_tests::peer::{PeerArgs, say};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    peer: PeerArgs,
    #[command(flatten)]
    pace: AnsweredArgs,
    /// `FRAME:KIND`, KIND one of corrupt, drone, camera: an extra bad message before frame
    /// FRAME (corrupt list length, another drone's id, a camera with fx = 0).
    #[arg(long, value_parser = bad)]
    bad: Vec<(u64, Bad)>,
    /// Frames never sent (their sequence numbers are skipped: a gap downstream).
    #[arg(long)]
    skip: Vec<u64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Bad {
    Corrupt,
    Drone,
    Camera,
}

fn bad(s: &str) -> Result<(u64, Bad), String> {
    let (a, b) = s.split_once(':').ok_or("want FRAME:KIND")?;
    let kind = match b {
        "corrupt" => Bad::Corrupt,
        "drone" => Bad::Drone,
        "camera" => Bad::Camera,
        _ => return Err(format!("unknown kind {b:?}")),
    };
    Ok((a.parse().map_err(|_| "not a number")?, kind))
}

fn pose(seq: u64) -> Pose {
    Pose {
        x: seq as f64 * 0.5,
        y: -(seq as f64) * 0.25,
        z: 20.0,
        roll: 0.0,
        pitch: 0.0,
        yaw: (seq as f64 * 0.3) % std::f64::consts::TAU - std::f64::consts::PI,
    }
}

fn camera() -> CameraInfo {
    CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 75f64.to_radians())
}

/// True foot points of the two people of frame `seq` (track ids 1 and 2).
fn people(seq: u64) -> [Point3<f64>; 2] {
    let p = pose(seq);
    let (s, c) = p.yaw.sin_cos();
    let at =
        |fwd: f64, left: f64| Point3::new(p.x + fwd * c - left * s, p.y + fwd * s + left * c, 0.0);
    [at(30.0, 4.0), at(30.0, -4.0)]
}

fn frame(drone: u32, seq: u64) -> Tracks {
    let capture = monotonic_ns();
    let (pose, camera) = (pose(seq), camera());
    let mut m = Tracks {
        origin: Origin {
            drone,
            _reserved: 0,
            seq,
            capture_ns: capture,
            pose,
            camera,
        },
        ..Default::default()
    };
    m.trace.stamp(Stage::Capture, capture);
    let mut boxes = Vec::new();
    // Each person's box as a standing figure makes it: around the images of its feet and of
    // its head 1.75 m above them (off the image centre of a tilted camera the figure leans,
    // so the feet are not below the box centre), 8 px either side.
    for w in people(seq) {
        let (u, v, _) = camera.project(&pose, &w).expect("person in view");
        let head = Point3::new(w.x, w.y, w.z + 1.75);
        let (hu, hv, _) = camera.project(&pose, &head).expect("head in view");
        boxes.push(BoxPx::new(
            (u.min(hu) - 8.0) as f32,
            hv as f32,
            (u.max(hu) + 8.0) as f32,
            v as f32,
        ));
    }
    // Above the horizon (15 degrees above the optical axis is level), then grazing.
    let horizon_v = (camera.cy - camera.fy * 15f64.to_radians().tan()) as f32;
    boxes.push(BoxPx::new(300.0, 0.0, 320.0, 40.0));
    boxes.push(BoxPx::new(300.0, 0.0, 320.0, horizon_v + 4.0));
    for (k, bbox) in boxes.into_iter().enumerate() {
        m.tracks.push(Track {
            id: k as u64 + 1,
            bbox,
            score: 0.9,
            state: TrackState::Confirmed as u32,
            age: seq as u32,
            hits: seq as u32,
            ..Default::default()
        });
    }
    m
}

fn send(tx: &Sender<Tracks>, m: &Tracks, corrupt: bool) -> Result<()> {
    tx.publish(|out| {
        *out = *m;
        out.trace.stamp(Stage::TrackerSend, monotonic_ns());
        if corrupt {
            // SAFETY: `FixedList` is `#[repr(C)]` with its `u32` length first.
            unsafe { *std::ptr::from_mut(&mut out.tracks).cast::<u32>() = 9999 };
        }
    })?;
    Ok(())
}

fn report(m: &Targets, sent: &Recent<Tracks>) -> String {
    let want = sent.get(m.origin.seq);
    let origin_ok = want.is_some_and(|w| w.origin == m.origin);
    let t = &m.trace;
    let trace_ok = want.is_some_and(|w| {
        let (recv, send) = (t.get(Stage::LocalizerRecv), t.get(Stage::LocalizerSend));
        t.get(Stage::Capture) == w.trace.get(Stage::Capture)
            && t.get(Stage::TrackerSend).is_some()
            && recv.is_some()
            && recv >= t.get(Stage::TrackerSend)
            && send >= recv
    });
    let truth = people(m.origin.seq);
    let targets: Vec<String> = m
        .targets
        .iter()
        .map(|k| {
            let err = match k.track_id {
                1 | 2 => {
                    let w = truth[k.track_id as usize - 1];
                    ((k.x - w.x).powi(2) + (k.y - w.y).powi(2)).sqrt()
                }
                _ => f64::INFINITY,
            };
            format!("{}:{:.6}", k.track_id, err)
        })
        .collect();
    format!(
        "targets seq={} origin_ok={} trace_ok={} horizon={} grazing={} targets={}",
        m.origin.seq,
        origin_ok as u8,
        trace_ok as u8,
        m.rejected_horizon,
        m.rejected_grazing,
        if targets.is_empty() {
            "-".into()
        } else {
            targets.join(",")
        }
    )
}

/// The script: the two people frame by frame, with the bad messages asked for.
struct Tracker<'a> {
    cli: &'a Cli,
    tx: Sender<Tracks>,
    sent: Recent<Tracks>,
}

impl Script for Tracker<'_> {
    type Answer = Targets;

    fn connected(&self) -> bool {
        self.tx.subscribers() > 0
    }

    fn step(&mut self, seq: u64) -> Result<Step> {
        if self.cli.skip.contains(&seq) {
            return Ok(Step::Skipped);
        }
        let d = self.cli.peer.drone;
        let m = frame(d, seq);
        for &(_, kind) in self.cli.bad.iter().filter(|b| b.0 == seq) {
            let mut other = m;
            match kind {
                Bad::Corrupt => send(&self.tx, &m, true)?,
                Bad::Drone => {
                    other.origin.drone = d + 3;
                    send(&self.tx, &other, false)?;
                }
                Bad::Camera => {
                    other.origin.camera.fx = 0.0;
                    send(&self.tx, &other, false)?;
                }
            }
            say(&format!("bad {seq} {kind:?}"));
        }
        send(&self.tx, &m, false)?;
        self.sent.keep(seq, m);
        Ok(Step::Sent)
    }

    fn answer(&mut self, m: &Targets) -> (Option<u64>, String) {
        (Some(m.origin.seq), report(m, &self.sent))
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| {
        let (_, mut rt) = runtime::start("tracks-feed", &cli.peer.service)?;
        let d = cli.peer.drone;
        let mut script = Tracker {
            cli: &cli,
            tx: rt.sender(topic::tracks(d))?,
            sent: Recent::default(),
        };
        let targets = rt.receiver(topic::targets(d))?;
        let health = cli.peer.health_receiver(&rt)?;
        let feed = cli.pace.feed(&targets, health.as_ref());
        feed::run(&mut rt, &mut script, &feed)
    })
}
