//! A fabric participant for the integration tests: sends or receives every message type, or
//! streams frames until killed. It uses the same ports and runtime as the services; a peer
//! that waits on the fabric is ready when the runtime prints `{unit} ready` (`peer-recv`,
//! `peer-listen` or the `--name` given).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use ipc_types::ports::{FrameSender, Receiver, Sender};
use ipc_types::*;
use runtime::{Error, Event, Flow, ServiceArgs, ServiceRuntime};
use skyweave_tests::peer::say;
use skyweave_tests::{TestSample, frame_pixels};

#[derive(Parser)]
struct Cli {
    /// The deployment config.
    #[arg(long, value_name = "FILE")]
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
    /// Receive and check `count` samples of every type.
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| {
        let join = |unit: &str| {
            let args = ServiceArgs {
                config: cli.config.clone(),
                name: None,
            };
            runtime::start(unit, &args).map(|(_, rt)| rt)
        };
        match &cli.cmd {
            Cmd::SendAll { count } => send_all(&join("peer-send")?, *count),
            Cmd::RecvAll { count } => recv_all(&mut join("peer-recv")?, *count),
            Cmd::Stream { rate, name } => stream(&mut join(name)?, *rate),
            Cmd::Listen { name } => listen(&mut join(name)?),
            Cmd::SendBadFrame => send_bad_frame(&join("peer-bad")?),
        }
    })
}

const FRAME_CAP: usize = 112 * 48 * 3;

fn send_frame(tx: &FrameSender, i: u64) -> Result<()> {
    let h = FrameHeader::make(i);
    tx.publish(h.payload_len as usize, |hdr, px| {
        *hdr = h;
        frame_pixels(i, px);
    })?;
    Ok(())
}

fn send_typed<T: TestSample + Message>(tx: &Sender<T>, i: u64) -> Result<()> {
    let v = T::make(i);
    tx.publish(|m| *m = v)?;
    Ok(())
}

fn send_all(rt: &ServiceRuntime, count: u64) -> Result<(), Error> {
    let det = rt.sender(topic::detections(0))?;
    let trk = rt.sender(topic::tracks(0))?;
    let tgt = rt.sender(topic::targets(0))?;
    let cmd = rt.sender(topic::command(0))?;
    let sel = rt.sender(topic::select(0))?;
    let glb = rt.sender(topic::global_tracks())?;
    let tru = rt.sender(topic::sim_truth())?;
    let hl = rt
        .fabric()
        .health_sender("peer-health")
        .map_err(Error::cannot_start)?;
    let frames = rt.frame_sender(topic::frame(0), FRAME_CAP)?;
    let send = |i: u64| -> Result<()> {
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
        Ok(())
    };
    (1..=count).try_for_each(send).map_err(failed)
}

/// A failure while running (exit 1).
fn failed(e: anyhow::Error) -> Error {
    Error::failed(format!("{e:#}"))
}

/// Checks samples of one type as they arrive, in order.
struct Checker<T: Message> {
    name: &'static str,
    rx: Receiver<T>,
    /// Samples seen (a Cell: the loop holds the receiver's listener borrowed meanwhile).
    seen: std::cell::Cell<u64>,
}

impl<T: TestSample + PartialEq + Message> Checker<T> {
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

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    Messages,
    Frames,
}

fn recv_all(rt: &mut ServiceRuntime, count: u64) -> Result<(), Error> {
    let det = Checker::new("detections", rt.receiver(topic::detections(0))?);
    let trk = Checker::new("tracks", rt.receiver(topic::tracks(0))?);
    let tgt = Checker::new("targets", rt.receiver(topic::targets(0))?);
    let cmd = Checker::new("command", rt.receiver(topic::command(0))?);
    let sel = Checker::new("select", rt.receiver(topic::select(0))?);
    let glb = Checker::new("global", rt.receiver(topic::global_tracks())?);
    let tru = Checker::new("truth", rt.receiver(topic::sim_truth())?);
    let hl = Checker::new(
        "health",
        rt.fabric()
            .health_receiver("peer-health")
            .map_err(Error::cannot_start)?,
    );
    let frames = rt.frame_receiver(topic::frame(0))?;
    let mut frames_ok = 0u64;
    let mut failures = Vec::new();

    let mut inputs: Vec<_> = [
        det.rx.listener(),
        trk.rx.listener(),
        tgt.rx.listener(),
        cmd.rx.listener(),
        sel.rx.listener(),
        glb.rx.listener(),
        tru.rx.listener(),
        hl.rx.listener(),
    ]
    .into_iter()
    .map(|l| (Input::Messages, l))
    .collect();
    inputs.push((Input::Frames, frames.listener()));
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut timed_out = false;
    rt.run(&inputs, Some(Duration::from_millis(100)), |event, _| {
        let drain_all = |failures: &mut Vec<String>| {
            det.drain(failures);
            trk.drain(failures);
            tgt.drain(failures);
            cmd.drain(failures);
            sel.drain(failures);
            glb.drain(failures);
            tru.drain(failures);
            hl.drain(failures);
        };
        match event {
            Event::Input(Input::Frames) => {
                while let Ok(Some(s)) = frames.receive() {
                    // The sender publishes a round's messages before its frame and the next
                    // round once the frame is given back: drained while the frame is held,
                    // a round's messages are all there and none can be overwritten in its
                    // small buffer by the next (a loaded machine did, once).
                    drain_all(&mut failures);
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
            Event::Input(Input::Messages) | Event::Tick => drain_all(&mut failures),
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
        return Err(Error::failed(format!(
            "recv-all failed (timed out: {timed_out}, {} mismatches)",
            failures.len()
        )));
    }
    say("ok");
    Ok(())
}

fn stream(rt: &mut ServiceRuntime, rate: f64) -> Result<(), Error> {
    let frames = rt.frame_sender(topic::frame(0), FRAME_CAP)?;
    let det = rt.sender(topic::detections(0))?;
    say(&format!("started pid {}", std::process::id()));
    let mut seq = 0u64;
    let tick = Some(Duration::from_secs_f64(1.0 / rate));
    rt.run(&[], tick, |_: Event<()>, rt| {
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

fn listen(rt: &mut ServiceRuntime) -> Result<(), Error> {
    let frames = rt.frame_receiver(topic::frame(0))?;
    let det = rt.receiver(topic::detections(0))?;
    let invalid = rt.counters.register("frames_invalid");
    let inputs = [
        (Input::Frames, frames.listener()),
        (Input::Messages, det.listener()),
    ];
    rt.run(&inputs, None, |event, rt| {
        match event {
            Event::Input(Input::Frames) => match frames.latest() {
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

fn send_bad_frame(rt: &ServiceRuntime) -> Result<(), Error> {
    let frames = rt.frame_sender(topic::frame(0), FRAME_CAP)?;
    let good = FrameHeader::make(1);
    let send = || -> Result<()> {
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
    };
    send().map_err(failed)
}
