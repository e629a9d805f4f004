//! Records what the localizer placed next to what the simulator knows, for localization
//! metrics: subscribes `sim/truth` and `drone/{d}/targets` of the chosen drones (default:
//! every configured one), joins them by (drone, seq), and writes one JSON line per joined
//! frame to `--out` in the records format of `skyweave-eval localize --records`:
//! `{"drone", "seq", "actors": [{"id", "x", "y"}], "truth_boxes": [{"actor_id", "bbox"}],
//! "targets": [{"track_id", "x", "y", "bbox"}]}` (boxes as `[x1, y1, x2, y2]` pixels).
//! Prints `recorder ready` once subscribed and `done N` after `--frames N` joined frames,
//! then exits.

use std::collections::HashMap;
use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use ipc_types::ports::Receiver;
use ipc_types::runtime::{Flow, ServiceRuntime, Wake, init_logging, load_config_or_exit};
use ipc_types::{BoxPx, SimTruth, Targets, Topic};
use serde_json::{Value, json};

#[derive(Parser)]
struct Args {
    #[arg(long)]
    config: PathBuf,
    /// Records file (created).
    #[arg(long)]
    out: PathBuf,
    /// Joined frames after which to stop.
    #[arg(long)]
    frames: u64,
    /// Drones to record (default: all in the config).
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    drones: Vec<u32>,
    #[arg(long, default_value = "loc-recorder")]
    name: String,
}

/// Frames older than this many steps behind the newest are given up unjoined.
const KEEP_STEPS: u64 = 256;

fn corners(b: &BoxPx) -> Value {
    json!([b.x1, b.y1, b.x2, b.y2])
}

/// A truth message reduced to what a record needs: actors, and boxes per drone.
struct Truth {
    actors: Value,
    boxes: HashMap<u32, Value>,
}

fn truth_of(t: &SimTruth) -> Truth {
    Truth {
        actors: t
            .actors
            .iter()
            .map(|a| json!({"id": a.id, "x": a.x, "y": a.y}))
            .collect(),
        boxes: t
            .drones
            .iter()
            .map(|d| {
                let b: Value = d
                    .boxes
                    .iter()
                    .map(|b| json!({"actor_id": b.actor_id, "bbox": corners(&b.bbox)}))
                    .collect();
                (d.drone, b)
            })
            .collect(),
    }
}

fn targets_of(m: &Targets) -> Value {
    m.targets
        .iter()
        .map(|t| json!({"track_id": t.track_id, "x": t.x, "y": t.y, "bbox": corners(&t.bbox)}))
        .collect()
}

fn main() -> Result<()> {
    init_logging();
    let args = Args::parse();
    let cfg = load_config_or_exit(&args.config);
    let drones: Vec<u32> = if args.drones.is_empty() {
        cfg.drones.iter().map(|d| d.id).collect()
    } else {
        args.drones.clone()
    };
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let mut rt = ServiceRuntime::new(&args.name, &cfg)?;
    let truth_rx: Receiver<SimTruth> = rt.fabric().receiver(Topic::SimTruth)?;
    let tgt_rx: Vec<Receiver<Targets>> = drones
        .iter()
        .map(|&d| rt.fabric().receiver(Topic::Targets(d)))
        .collect::<Result<_, _>>()?;
    let mut listeners = vec![truth_rx.listener()];
    listeners.extend(tgt_rx.iter().map(|r| r.listener()));

    let mut truth: HashMap<u64, Truth> = HashMap::new();
    let mut pending: HashMap<(u32, u64), Value> = HashMap::new();
    let mut newest = 0u64;
    let mut joined = 0u64;
    let mut failed: Option<anyhow::Error> = None;
    println!("recorder ready: {} drones", tgt_rx.len());
    let _ = std::io::stdout().flush();
    rt.run(&listeners, None, |wake, _| {
        let Wake::Input(i) = wake else {
            return Flow::Continue;
        };
        if i == 0 {
            while let Ok(Some(s)) = truth_rx.receive() {
                let t = s.payload();
                newest = newest.max(t.seq);
                truth.insert(t.seq, truth_of(t));
            }
        } else {
            while let Ok(Some(s)) = tgt_rx[i - 1].receive() {
                let m = s.payload();
                newest = newest.max(m.origin.seq);
                pending.insert((m.origin.drone, m.origin.seq), targets_of(m));
            }
        }
        let mut ready: Vec<(u32, u64)> = pending
            .keys()
            .filter(|(d, seq)| truth.get(seq).is_some_and(|t| t.boxes.contains_key(d)))
            .copied()
            .collect();
        // Frames that became joinable together are written in capture order.
        ready.sort_by_key(|&(d, seq)| (seq, d));
        for (drone, seq) in ready {
            let targets = pending.remove(&(drone, seq)).expect("pending frame");
            let t = &truth[&seq];
            let rec = json!({
                "drone": drone,
                "seq": seq,
                "actors": t.actors,
                "truth_boxes": t.boxes[&drone],
                "targets": targets,
            });
            if let Err(e) = writeln!(w, "{rec}").and_then(|_| w.flush()) {
                failed = Some(anyhow::Error::new(e).context("cannot write the records"));
                return Flow::Stop;
            }
            joined += 1;
            if joined >= args.frames {
                return Flow::Stop;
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
    Ok(())
}
