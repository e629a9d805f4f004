//! A scripted detector for the tracker's integration tests: publishes `drone/{D}/detections`
//! of two walking boxes frame by frame, each frame once the tracker answered the previous
//! one on `drone/{D}/tracks` (or `--reply-timeout-ms` passed, so it keeps going while the
//! tracker is down), and prints what comes back:
//!
//! - `ready` once the tracker is connected, `done` after the last frame;
//! - `tracks seq=S origin_ok=0|1 trace_ok=0|1 follow=STATUS:FOLLOWED tracks=ID:STATE:HITS:X1,...`
//!   (STATE t/c/l; origin and trace checked against what was sent for that frame);
//! - `timeout S` when no tracks came for frame S in time;
//! - `health pid=P beat=N NAME=VALUE ...` for each heartbeat of `--health UNIT`.

use std::collections::HashMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{Flow, ServiceRuntime, init_logging, load_config_or_exit};
use ipc_types::*;

#[derive(Parser)]
struct Cli {
    #[arg(long)]
    config: PathBuf,
    #[arg(long, default_value_t = 0)]
    drone: u32,
    /// Frames to send (0 = until killed).
    #[arg(long, default_value_t = 0)]
    frames: u64,
    /// How long to wait for the tracks of a frame before sending the next one.
    #[arg(long, default_value_t = 2000)]
    reply_timeout_ms: u64,
    /// `FRAME:TRACK`: before frame FRAME, select TRACK (0 = clear).
    #[arg(long, value_parser = pair)]
    select: Vec<(u64, u64)>,
    /// `FRAME:KIND`, KIND one of: corrupt, drone, dup, old (an extra bad message before
    /// frame FRAME: corrupt list length, another drone's id, frame FRAME-1 again, frame
    /// FRAME-2 again), nan, inverted (frame FRAME carries an extra bad box).
    #[arg(long, value_parser = bad)]
    bad: Vec<(u64, Bad)>,
    /// `A-B` or `A`: frames never sent (a gap in the sequence numbers).
    #[arg(long, value_parser = range)]
    skip: Vec<(u64, u64)>,
    /// Print the heartbeats of this unit.
    #[arg(long)]
    health: Option<String>,
    #[arg(long, default_value = "det-feed")]
    name: String,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Bad {
    Corrupt,
    Drone,
    Dup,
    Old,
    Nan,
    Inverted,
}

fn pair(s: &str) -> Result<(u64, u64), String> {
    let (a, b) = s.split_once(':').ok_or("want A:B")?;
    Ok((
        a.parse().map_err(|_| "not a number")?,
        b.parse().map_err(|_| "not a number")?,
    ))
}

fn bad(s: &str) -> Result<(u64, Bad), String> {
    let (a, b) = s.split_once(':').ok_or("want FRAME:KIND")?;
    let kind = match b {
        "corrupt" => Bad::Corrupt,
        "drone" => Bad::Drone,
        "dup" => Bad::Dup,
        "old" => Bad::Old,
        "nan" => Bad::Nan,
        "inverted" => Bad::Inverted,
        _ => return Err(format!("unknown kind {b:?}")),
    };
    Ok((a.parse().map_err(|_| "not a number")?, kind))
}

fn range(s: &str) -> Result<(u64, u64), String> {
    let (a, b) = s.split_once('-').unwrap_or((s, s));
    Ok((
        a.parse().map_err(|_| "not a number")?,
        b.parse().map_err(|_| "not a number")?,
    ))
}

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// The two walking boxes of frame `seq`: A walks right, B walks left, 4 px per frame, far
/// apart vertically (never overlapping).
fn boxes(seq: u64) -> [BoxPx; 2] {
    let k = (seq % 100) as f32;
    [
        BoxPx::new(50.0 + 4.0 * k, 50.0, 90.0 + 4.0 * k, 150.0),
        BoxPx::new(550.0 - 4.0 * k, 200.0, 590.0 - 4.0 * k, 300.0),
    ]
}

fn frame(drone: u32, seq: u64) -> Detections {
    let capture = monotonic_ns();
    let mut m = Detections {
        origin: Origin {
            drone,
            _reserved: 0,
            seq,
            capture_ns: capture,
            pose: Pose {
                x: seq as f64 * 0.5,
                y: -(seq as f64),
                z: 20.0,
                roll: 0.0,
                pitch: 0.0,
                yaw: 1.5,
            },
            camera: CameraInfo::from_hfov(640, 360, 1.5, 0.9),
        },
        ..Default::default()
    };
    m.trace.stamp(Stage::Capture, capture);
    for bbox in boxes(seq) {
        m.detections.push(Detection {
            bbox,
            score: 0.9,
            class_id: 0,
        });
    }
    m
}

fn send(tx: &Sender<Detections>, m: &Detections, corrupt: bool) -> Result<()> {
    tx.publish(|out| {
        *out = *m;
        out.trace.stamp(Stage::DetectorSend, monotonic_ns());
        if corrupt {
            // SAFETY: `FixedList` is `#[repr(C)]` with its `u32` length first.
            unsafe { *std::ptr::from_mut(&mut out.detections).cast::<u32>() = 9999 };
        }
    })?;
    Ok(())
}

fn state_letter(s: u32) -> char {
    match TrackState::from_wire(s) {
        Some(TrackState::Tentative) => 't',
        Some(TrackState::Confirmed) => 'c',
        Some(TrackState::Lost) => 'l',
        None => '?',
    }
}

fn status_name(s: u32) -> &'static str {
    match FollowStatus::from_wire(s) {
        Some(FollowStatus::Idle) => "idle",
        Some(FollowStatus::Following) => "following",
        Some(FollowStatus::Reacquiring) => "reacquiring",
        Some(FollowStatus::Lost) => "lost",
        None => "?",
    }
}

fn report(m: &Tracks, sent: &HashMap<u64, Detections>) -> String {
    let want = sent.get(&m.origin.seq);
    let origin_ok = want.is_some_and(|w| w.origin == m.origin);
    let t = &m.trace;
    let trace_ok = want.is_some_and(|w| {
        let (recv, send) = (t.get(Stage::TrackerRecv), t.get(Stage::TrackerSend));
        t.get(Stage::Capture) == w.trace.get(Stage::Capture)
            && t.get(Stage::DetectorSend).is_some()
            && recv.is_some()
            && recv >= t.get(Stage::DetectorSend)
            && send >= recv
    });
    let tracks: Vec<String> = m
        .tracks
        .iter()
        .map(|k| {
            format!(
                "{}:{}:{}:{:.1}",
                k.id,
                state_letter(k.state),
                k.hits,
                k.bbox.x1
            )
        })
        .collect();
    format!(
        "tracks seq={} origin_ok={} trace_ok={} follow={}:{} tracks={}",
        m.origin.seq,
        origin_ok as u8,
        trace_ok as u8,
        status_name(m.follow.status),
        m.follow.followed_id,
        if tracks.is_empty() {
            "-".into()
        } else {
            tracks.join(",")
        }
    )
}

fn main() -> Result<()> {
    init_logging();
    let cli = Cli::parse();
    let cfg = load_config_or_exit(&cli.config);
    let mut rt = ServiceRuntime::new(&cli.name, &cfg)?;
    let d = cli.drone;
    let det_tx = rt.fabric().sender::<Detections>(Topic::Detections(d))?;
    let sel_tx = rt.fabric().sender::<TargetSelection>(Topic::Select(d))?;
    let trk_rx: Receiver<Tracks> = rt.fabric().receiver(Topic::Tracks(d))?;
    let health_rx: Option<Receiver<Health>> = match &cli.health {
        Some(unit) => Some(rt.fabric().health_receiver(unit)?),
        None => None,
    };
    let mut listeners = vec![trk_rx.listener()];
    if let Some(h) = &health_rx {
        listeners.push(h.listener());
    }

    let timeout = Duration::from_millis(cli.reply_timeout_ms);
    let mut sent: HashMap<u64, Detections> = HashMap::new();
    let mut ready = false;
    let mut next = 1u64;
    let mut awaiting: Option<(u64, Instant)> = None;
    let mut done = false;
    let mut last_beat = 0u64;
    let mut failure: Option<anyhow::Error> = None;

    rt.run(&listeners, Some(Duration::from_millis(10)), |_, _| {
        while let Ok(Some(s)) = trk_rx.receive() {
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
            if det_tx.subscribers() == 0 || trk_rx.publishers() == 0 {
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
        while cli.skip.iter().any(|&(a, b)| (a..=b).contains(&next)) {
            next += 1;
        }
        if cli.frames != 0 && next > cli.frames {
            done = true;
            say("done");
            return Flow::Continue;
        }
        let seq = next;
        next += 1;
        if let Err(e) = feed(&cli, seq, &det_tx, &sel_tx, &mut sent) {
            failure = Some(e);
            return Flow::Stop;
        }
        awaiting = Some((seq, Instant::now() + timeout));
        Flow::Continue
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(())
}

/// Sends what the script has for frame `seq`: selections, bad messages, then the frame.
fn feed(
    cli: &Cli,
    seq: u64,
    det_tx: &Sender<Detections>,
    sel_tx: &Sender<TargetSelection>,
    sent: &mut HashMap<u64, Detections>,
) -> Result<()> {
    for &(_, id) in cli.select.iter().filter(|s| s.0 == seq) {
        sel_tx.publish(|m| {
            m.drone = cli.drone;
            m.track_id = id;
            m.time_ns = monotonic_ns();
        })?;
        say(&format!("select {seq} {id}"));
    }
    let mut m = frame(cli.drone, seq);
    for &(_, kind) in cli.bad.iter().filter(|b| b.0 == seq) {
        match kind {
            Bad::Corrupt => send(det_tx, &m, true)?,
            Bad::Drone => {
                let mut other = m;
                other.origin.drone = cli.drone + 3;
                send(det_tx, &other, false)?;
            }
            Bad::Dup | Bad::Old => {
                let back = if kind == Bad::Dup { 1 } else { 2 };
                let old = sent
                    .get(&seq.saturating_sub(back))
                    .with_context(|| format!("frame {seq}: no frame {back} back to resend"))?;
                send(det_tx, old, false)?;
            }
            Bad::Nan | Bad::Inverted => {
                let bbox = if kind == Bad::Nan {
                    BoxPx::new(f32::NAN, 10.0, 50.0, 60.0)
                } else {
                    BoxPx::new(300.0, 10.0, 260.0, 60.0)
                };
                if !m.detections.push(Detection {
                    bbox,
                    score: 0.9,
                    class_id: 0,
                }) {
                    bail!("no room for a bad box");
                }
            }
        }
        say(&format!("bad {seq} {kind:?}"));
    }
    send(det_tx, &m, false)?;
    sent.insert(seq, m);
    sent.remove(&seq.saturating_sub(64));
    Ok(())
}
