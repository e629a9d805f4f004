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
//! - `ready` once the localizer is connected, `done` after the last frame;
//! - `targets seq=S origin_ok=0|1 trace_ok=0|1 horizon=H grazing=G targets=ID:ERR_M,...`
//!   (ERR_M: distance of the target from the person's true foot point, metres; origin and
//!   trace checked against what was sent for that frame);
//! - `timeout S` when no targets came for frame S in time;
//! - `health pid=P beat=N NAME=VALUE ...` for each heartbeat of `--health UNIT`.

use std::collections::HashMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;
use clap::Parser;
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{Flow, ServiceRuntime, init_logging, load_config_or_exit};
use ipc_types::*;
use nalgebra::Point3;

#[derive(Parser)]
struct Cli {
    #[arg(long)]
    config: PathBuf,
    #[arg(long, default_value_t = 0)]
    drone: u32,
    /// Frames to send (0 = until killed).
    #[arg(long, default_value_t = 0)]
    frames: u64,
    /// How long to wait for the targets of a frame before sending the next one.
    #[arg(long, default_value_t = 2000)]
    reply_timeout_ms: u64,
    /// `FRAME:KIND`, KIND one of corrupt, drone, camera: an extra bad message before frame
    /// FRAME (corrupt list length, another drone's id, a camera with fx = 0).
    #[arg(long, value_parser = bad)]
    bad: Vec<(u64, Bad)>,
    /// Frames never sent (their sequence numbers are skipped: a gap downstream).
    #[arg(long)]
    skip: Vec<u64>,
    /// Print the heartbeats of this unit.
    #[arg(long)]
    health: Option<String>,
    #[arg(long, default_value = "tracks-feed")]
    name: String,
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

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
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

fn report(m: &Targets, sent: &HashMap<u64, Tracks>) -> String {
    let want = sent.get(&m.origin.seq);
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

fn main() -> Result<()> {
    init_logging();
    let cli = Cli::parse();
    let cfg = load_config_or_exit(&cli.config);
    let mut rt = ServiceRuntime::new(&cli.name, &cfg)?;
    let d = cli.drone;
    let tx = rt.fabric().sender::<Tracks>(Topic::Tracks(d))?;
    let rx: Receiver<Targets> = rt.fabric().receiver(Topic::Targets(d))?;
    let health_rx: Option<Receiver<Health>> = match &cli.health {
        Some(unit) => Some(rt.fabric().health_receiver(unit)?),
        None => None,
    };
    let mut listeners = vec![rx.listener()];
    if let Some(h) = &health_rx {
        listeners.push(h.listener());
    }

    let timeout = Duration::from_millis(cli.reply_timeout_ms);
    let mut sent: HashMap<u64, Tracks> = HashMap::new();
    let mut ready = false;
    let mut next = 1u64;
    let mut awaiting: Option<(u64, Instant)> = None;
    let mut done = false;
    let mut last_beat = 0u64;
    let mut failure: Option<anyhow::Error> = None;

    rt.run(&listeners, Some(Duration::from_millis(10)), |_, _| {
        while let Ok(Some(s)) = rx.receive() {
            let m = s.payload();
            say(&report(m, &sent));
            if awaiting.is_some_and(|(seq, _)| seq == m.origin.seq) {
                awaiting = None;
            }
        }
        if let Some(h) = &health_rx {
            while let Ok(Some(s)) = h.receive() {
                let h = s.payload();
                if h.heartbeat != last_beat {
                    last_beat = h.heartbeat;
                    let kv: Vec<String> = h
                        .counters
                        .iter()
                        .map(|c| format!("{}={}", c.name.as_str(), c.value))
                        .collect();
                    say(&format!(
                        "health pid={} beat={} {}",
                        h.pid,
                        h.heartbeat,
                        kv.join(" ")
                    ));
                }
            }
        }
        if !ready {
            if tx.subscribers() == 0 || rx.publishers() == 0 {
                return Flow::Continue;
            }
            ready = true;
            say("ready");
        }
        if let Some((seq, deadline)) = awaiting {
            if Instant::now() < deadline {
                return Flow::Continue;
            }
            say(&format!("timeout {seq}"));
            awaiting = None;
        }
        if done {
            return Flow::Continue;
        }
        if cli.frames != 0 && next > cli.frames {
            done = true;
            say("done");
            return Flow::Continue;
        }
        let seq = next;
        next += 1;
        if cli.skip.contains(&seq) {
            say(&format!("skip {seq}"));
            return Flow::Continue;
        }
        let m = frame(d, seq);
        let r = (|| -> Result<()> {
            for &(_, kind) in cli.bad.iter().filter(|b| b.0 == seq) {
                let mut other = m;
                match kind {
                    Bad::Corrupt => send(&tx, &m, true)?,
                    Bad::Drone => {
                        other.origin.drone = d + 3;
                        send(&tx, &other, false)?;
                    }
                    Bad::Camera => {
                        other.origin.camera.fx = 0.0;
                        send(&tx, &other, false)?;
                    }
                }
                say(&format!("bad {seq} {kind:?}"));
            }
            send(&tx, &m, false)
        })();
        if let Err(e) = r {
            failure = Some(e);
            return Flow::Stop;
        }
        sent.insert(seq, m);
        sent.remove(&seq.saturating_sub(64));
        awaiting = Some((seq, Instant::now() + timeout));
        Flow::Continue
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(())
}
