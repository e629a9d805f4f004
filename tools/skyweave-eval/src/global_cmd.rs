//! `skyweave-eval global`: the global tracker over a simulated scenario (see
//! [`skyweave_eval::global`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use global_tracker::{GlobalConfig, GlobalCount, GlobalFusion, GlobalGating};
use skyweave_eval::global::{
    FrameCounts, GlobalRun, GlobalRunOptions, InputMode, count_png, count_svg,
    run_sim_with_appearance,
};
use skyweave_eval::global_appearance::CropEmbedder;
use skyweave_eval::plot::PlotError;

/// Writes the count figure in one format.
type CountWriter = fn(&[FrameCounts], &Path) -> Result<(), PlotError>;

#[derive(Debug, clap::Args)]
pub struct GlobalArgs {
    /// Scenario (deployment config: drones, cameras, scene, `[localizer]`, `[global]`).
    #[arg(long, default_value = "configs/scenarios/global-random.toml")]
    scenario: PathBuf,
    /// Simulated steps (global-tracker timesteps).
    #[arg(long, default_value_t = 600)]
    steps: u64,
    /// Seconds per step (default: 1 / fabric.rate_hz).
    #[arg(long)]
    dt: Option<f64>,
    /// truth: the actors' true positions; boxes: truth boxes through the per-drone
    /// tracker and the localizer (real localization error); detector: the config's
    /// `[detector]` on the rendered frames, then the same (the whole pipeline).
    #[arg(long, value_enum, default_value = "boxes")]
    input: InputMode,
    /// Smallest visible fraction of an actor that a camera detects.
    #[arg(long, default_value_t = 0.3)]
    min_visible: f32,
    /// Largest distance at which a track may pair with an actor, metres.
    #[arg(long, default_value_t = 1.0)]
    match_m: f64,
    /// The per-drone tracker of `--input boxes` and `detector`: paper (the paper's SORT
    /// settings), byte (the tracker service's default) or sort.
    #[arg(long, default_value = "paper")]
    tracker_preset: tracker::Preset,
    /// Also run the paper's plain method and each option beyond it on the same inputs.
    #[arg(long)]
    compare: bool,
    /// Appearance: the `[embedder]` re-id model on the rendered crops of every detection
    /// (with `--input truth`, of every visible truth box) gives the per-drone tracks'
    /// appearance (the per-drone preset is then deepsort), and `--compare` adds each main
    /// row with `[global] appearance` (`+app`).
    #[arg(long)]
    appearance: bool,
    /// Also print what each row's count error is made of (false objects, duplicates,
    /// missed actors by reason) and what removing each kind would pay.
    #[arg(long)]
    breakdown: bool,
    /// With `--input detector`: the detector's boxes are read from this file when it holds
    /// those of this scene (drones, cameras, `[sim]`), `[detector]`, model and `--dt` for at
    /// least `--steps` steps, else the detector runs and they are written there.
    #[arg(long)]
    detections: Option<PathBuf>,
    /// The paper's figure (counts per step) of the scenario's own `[global]` settings.
    #[arg(long)]
    png: Option<PathBuf>,
    /// The same figure as an SVG (for documents; may be given with `--png`).
    #[arg(long)]
    svg: Option<PathBuf>,
}

/// The variants of `--compare`: the paper's method, each option alone, all together.
pub fn variants(base: GlobalConfig) -> Vec<(String, GlobalConfig)> {
    let mut paper = base;
    paper.fusion = GlobalFusion::Select;
    paper.gating = GlobalGating::Euclidean;
    paper.count = GlobalCount::Reported;
    paper.keep_ids_by_drone_tracks = false;
    paper.hold_out_of_view = false;
    paper.restore_by_drone_tracks = false;
    paper.multi_view_evidence = false;
    paper.keep_side_by_side = false;
    paper.appearance = false;
    let with = |name: &str, f: &dyn Fn(&mut GlobalConfig)| {
        let mut s = paper;
        f(&mut s);
        (name.to_string(), s)
    };
    vec![
        ("paper".to_string(), paper),
        with("+count-confirmed", &|s| s.count = GlobalCount::Confirmed),
        with("+keep-ids", &|s| s.keep_ids_by_drone_tracks = true),
        with("+restore", &|s| s.restore_by_drone_tracks = true),
        with("+covariance", &|s| s.fusion = GlobalFusion::Covariance),
        with("+mahalanobis", &|s| s.gating = GlobalGating::Mahalanobis),
        with("+hold", &|s| s.hold_out_of_view = true),
        with("+keep-ids+cov+hold", &|s| {
            s.keep_ids_by_drone_tracks = true;
            s.fusion = GlobalFusion::Covariance;
            s.hold_out_of_view = true;
        }),
        with("+evidence", &|s| s.multi_view_evidence = true),
        with("+ids+cov+hold+evid", &|s| {
            s.keep_ids_by_drone_tracks = true;
            s.fusion = GlobalFusion::Covariance;
            s.hold_out_of_view = true;
            s.multi_view_evidence = true;
        }),
        with("+confirmed+evid", &|s| {
            s.count = GlobalCount::Confirmed;
            s.multi_view_evidence = true;
        }),
        with("+ids+cov+hold+conf+evid", &|s| {
            s.keep_ids_by_drone_tracks = true;
            s.fusion = GlobalFusion::Covariance;
            s.hold_out_of_view = true;
            s.count = GlobalCount::Confirmed;
            s.multi_view_evidence = true;
        }),
        with("+conf+evid+side", &|s| {
            s.count = GlobalCount::Confirmed;
            s.multi_view_evidence = true;
            s.keep_side_by_side = true;
        }),
        with("+ids+cov+hold+c+e+side", &|s| {
            s.keep_ids_by_drone_tracks = true;
            s.fusion = GlobalFusion::Covariance;
            s.hold_out_of_view = true;
            s.count = GlobalCount::Confirmed;
            s.multi_view_evidence = true;
            s.keep_side_by_side = true;
        }),
        with("+ids+restore+cov+hold", &|s| {
            s.keep_ids_by_drone_tracks = true;
            s.restore_by_drone_tracks = true;
            s.fusion = GlobalFusion::Covariance;
            s.hold_out_of_view = true;
        }),
        with("all", &|s| {
            s.count = GlobalCount::Confirmed;
            s.keep_ids_by_drone_tracks = true;
            s.fusion = GlobalFusion::Covariance;
            s.gating = GlobalGating::Mahalanobis;
            s.hold_out_of_view = true;
            s.restore_by_drone_tracks = true;
        }),
    ]
}

fn row(r: &GlobalRun) {
    let m = r.metrics();
    println!(
        "{:<24} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>5} {:>6} {:>6}",
        r.name,
        100.0 * r.count_share(),
        100.0 * r.count_share_over(),
        100.0 * r.count_share_under(),
        100.0 * r.count_share_seen(),
        100.0 * m.mota,
        100.0 * m.idf1,
        r.mot.switches,
        r.mot.false_positives,
        r.mot.misses
    );
}

/// The `--breakdown` tables (see [`skyweave_eval::count_errors`]).
fn breakdown(runs: &[GlobalRun]) {
    use skyweave_eval::count_errors::{ErrorKind, Miss};
    println!(
        "\ncount error per step (pairs within {} m): false objects, duplicates, missed actors \
         by reason",
        skyweave_eval::global::COUNT_NEAR_M
    );
    print!("{:<24} {:>6} {:>6}", "settings", "false", "dup");
    for m in Miss::ALL {
        print!(" {:>12}", m.name());
    }
    println!();
    for r in runs {
        let e = &r.errors;
        print!(
            "{:<24} {:>6.2} {:>6.2}",
            r.name,
            e.per_step(e.false_objects),
            e.per_step(e.duplicates)
        );
        for m in Miss::ALL {
            print!(" {:>12.2}", e.per_step(e.missed[m as usize]));
        }
        println!();
    }
    println!("\ncount% if one kind of error were gone (the others left as they are)");
    print!(
        "{:<24} {:>7} {:>7} {:>7} {:>9}",
        "settings", "count%", "-false", "-dup", "-false-dup"
    );
    for m in Miss::ALL {
        print!(" {:>12}", format!("+{}", m.name()));
    }
    println!();
    for r in runs {
        let e = &r.errors;
        print!(
            "{:<24} {:>7.1} {:>7.1} {:>7.1} {:>9.1}",
            r.name,
            100.0 * r.count_share(),
            100.0 * e.right_without(ErrorKind::FalseObjects),
            100.0 * e.right_without(ErrorKind::Duplicates),
            100.0 * e.right_without_over(),
        );
        for m in Miss::ALL {
            print!(" {:>12.1}", 100.0 * e.right_without(ErrorKind::Missed(m)));
        }
        println!();
    }
    println!("\nfalse objects' places (x, y m: steps, drones that fed them), most first");
    for r in runs {
        let places: Vec<String> = (r.errors.false_places(4).iter())
            .map(|&(x, y, n, drones)| {
                let ds: Vec<String> = (0..32)
                    .filter(|d| drones & (1 << d) != 0)
                    .map(|d: u32| d.to_string())
                    .collect();
                format!("({x:.1}, {y:.1}): {n} [{}]", ds.join(","))
            })
            .collect();
        println!("{:<24} {}", r.name, places.join("; "));
    }
}

/// `--appearance`'s rows: the main rows of `--compare` with `[global] appearance` on.
fn with_appearance(list: &[(String, GlobalConfig)]) -> Vec<(String, GlobalConfig)> {
    const MAIN: [&str; 5] = [
        "config",
        "paper",
        "+keep-ids",
        "+keep-ids+cov+hold",
        "+ids+cov+hold+evid",
    ];
    let app = list.iter().filter(|(n, _)| MAIN.contains(&n.as_str()));
    let mut v: Vec<(String, GlobalConfig)> = (app.clone())
        .map(|(n, s)| {
            (
                format!("{n}+app"),
                GlobalConfig {
                    appearance: true,
                    ..*s
                },
            )
        })
        .collect();
    // The cost alone: no gate (the largest cosine distance is 2), so no pair is forbidden
    // and Algorithm 1 keeps no detection for its appearance.
    v.extend(app.filter(|(n, _)| n != "config").map(|(n, s)| {
        let s = GlobalConfig {
            appearance: true,
            appearance_gate: 2.0,
            ..*s
        };
        (format!("{n}+app-cost"), s)
    }));
    v
}

/// [`run_sim`] on the detector's boxes, from `--detections` when it has them.
fn run_detector(
    a: &GlobalArgs,
    cfg: &ipc_types::DeploymentConfig,
    opts: &GlobalRunOptions,
    list: &[(String, GlobalConfig)],
    mut emb: Option<&mut CropEmbedder>,
) -> anyhow::Result<Vec<GlobalRun>> {
    use skyweave_eval::detection_cache::{self as cache, Recorder, Replay};
    let d: detector::DetectorConfig = cfg.section()?;
    let key = match &a.detections {
        Some(_) => {
            // What the frames and boxes depend on (not `[global]`, which the rows change).
            let sim: sim::SimConfig = cfg.section()?;
            let scene = format!("{:?} {:?} {:?} {sim:?}", cfg.fabric, cfg.camera, cfg.drones);
            let model = std::fs::read(&d.model)
                .with_context(|| format!("cannot read the model {}", d.model.display()))?;
            let (section, dt) = (format!("{d:?}"), opts.dt_s.to_bits().to_le_bytes());
            cache::fingerprint(&[scene.as_bytes(), section.as_bytes(), &model, &dt])
        }
        None => 0,
    };
    if let Some(p) = a.detections.as_deref().filter(|p| p.exists()) {
        match cache::read(p, key, cfg.drones.len()) {
            Ok(Some(steps)) if steps.len() as u64 >= opts.steps => {
                println!("detections: read from {}", p.display());
                let mut replay = Replay::new(steps);
                return Ok(run_sim_with_appearance(
                    cfg,
                    opts,
                    list,
                    Some(&mut replay),
                    emb,
                )?);
            }
            Ok(_) => println!(
                "detections: {} is of another run, written anew",
                p.display()
            ),
            Err(e) => println!("detections: {e}; written anew"),
        }
    }
    let mut det = skyweave_eval::detector_boxes::DetectorBoxes::new(cfg, &d)
        .context("input detector: cannot open the [detector] model")?;
    let mut rec = Recorder::new(&mut det);
    let runs = run_sim_with_appearance(cfg, opts, list, Some(&mut rec), emb.take())?;
    if let Some(p) = &a.detections {
        cache::write(p, key, &rec.steps)?;
        println!("detections: written to {}", p.display());
    }
    Ok(runs)
}

pub fn run(a: &GlobalArgs) -> anyhow::Result<()> {
    let cfg = ipc_types::DeploymentConfig::load(&a.scenario)?;
    let dt_s = a.dt.unwrap_or(1.0 / cfg.fabric.rate_hz);
    if !(dt_s > 0.0 && dt_s.is_finite()) {
        bail!("--dt {dt_s} must be a positive number of seconds");
    }
    if !(a.match_m > 0.0 && a.match_m.is_finite()) {
        bail!("--match-m {} must be a positive distance", a.match_m);
    }
    let preset = match a.appearance {
        true => tracker::Preset::DeepSort,
        false => a.tracker_preset,
    };
    if preset == tracker::Preset::DeepSort && !a.appearance {
        bail!("--tracker-preset deepsort needs appearance embeddings: give --appearance");
    }
    let base: GlobalConfig = cfg.section()?;
    let mut list = vec![("config".to_string(), base)];
    if a.compare {
        list.extend(variants(base));
    }
    if a.compare && a.appearance {
        let app = with_appearance(&list);
        list.extend(app);
    }
    let mut emb = match a.appearance {
        true => Some(
            CropEmbedder::new(&cfg.section()?)
                .map_err(anyhow::Error::msg)
                .context("--appearance: cannot open the [embedder] model")?,
        ),
        false => None,
    };
    let opts = GlobalRunOptions {
        steps: a.steps,
        dt_s,
        mode: a.input,
        min_visible: a.min_visible,
        match_m: a.match_m,
        tracker: preset,
    };
    let runs = match a.input {
        InputMode::Detector => run_detector(a, &cfg, &opts, &list, emb.as_mut())?,
        _ => run_sim_with_appearance(&cfg, &opts, &list, None, emb.as_mut())?,
    };
    if let Some(e) = &emb {
        println!(
            "appearance: {} crops embedded by {}, {:.2} ms a crop (render not counted)",
            e.crops,
            cfg.section::<embedder::EmbedderConfig>()?.model.display(),
            e.embed_us as f64 / 1000.0 / e.crops.max(1) as f64
        );
    }
    let f0 = runs.first().map(|r| r.frames.as_slice()).unwrap_or(&[]);
    let mean = |v: fn(&skyweave_eval::global::FrameCounts) -> u32| {
        f0.iter().map(|f| v(f) as f64).sum::<f64>() / f0.len().max(1) as f64
    };
    println!(
        "{}: {} steps of {:.3} s, {} drones, {} actors, input {:?} (per-drone {}); per step: \
         mean {:.2} actors seen by some camera, {:.2} detections of {:.0} possible",
        a.scenario.display(),
        a.steps,
        dt_s,
        cfg.drones.len(),
        cfg.section::<sim::SimConfig>()?.actors,
        a.input,
        preset.name(),
        mean(|f| f.seen),
        mean(|f| f.detections),
        mean(|f| f.all_cameras),
    );
    println!(
        "{:<24} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>5} {:>6} {:>6}",
        "settings", "count%", "over%", "under%", "seen%", "MOTA%", "IDF1%", "IDSW", "FP", "FN"
    );
    for r in &runs {
        row(r);
    }
    println!(
        "count%: steps whose count equals the actors in the area (over%, under%: above, below \
         it); seen%: equals the actors \
         seen by some camera; MOTA, IDF1, IDSW, FP, FN in world coordinates, pairs within {} m",
        a.match_m
    );
    if a.breakdown {
        breakdown(&runs);
    }
    let figures: [(&Option<PathBuf>, CountWriter); 2] = [(&a.png, count_png), (&a.svg, count_svg)];
    for (p, write) in figures {
        let Some(p) = p else { continue };
        write(f0, p).with_context(|| format!("cannot write {}", p.display()))?;
        println!("figure: {}", p.display());
    }
    Ok(())
}
