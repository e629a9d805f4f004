//! Records what the detector found next to what the simulator knows, for detection metrics:
//! subscribes `sim/truth` and every configured drone's `drone/{d}/detections`, joins them by
//! (drone, seq), and writes for each joined frame
//! * `OUT/labels/sSSSSSS_dDD.txt`: the truth as YOLO labels (`0 cx cy w h`), the boxes that
//!   the simulator's dataset export labels ([`sim::dataset::labelled`]), visible boxes;
//! * `OUT/predictions/sSSSSSS_dDD.txt`: the detections (`class cx cy w h score`);
//!
//! both normalised by the frame size the detections carry, so `skyweave-eval detect
//! OUT/labels OUT/predictions` evaluates them. Once subscribed, the runtime prints
//! `det-recorder ready`; it prints `done N` after `--frames N` joined frames, then exits.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ipc_types::{BoxPx, Detection, Detections, SimTruth, topic};
use runtime::{Error, Event, Flow, ServiceArgs};
use skyweave_tests::peer::join::Join;
use skyweave_tests::peer::say;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
    /// Joined frames after which to stop.
    #[arg(long)]
    frames: u64,
    /// Ignore frames after this sequence number (a stream may run on past what is recorded).
    #[arg(long)]
    max_seq: Option<u64>,
    /// Give up this many seconds after the last message (once one came): print
    /// `done N` with the frames joined so far and exit 1, so a lost message fails a test at
    /// once instead of hanging it. 0 = wait for `--frames` forever.
    #[arg(long, default_value_t = 0)]
    idle_exit_s: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    Truth,
    Detections(u32),
}

/// A frame's detections waiting for their truth.
struct Pending {
    width: u32,
    height: u32,
    detections: Vec<Detection>,
}

impl Pending {
    fn of(m: &Detections) -> Self {
        Pending {
            width: m.origin.camera.width,
            height: m.origin.camera.height,
            detections: m.detections.iter().copied().collect(),
        }
    }
}

/// `cx cy w h` of `b` normalised to a `w` x `h` frame.
fn yolo(out: &mut String, b: &BoxPx, w: u32, h: u32) {
    let (cx, cy) = b.centre();
    let (w, h) = (w as f32, h as f32);
    let _ = write!(
        out,
        "{:.6} {:.6} {:.6} {:.6}",
        cx / w,
        cy / h,
        b.width() / w,
        b.height() / h
    );
}

fn write_frame(out: &Path, key: (u32, u64), truth: &[BoxPx], p: &Pending) -> Result<()> {
    let name = format!("s{:06}_d{:02}.txt", key.1, key.0);
    let mut labels = String::new();
    for b in truth {
        labels.push_str("0 ");
        yolo(&mut labels, b, p.width, p.height);
        labels.push('\n');
    }
    let mut preds = String::new();
    for d in &p.detections {
        let _ = write!(preds, "{} ", d.class_id);
        yolo(&mut preds, &d.bbox, p.width, p.height);
        let _ = writeln!(preds, " {:.6}", d.score);
    }
    for (dir, text) in [("labels", labels), ("predictions", preds)] {
        let path = out.join(dir).join(&name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// The labelled truth boxes of each drone of one step.
fn truth_boxes(t: &SimTruth) -> HashMap<u32, Vec<BoxPx>> {
    t.drones
        .iter()
        .map(|d| {
            let boxes = d
                .boxes
                .iter()
                .filter(|b| sim::dataset::labelled(b))
                .map(|b| b.bbox)
                .collect();
            (d.drone, boxes)
        })
        .collect()
}

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("det-recorder", &args.service)?;
        for dir in ["labels", "predictions"] {
            let d = args.out.join(dir);
            std::fs::create_dir_all(&d)
                .map_err(|e| Error::cannot_start(format!("cannot create {}: {e}", d.display())))?;
        }
        let truth_rx = rt.receiver(topic::sim_truth())?;
        let det_rx = cfg
            .drones
            .iter()
            .map(|d| Ok((d.id, rt.receiver(topic::detections(d.id))?)))
            .collect::<Result<BTreeMap<_, _>, Error>>()?;
        let mut inputs = vec![(Input::Truth, truth_rx.listener())];
        inputs.extend(
            det_rx
                .iter()
                .map(|(d, r)| (Input::Detections(*d), r.listener())),
        );
        tracing::info!("recording {} drones", det_rx.len());

        let mut join: Join<HashMap<u32, Vec<BoxPx>>, Pending> = Join::default();
        let mut joined = 0u64;
        let mut failed: Option<anyhow::Error> = None;
        let idle = (args.idle_exit_s > 0).then(|| Duration::from_secs(args.idle_exit_s));
        let mut last_message: Option<Instant> = None;
        let mut gave_up = false;
        let tick = idle.map(|_| Duration::from_millis(500));
        rt.run(&inputs, tick, |event, rt| {
            let Event::Input(input) = event else {
                if let (Some(limit), Some(t)) = (idle, last_message)
                    && t.elapsed() >= limit
                {
                    gave_up = true;
                    return Flow::Stop;
                }
                return Flow::Continue;
            };
            last_message = Some(Instant::now());
            match input {
                Input::Truth => {
                    while let Ok(Some(s)) = truth_rx.receive() {
                        join.truth(s.payload().seq, truth_boxes(s.payload()));
                    }
                }
                Input::Detections(d) => {
                    while let Ok(Some(s)) = det_rx[&d].receive() {
                        let o = s.payload().origin;
                        join.seen(o.seq);
                        if args.max_seq.is_none_or(|max| o.seq <= max) {
                            join.frame(o.drone, o.seq, Pending::of(s.payload()));
                        }
                    }
                }
            }
            for (key, p) in join.joined(|t, d| t.contains_key(&d)) {
                if p.width == 0 || p.height == 0 {
                    rt.counters.problem(
                        "frames_unsized",
                        format!("drone {} seq {}: no frame size", key.0, key.1),
                    );
                    continue;
                }
                // A joined frame's truth covers its drone.
                let Some(truth) = join.truth_of(key.1).and_then(|t| t.get(&key.0)) else {
                    continue;
                };
                if let Err(e) = write_frame(&args.out, key, truth, &p) {
                    failed = Some(e);
                    return Flow::Stop;
                }
                joined += 1;
                if joined >= args.frames {
                    return Flow::Stop;
                }
                // Progress, so a stalled run shows how far it got.
                if joined.is_multiple_of(20) {
                    say(&format!(
                        "joined {joined} (newest seq {}, {} waiting)",
                        join.newest(),
                        join.waiting()
                    ));
                }
            }
            join.forget_old();
            Flow::Continue
        })?;
        if let Some(e) = failed {
            return Err(Error::failed(format!("{e:#}")));
        }
        say(&format!("done {joined}"));
        if gave_up {
            return Err(Error::failed(format!(
                "det-recorder: nothing for {}s after {joined} of {} frames: {} detections \
                 messages still without truth, {} truth steps kept",
                args.idle_exit_s,
                args.frames,
                join.waiting(),
                join.truth_steps()
            )));
        }
        Ok(())
    })
}
