//! Records what the localizer placed next to what the simulator knows, for localization
//! metrics: subscribes `sim/truth` and `drone/{d}/targets` of the chosen drones (default:
//! every configured one), joins them by (drone, seq), and writes one JSON line per joined
//! frame to `--out` in the records format of `skyweave-eval localize --records`:
//! `{"drone", "seq", "actors": [{"id", "x", "y"}], "truth_boxes": [{"actor_id", "bbox"}],
//! "targets": [{"track_id", "x", "y", "bbox"}]}` (boxes as `[x1, y1, x2, y2]` pixels).
//! Once subscribed, the runtime prints `loc-recorder ready`; it prints `done N` after
//! `--frames N` joined frames, then exits.

use std::collections::{BTreeMap, HashMap};
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ipc_types::{BoxPx, SimTruth, Targets, topic};
use runtime::{Error, Event, Flow, ServiceArgs};
use serde_json::{Value, json};
use skyweave_tests::peer::join::Join;
use skyweave_tests::peer::say;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Records file (created).
    #[arg(long)]
    out: PathBuf,
    /// Joined frames after which to stop.
    #[arg(long)]
    frames: u64,
    /// Drones to record (default: all in the config).
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    drones: Vec<u32>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    Truth,
    Targets(u32),
}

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

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("loc-recorder", &args.service)?;
        let drones: Vec<u32> = if args.drones.is_empty() {
            cfg.drones.iter().map(|d| d.id).collect()
        } else {
            args.drones.clone()
        };
        let file = std::fs::File::create(&args.out).map_err(|e| {
            Error::cannot_start(format!("cannot create {}: {e}", args.out.display()))
        })?;
        let mut w = std::io::BufWriter::new(file);
        let truth_rx = rt.receiver(topic::sim_truth())?;
        let tgt_rx = drones
            .iter()
            .map(|&d| Ok((d, rt.receiver(topic::targets(d))?)))
            .collect::<Result<BTreeMap<_, _>, Error>>()?;
        let mut inputs = vec![(Input::Truth, truth_rx.listener())];
        inputs.extend(
            tgt_rx
                .iter()
                .map(|(d, r)| (Input::Targets(*d), r.listener())),
        );
        tracing::info!("recording {} drones", tgt_rx.len());

        let mut join: Join<Truth, Value> = Join::default();
        let mut joined = 0u64;
        let mut failed: Option<std::io::Error> = None;
        rt.run(&inputs, None, |event, _| {
            let Event::Input(input) = event else {
                return Flow::Continue;
            };
            match input {
                Input::Truth => {
                    while let Ok(Some(s)) = truth_rx.receive() {
                        join.truth(s.payload().seq, truth_of(s.payload()));
                    }
                }
                Input::Targets(d) => {
                    while let Ok(Some(s)) = tgt_rx[&d].receive() {
                        let o = s.payload().origin;
                        join.frame(o.drone, o.seq, targets_of(s.payload()));
                    }
                }
            }
            for ((drone, seq), targets) in join.joined(|t, d| t.boxes.contains_key(&d)) {
                // A joined frame's truth covers its drone.
                let Some(t) = join.truth_of(seq) else {
                    continue;
                };
                let rec = json!({
                    "drone": drone,
                    "seq": seq,
                    "actors": t.actors,
                    "truth_boxes": t.boxes[&drone],
                    "targets": targets,
                });
                if let Err(e) = writeln!(w, "{rec}").and_then(|_| w.flush()) {
                    failed = Some(e);
                    return Flow::Stop;
                }
                joined += 1;
                if joined >= args.frames {
                    return Flow::Stop;
                }
            }
            join.forget_old();
            Flow::Continue
        })?;
        if let Some(e) = failed {
            return Err(Error::failed(format!("cannot write the records: {e}")));
        }
        say(&format!("done {joined}"));
        Ok(())
    })
}
