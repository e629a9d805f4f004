//! `skyweave-eval mot-embed`: appearance embeddings of an exported sequence's detections from
//! the real re-id model on the rendered crops. It replays the simulation `mot-export` ran
//! (same config, seed, steps and step length: the simulator is deterministic), renders every
//! drone's frame at each step, crops each `det.txt` box of that frame from it and embeds the
//! step's crops through `[embedder]`'s model in one batch, as the detector's embedder does
//! (cap and smallest box included). Writes `DIR/embeddings-reid/drone{D}.txt` (`frame,index,e1..e128`,
//! index = position among the frame's det.txt lines), what `skyweave-tracker --mot ...
//! --embeddings` reads. A box left out (too small, over the cap) has no line. Each frame's
//! `gt.txt` boxes are checked against the replayed truth: a replay that drifted from the
//! export is an error, not embeddings of the wrong crops.

use std::fmt::Write as _;
use std::path::PathBuf;

use algorithms::mot::MotFile;
use anyhow::{Context, bail};
use embedder::{Embedder, EmbedderConfig, FrameRef, StepFrame};
use ipc_types::Detection;
use sim::{SimConfig, Simulator};

#[derive(Debug, clap::Args)]
pub struct MotEmbedArgs {
    /// The deployment config `mot-export` was given (drones, cameras, scene, `[embedder]`).
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// The directory `mot-export` wrote (`drone{D}/gt/gt.txt`, `drone{D}/det/det.txt`).
    #[arg(long)]
    dir: PathBuf,
    /// The steps `mot-export` simulated.
    #[arg(long, default_value_t = 300)]
    steps: u64,
    /// The `--seed` `mot-export` was given, if any.
    #[arg(long)]
    seed: Option<u64>,
    /// Another re-id model than `[embedder] model`.
    #[arg(long)]
    model: Option<PathBuf>,
}

pub fn run(a: &MotEmbedArgs) -> anyhow::Result<()> {
    let cfg = ipc_types::DeploymentConfig::load(&a.config)?;
    let mut world: SimConfig = cfg.section()?;
    if let Some(seed) = a.seed {
        world.seed = seed;
    }
    let mut ecfg: EmbedderConfig = cfg.section()?;
    if let Some(m) = &a.model {
        ecfg.model = m.clone();
    }
    let env = detector::model::environment()?;
    let mut emb = Embedder::open(&ecfg, env)?;
    let mut sim = Simulator::with_settings(&cfg, &world)?;
    let n = sim.drone_count();
    let ids: Vec<u32> = (0..n).map(|i| sim.drone_id(i)).collect();
    let read = |sub: &str, id: u32| {
        let p = a.dir.join(format!("drone{id}/{sub}/{sub}.txt"));
        MotFile::read(&p).with_context(|| format!("{} (from mot-export)", p.display()))
    };
    let dets: Vec<MotFile> = ids
        .iter()
        .map(|&id| read("det", id))
        .collect::<Result<_, _>>()?;
    let gts: Vec<MotFile> = ids
        .iter()
        .map(|&id| read("gt", id))
        .collect::<Result<_, _>>()?;
    let mut frames: Vec<Vec<u8>> = (0..n)
        .map(|i| {
            let c = sim.camera(i);
            vec![0u8; c.width as usize * c.height as usize * 3]
        })
        .collect();
    let mut out = vec![String::new(); n];
    let (mut crops, mut left_out, mut model_us) = (0usize, 0usize, 0u64);
    let dt = 1.0 / cfg.fabric.rate_hz;
    for frame in 1..=a.steps {
        sim.step(dt);
        let f = frame as u32;
        let mut step_dets: Vec<Vec<Detection>> = Vec::with_capacity(n);
        for i in 0..n {
            check_truth(&mut sim, i, f, &gts[i], ids[i])?;
            let c = sim.camera(i);
            sim.render_into(i, &mut frames[i], c.width as usize * 3)
                .with_context(|| format!("drone {}: render frame {frame}", ids[i]))?;
            step_dets.push(dets[i].detections(f));
        }
        let step: Vec<StepFrame<'_>> = (0..n)
            .map(|i| {
                let c = sim.camera(i);
                StepFrame {
                    frame: FrameRef {
                        width: c.width,
                        height: c.height,
                        stride: c.width as usize * 3,
                        pixels: &frames[i],
                    },
                    detections: &step_dets[i],
                }
            })
            .collect();
        let (got, report) = emb
            .embed_step(&step)
            .with_context(|| format!("embedding frame {frame}"))?;
        crops += report.crops;
        left_out += report.left_out;
        model_us += report.total_us;
        for (i, fe) in got.iter().enumerate() {
            for (k, e) in fe.embeddings.iter().enumerate() {
                let Some(v) = e else { continue };
                let _ = write!(out[i], "{f},{k}");
                for x in v {
                    let _ = write!(out[i], ",{x:.6}");
                }
                out[i].push('\n');
            }
        }
    }
    let dir = a.dir.join("embeddings-reid");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (i, text) in out.iter().enumerate() {
        let p = dir.join(format!("drone{}.txt", ids[i]));
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
    }
    println!(
        "{}: {} frames x {n} drones, {crops} crops embedded ({left_out} left out) by {} in {:.1} s of embedding ({:.2} ms a crop)",
        dir.display(),
        a.steps,
        emb.path().display(),
        model_us as f64 / 1e6,
        model_us as f64 / 1e3 / crops.max(1) as f64
    );
    Ok(())
}

/// Every `gt.txt` box of frame `f` is one of the replayed simulation's truth boxes.
fn check_truth(sim: &mut Simulator, i: usize, f: u32, gt: &MotFile, id: u32) -> anyhow::Result<()> {
    let truth = sim.truth_boxes(i)?;
    let Some(rows) = gt.frames.get(&f) else {
        return Ok(());
    };
    for r in rows {
        let same = truth.iter().any(|t| {
            t.actor_id as i64 + 1 == r.id
                && (t.bbox.x1 - r.bbox.x1).abs() < 0.02
                && (t.bbox.y1 - r.bbox.y1).abs() < 0.02
                && (t.bbox.x2 - r.bbox.x2).abs() < 0.02
                && (t.bbox.y2 - r.bbox.y2).abs() < 0.02
        });
        if !same {
            bail!(
                "drone {id} frame {f}: gt.txt's box of id {} is not in the replayed simulation: \
                 give the config, --seed and --steps mot-export was given",
                r.id
            );
        }
    }
    Ok(())
}
