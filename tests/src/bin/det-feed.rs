//! A scripted detector for the tracker's integration tests: publishes `drone/{D}/detections`
//! of two walking boxes frame by frame, each frame once the tracker answered the previous
//! one on `drone/{D}/tracks` (or `--reply-timeout-ms` passed, so it keeps going while the
//! tracker is down), and prints what comes back:
//!
//! - `tracks seq=S origin_ok=0|1 trace_ok=0|1 follow=STATUS:FOLLOWED tracks=ID:STATE:HITS:X1,...`
//!   (STATE t/c/l; origin and trace checked against what was sent for that frame);
//! - `select S ID`, `bad S KIND` for what the script sends besides frame S;
//! - and the lines of every feeder (`connected`, `timeout S`, `skip S`, `done`, `health ...`:
//!   see [`skyweave_tests::peer::feed`]). Ready (the runtime's line): `det-feed ready`.

use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Parser;
use ipc_types::ports::Sender;
use ipc_types::*;
use skyweave_tests::peer::feed::{self, AnsweredArgs, Recent, Script, Step};
use skyweave_tests::peer::{PeerArgs, say};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    peer: PeerArgs,
    #[command(flatten)]
    pace: AnsweredArgs,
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

fn report(m: &Tracks, sent: &Recent<Detections>) -> String {
    let want = sent.get(m.origin.seq);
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

/// The script: the walking boxes frame by frame, with the selections and bad messages asked
/// for.
struct Detector<'a> {
    cli: &'a Cli,
    det_tx: Sender<Detections>,
    sel_tx: Sender<TargetSelection>,
    sent: Recent<Detections>,
}

impl Script for Detector<'_> {
    type Answer = Tracks;

    fn connected(&self) -> bool {
        self.det_tx.subscribers() > 0
    }

    fn step(&mut self, seq: u64) -> Result<Step> {
        if self.cli.skip.iter().any(|&(a, b)| (a..=b).contains(&seq)) {
            return Ok(Step::Skipped);
        }
        self.feed(seq)?;
        Ok(Step::Sent)
    }

    fn answer(&mut self, m: &Tracks) -> (Option<u64>, String) {
        (Some(m.origin.seq), report(m, &self.sent))
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| {
        let (_, mut rt) = runtime::start("det-feed", &cli.peer.service)?;
        let d = cli.peer.drone;
        let mut script = Detector {
            cli: &cli,
            det_tx: rt.sender(topic::detections(d))?,
            sel_tx: rt.sender(topic::select(d))?,
            sent: Recent::default(),
        };
        let tracks = rt.receiver(topic::tracks(d))?;
        let health = cli.peer.health_receiver(&rt)?;
        let feed = cli.pace.feed(&tracks, health.as_ref());
        feed::run(&mut rt, &mut script, &feed)
    })
}

impl Detector<'_> {
    /// Sends what the script has for frame `seq`: selections, bad messages, then the frame.
    fn feed(&mut self, seq: u64) -> Result<()> {
        let (cli, drone) = (self.cli, self.cli.peer.drone);
        for &(_, id) in cli.select.iter().filter(|s| s.0 == seq) {
            self.sel_tx.publish(|m| {
                m.drone = drone;
                m.track_id = id;
                m.time_ns = monotonic_ns();
            })?;
            say(&format!("select {seq} {id}"));
        }
        let det_tx = &self.det_tx;
        let mut m = frame(drone, seq);
        for &(_, kind) in cli.bad.iter().filter(|b| b.0 == seq) {
            match kind {
                Bad::Corrupt => send(det_tx, &m, true)?,
                Bad::Drone => {
                    let mut other = m;
                    other.origin.drone = drone + 3;
                    send(det_tx, &other, false)?;
                }
                Bad::Dup | Bad::Old => {
                    let back = if kind == Bad::Dup { 1 } else { 2 };
                    let old = self
                        .sent
                        .get(seq.saturating_sub(back))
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
        self.sent.keep(seq, m);
        Ok(())
    }
}
