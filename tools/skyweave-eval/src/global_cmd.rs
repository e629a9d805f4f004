//! `skyweave-eval global`: the global tracker over a simulated scenario (see
//! [`skyweave_eval::global`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use global_tracker::{GlobalConfig, GlobalCount, GlobalFusion, GlobalGating};
use skyweave_eval::global::{
    FrameCounts, GlobalRun, GlobalRunOptions, InputMode, count_png, count_svg, run_sim,
};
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
    /// Also run the paper's plain method and each option beyond it on the same inputs.
    #[arg(long)]
    compare: bool,
    /// The paper's figure (counts per step) of the scenario's own `[global]` settings.
    #[arg(long)]
    png: Option<PathBuf>,
    /// The same figure as an SVG (for documents; may be given with `--png`).
    #[arg(long)]
    svg: Option<PathBuf>,
}

/// The variants of `--compare`: the paper's method, each option alone, all together.
fn variants(base: GlobalConfig) -> Vec<(String, GlobalConfig)> {
    let mut paper = base;
    paper.fusion = GlobalFusion::Select;
    paper.gating = GlobalGating::Euclidean;
    paper.count = GlobalCount::Reported;
    paper.keep_ids_by_drone_tracks = false;
    paper.hold_out_of_view = false;
    paper.restore_by_drone_tracks = false;
    paper.multi_view_evidence = false;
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

pub fn run(a: &GlobalArgs) -> anyhow::Result<()> {
    let cfg = ipc_types::DeploymentConfig::load(&a.scenario)?;
    let dt_s = a.dt.unwrap_or(1.0 / cfg.fabric.rate_hz);
    if !(dt_s > 0.0 && dt_s.is_finite()) {
        bail!("--dt {dt_s} must be a positive number of seconds");
    }
    if !(a.match_m > 0.0 && a.match_m.is_finite()) {
        bail!("--match-m {} must be a positive distance", a.match_m);
    }
    let base: GlobalConfig = cfg.section()?;
    let mut list = vec![("config".to_string(), base)];
    if a.compare {
        list.extend(variants(base));
    }
    let opts = GlobalRunOptions {
        steps: a.steps,
        dt_s,
        mode: a.input,
        min_visible: a.min_visible,
        match_m: a.match_m,
    };
    let mut det = match a.input {
        InputMode::Detector => Some(
            skyweave_eval::detector_boxes::DetectorBoxes::new(&cfg, &cfg.section()?)
                .context("input detector: cannot open the [detector] model")?,
        ),
        _ => None,
    };
    let runs = run_sim(
        &cfg,
        &opts,
        &list,
        det.as_mut()
            .map(|d| d as &mut dyn skyweave_eval::localize::FrameDetector),
    )?;
    let f0 = runs.first().map(|r| r.frames.as_slice()).unwrap_or(&[]);
    let mean = |v: fn(&skyweave_eval::global::FrameCounts) -> u32| {
        f0.iter().map(|f| v(f) as f64).sum::<f64>() / f0.len().max(1) as f64
    };
    println!(
        "{}: {} steps of {:.3} s, {} drones, {} actors, input {:?}; per step: mean {:.2} actors \
         seen by some camera, {:.2} detections of {:.0} possible",
        a.scenario.display(),
        a.steps,
        dt_s,
        cfg.drones.len(),
        cfg.section::<sim::SimConfig>()?.actors,
        a.input,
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
    let figures: [(&Option<PathBuf>, CountWriter); 2] = [(&a.png, count_png), (&a.svg, count_svg)];
    for (p, write) in figures {
        let Some(p) = p else { continue };
        write(f0, p).with_context(|| format!("cannot write {}", p.display()))?;
        println!("figure: {}", p.display());
    }
    Ok(())
}
