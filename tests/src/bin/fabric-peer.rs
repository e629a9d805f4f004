//! A fabric participant for the integration tests: sends or receives every message type, or
//! streams frames until killed. It uses the same ports and runtime as the services.

use std::fmt::Debug;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use iceoryx2::prelude::ZeroCopySend;
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{Flow, ServiceRuntime, Wake, init_logging, load_config_or_exit};
use ipc_types::*;
use skyweave_tests::{TestSample, frame_pixels};

#[derive(Parser)]
struct Cli {
    #[arg(long)]
    config: PathBuf,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Send `count` samples of every message type and `count` frames (waiting for each frame
    /// to be consumed).
    SendAll {
        #[arg(long)]
        count: u64,
    },
    /// Receive and check `count` samples of every type; print `ready` once subscribed.
    RecvAll {
        #[arg(long)]
        count: u64,
    },
    /// Publish frames and detections of drone 0 at `rate` Hz until stopped.
    Stream {
        #[arg(long)]
        rate: f64,
        #[arg(long, default_value = "peer-stream")]
        name: String,
    },
    /// Print `frame SEQ` / `det SEQ` / `invalid ...` lines for drone 0 until stopped.
    Listen {
        #[arg(long, default_value = "peer-listen")]
        name: String,
    },
    /// Send one frame whose header disagrees with its payload, then one good frame.
    SendBadFrame,
}

fn main() -> Result<()> {
    init_logging();
    let cli = Cli::parse();
    let cfg = load_config_or_exit(&cli.config);
    match cli.cmd {
        Cmd::SendAll { count } => send_all(&cfg, count),
        Cmd::RecvAll { count } => recv_all(&cfg, count),
        Cmd::Stream { rate, name } => stream(&cfg, rate, &name),
        Cmd::Listen { name } => listen(&cfg, &name),
        Cmd::SendBadFrame => send_bad_frame(&cfg),
    }
}

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

const FRAME_CAP: usize = 112 * 48 * 3;

fn send_frame(tx: &ipc_types::ports::FrameSender, i: u64) -> Result<()> {
    let h = FrameHeader::make(i);
    tx.publish(h.payload_len as usize, |hdr, px| {
        *hdr = h;
        frame_pixels(i, px);
    })?;
    Ok(())
}

fn send_typed<T: TestSample + Debug + ZeroCopySend + bytemuck::Zeroable>(
    tx: &Sender<T>,
    i: u64,
) -> Result<()> {
    let v = T::make(i);
    tx.publish(|m| *m = v)?;
    Ok(())
}

fn send_all(cfg: &DeploymentConfig, count: u64) -> Result<()> {
    let rt = ServiceRuntime::new("peer-send", cfg)?;
    let f = rt.fabric();
    let det = f.sender::<Detections>(Topic::Detections(0))?;
    let trk = f.sender::<Tracks>(Topic::Tracks(0))?;
    let tgt = f.sender::<Targets>(Topic::Targets(0))?;
    let cmd = f.sender::<GuidanceCommand>(Topic::Command(0))?;
    let sel = f.sender::<TargetSelection>(Topic::Select(0))?;
    let glb = f.sender::<GlobalTracks>(Topic::GlobalTracks)?;
    let tru = f.sender::<SimTruth>(Topic::SimTruth)?;
    let hl = f.health_sender::<Health>("peer-health")?;
    let frames = f.frame_sender(0, FRAME_CAP)?;
    for i in 1..=count {
        send_typed(&det, i)?;
        send_typed(&trk, i)?;
        send_typed(&tgt, i)?;
        send_typed(&cmd, i)?;
        send_typed(&sel, i)?;
        send_typed(&glb, i)?;
        send_typed(&tru, i)?;
        send_typed(&hl, i)?;
        send_frame(&frames, i)?;
        // Frames are paced by the receiver's acknowledgement: its buffer is small.
        if frames.wait_consumed(1, Duration::from_secs(10)) != 1 {
            bail!("frame {i} was not consumed within 10 s");
        }
    }
    Ok(())
}

/// Checks samples of one type as they arrive, in order.
struct Checker<T: Debug + ZeroCopySend + 'static> {
    name: &'static str,
    rx: Receiver<T>,
    /// Samples seen (a Cell: the loop holds the receiver's listener borrowed meanwhile).
    seen: std::cell::Cell<u64>,
}

impl<T: TestSample + PartialEq + Debug + ZeroCopySend> Checker<T> {
    fn new(name: &'static str, rx: Receiver<T>) -> Self {
        Self {
            name,
            rx,
            seen: std::cell::Cell::new(0),
        }
    }

    fn drain(&self, failures: &mut Vec<String>) {
        while let Ok(Some(s)) = self.rx.receive() {
            let i = self.seen.get() + 1;
            self.seen.set(i);
            if *s.payload() != T::make(i) {
                failures.push(format!("{} sample {i} differs", self.name));
            }
        }
    }
}

fn recv_all(cfg: &DeploymentConfig, count: u64) -> Result<()> {
    let mut rt = ServiceRuntime::new("peer-recv", cfg)?;
    let f = rt.fabric();
    let det = Checker::new(
        "detections",
        f.receiver::<Detections>(Topic::Detections(0))?,
    );
    let trk = Checker::new("tracks", f.receiver::<Tracks>(Topic::Tracks(0))?);
    let tgt = Checker::new("targets", f.receiver::<Targets>(Topic::Targets(0))?);
    let cmd = Checker::new("command", f.receiver::<GuidanceCommand>(Topic::Command(0))?);
    let sel = Checker::new("select", f.receiver::<TargetSelection>(Topic::Select(0))?);
    let glb = Checker::new("global", f.receiver::<GlobalTracks>(Topic::GlobalTracks)?);
    let tru = Checker::new("truth", f.receiver::<SimTruth>(Topic::SimTruth)?);
    let hl = Checker::new("health", f.health_receiver::<Health>("peer-health")?);
    let frames = f.frame_receiver(0)?;
    let mut frames_ok = 0u64;
    let mut failures = Vec::new();

    let listeners = [
        det.rx.listener(),
        trk.rx.listener(),
        tgt.rx.listener(),
        cmd.rx.listener(),
        sel.rx.listener(),
        glb.rx.listener(),
        tru.rx.listener(),
        hl.rx.listener(),
        frames.listener(),
    ];
    say("ready");
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut timed_out = false;
    rt.run(&listeners, Some(Duration::from_millis(100)), |wake, _| {
        match wake {
            Wake::Input(8) => {
                while let Ok(Some(s)) = frames.receive() {
                    frames_ok += 1;
                    let i = frames_ok;
                    let h = *s.user_header();
                    if h != FrameHeader::make(i) || h.validate(s.payload().len()).is_err() {
                        failures.push(format!("frame header {i} differs"));
                    }
                    let mut want = vec![0u8; s.payload().len()];
                    frame_pixels(i, &mut want);
                    if s.payload() != want.as_slice() {
                        failures.push(format!("frame pixels {i} differ"));
                    }
                }
            }
            Wake::Input(_) | Wake::Tick => {
                det.drain(&mut failures);
                trk.drain(&mut failures);
                tgt.drain(&mut failures);
                cmd.drain(&mut failures);
                sel.drain(&mut failures);
                glb.drain(&mut failures);
                tru.drain(&mut failures);
                hl.drain(&mut failures);
            }
        }
        let done = [
            det.seen.get(),
            trk.seen.get(),
            tgt.seen.get(),
            cmd.seen.get(),
            sel.seen.get(),
            glb.seen.get(),
            tru.seen.get(),
            hl.seen.get(),
            frames_ok,
        ]
        .iter()
        .all(|&n| n >= count);
        if done {
            return Flow::Stop;
        }
        if Instant::now() > deadline {
            timed_out = true;
            return Flow::Stop;
        }
        Flow::Continue
    })?;
    for (name, n) in [
        ("detections", det.seen.get()),
        ("tracks", trk.seen.get()),
        ("targets", tgt.seen.get()),
        ("command", cmd.seen.get()),
        ("select", sel.seen.get()),
        ("global", glb.seen.get()),
        ("truth", tru.seen.get()),
        ("health", hl.seen.get()),
        ("frame", frames_ok),
    ] {
        say(&format!("received {name} {n}"));
    }
    for f in &failures {
        say(&format!("FAIL {f}"));
    }
    if timed_out || !failures.is_empty() {
        bail!(
            "recv-all failed (timed out: {timed_out}, {} mismatches)",
            failures.len()
        );
    }
    say("ok");
    Ok(())
}

fn stream(cfg: &DeploymentConfig, rate: f64, name: &str) -> Result<()> {
    let mut rt = ServiceRuntime::new(name, cfg)?;
    let frames = rt.fabric().frame_sender(0, FRAME_CAP)?;
    let det = rt.fabric().sender::<Detections>(Topic::Detections(0))?;
    say(&format!("started pid {}", std::process::id()));
    let mut seq = 0u64;
    rt.run(&[], Some(Duration::from_secs_f64(1.0 / rate)), |_, rt| {
        seq += 1;
        let mut h = FrameHeader::make(seq);
        h.origin.seq = seq;
        h.origin.capture_ns = monotonic_ns();
        let r = frames.publish(h.payload_len as usize, |hdr, px| {
            *hdr = h;
            frame_pixels(seq, px);
        });
        if let Err(e) = r {
            rt.counters.problem("send_failed", e);
        }
        let _ = det.publish(|m| {
            *m = Detections::make(seq);
            m.origin.seq = seq;
        });
        Flow::Continue
    })?;
    Ok(())
}

fn listen(cfg: &DeploymentConfig, name: &str) -> Result<()> {
    let mut rt = ServiceRuntime::new(name, cfg)?;
    let frames = rt.fabric().frame_receiver(0)?;
    let det = rt.fabric().receiver::<Detections>(Topic::Detections(0))?;
    let invalid = rt.counters.register("frames_invalid");
    say("ready");
    rt.run(&[frames.listener(), det.listener()], None, |wake, rt| {
        match wake {
            Wake::Input(0) => match frames.latest() {
                Ok(l) => {
                    for e in &l.invalid {
                        rt.counters.inc(invalid);
                        say(&format!("invalid {e}"));
                    }
                    if let Some(f) = l.frame {
                        let o = f.user_header().origin;
                        say(&format!(
                            "frame {} stale {} missed {} x {}",
                            o.seq, l.skipped_stale, l.missed, o.pose.x
                        ));
                    }
                }
                Err(e) => rt.counters.problem("receive_failed", e),
            },
            _ => {
                while let Ok(Some(s)) = det.receive() {
                    say(&format!("det {}", s.payload().origin.seq));
                }
            }
        }
        Flow::Continue
    })?;
    say("bye");
    Ok(())
}

fn send_bad_frame(cfg: &DeploymentConfig) -> Result<()> {
    let rt = ServiceRuntime::new("peer-bad", cfg)?;
    let frames = rt.fabric().frame_sender(0, FRAME_CAP)?;
    let good = FrameHeader::make(1);
    frames.publish(good.payload_len as usize, |hdr, px| {
        *hdr = good;
        hdr.height += 1; // claims a row more than it sends
        frame_pixels(1, px);
    })?;
    if frames.wait_consumed(1, Duration::from_secs(10)) != 1 {
        bail!("bad frame not consumed");
    }
    send_frame(&frames, 2)?;
    if frames.wait_consumed(1, Duration::from_secs(10)) != 1 {
        bail!("good frame not consumed");
    }
    Ok(())
}
