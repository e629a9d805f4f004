//! Records what the detector found next to what the simulator knows, for detection metrics:
//! subscribes `sim/truth` and every configured drone's `drone/{d}/detections`, joins them by
//! (drone, seq), and writes for each joined frame
//! * `OUT/labels/sSSSSSS_dDD.txt`: the truth as YOLO labels (`0 cx cy w h`), the boxes that
//!   ingest's dataset export labels ([`ingest::dataset::labelled`]), visible boxes;
//! * `OUT/predictions/sSSSSSS_dDD.txt`: the detections (`class cx cy w h score`);
//!
//! both normalised by the frame size the detections carry, so `skyweave-eval detect
//! OUT/labels OUT/predictions` evaluates them. Prints `recorder ready` once subscribed and
//! `done N` after `--frames N` joined frames, then exits.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Parser;
use ipc_types::ports::Receiver;
use ipc_types::runtime::{Flow, ServiceRuntime, Wake, init_logging, load_config_or_exit};
use ipc_types::{BoxPx, Detection, Detections, SimTruth, Topic};

#[derive(Parser)]
struct Args {
    #[arg(long)]
    config: PathBuf,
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
    #[arg(long, default_value = "det-recorder")]
    name: String,
}

/// Frames older than this many steps behind the newest are given up unjoined.
const KEEP_STEPS: u64 = 256;

/// A frame's detections waiting for their truth.
struct Pending {
    width: u32,
    height: u32,
    detections: Vec<Detection>,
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
                .filter(|b| ingest::dataset::labelled(b))
                .map(|b| b.bbox)
                .collect();
            (d.drone, boxes)
        })
        .collect()
}

fn main() -> Result<()> {
    init_logging();
    let args = Args::parse();
    let cfg = load_config_or_exit(&args.config);
    for dir in ["labels", "predictions"] {
        let d = args.out.join(dir);
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let mut rt = ServiceRuntime::new(&args.name, &cfg)?;
    let truth_rx: Receiver<SimTruth> = rt.fabric().receiver(Topic::SimTruth)?;
    let det_rx: Vec<Receiver<Detections>> = cfg
        .drones
        .iter()
        .map(|d| rt.fabric().receiver(Topic::Detections(d.id)))
        .collect::<Result<_, _>>()?;
    let mut listeners = vec![truth_rx.listener()];
    listeners.extend(det_rx.iter().map(|r| r.listener()));

    let mut truth: HashMap<u64, HashMap<u32, Vec<BoxPx>>> = HashMap::new();
    let mut pending: HashMap<(u32, u64), Pending> = HashMap::new();
    let mut newest = 0u64;
    let mut joined = 0u64;
    let mut failed: Option<anyhow::Error> = None;
    println!("recorder ready: {} drones", det_rx.len());
    let _ = std::io::stdout().flush();
    let idle = (args.idle_exit_s > 0).then(|| std::time::Duration::from_secs(args.idle_exit_s));
    let mut last_message: Option<std::time::Instant> = None;
    let mut gave_up = false;
    let tick = idle.map(|_| std::time::Duration::from_millis(500));
    rt.run(&listeners, tick, |wake, rt| {
        let Wake::Input(i) = wake else {
            if let (Some(limit), Some(t)) = (idle, last_message)
                && t.elapsed() >= limit
            {
                gave_up = true;
                return Flow::Stop;
            }
            return Flow::Continue;
        };
        last_message = Some(std::time::Instant::now());
        if i == 0 {
            while let Ok(Some(s)) = truth_rx.receive() {
                let t = s.payload();
                newest = newest.max(t.seq);
                truth.insert(t.seq, truth_boxes(t));
            }
        } else {
            while let Ok(Some(s)) = det_rx[i - 1].receive() {
                let m = s.payload();
                newest = newest.max(m.origin.seq);
                if args.max_seq.is_some_and(|max| m.origin.seq > max) {
                    continue;
                }
                pending.insert(
                    (m.origin.drone, m.origin.seq),
                    Pending {
                        width: m.origin.camera.width,
                        height: m.origin.camera.height,
                        detections: m.detections.iter().copied().collect(),
                    },
                );
            }
        }
        let ready: Vec<(u32, u64)> = pending
            .keys()
            .filter(|(d, seq)| truth.get(seq).is_some_and(|t| t.contains_key(d)))
            .copied()
            .collect();
        for key in ready {
            let p = pending.remove(&key).expect("pending frame");
            if p.width == 0 || p.height == 0 {
                rt.counters.problem(
                    "frames_unsized",
                    format!("drone {} seq {}: no frame size", key.0, key.1),
                );
                continue;
            }
            if let Err(e) = write_frame(&args.out, key, &truth[&key.1][&key.0], &p) {
                failed = Some(e);
                return Flow::Stop;
            }
            joined += 1;
            if joined >= args.frames {
                return Flow::Stop;
            }
            // Progress, so a stalled run shows how far it got.
            if joined.is_multiple_of(20) {
                println!(
                    "joined {joined} (newest seq {newest}, {} waiting)",
                    pending.len()
                );
                let _ = std::io::stdout().flush();
            }
        }
        let horizon = newest.saturating_sub(KEEP_STEPS);
        truth.retain(|seq, _| *seq >= horizon);
        pending.retain(|(_, seq), _| *seq >= horizon);
        Flow::Continue
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    println!("done {joined}");
    if gave_up {
        let _ = std::io::stdout().flush();
        eprintln!(
            "det-recorder: nothing for {}s after {joined} of {} frames: {} detections messages \
             still without truth, {} truth steps kept",
            args.idle_exit_s,
            args.frames,
            pending.len(),
            truth.len()
        );
        std::process::exit(1);
    }
    Ok(())
}
