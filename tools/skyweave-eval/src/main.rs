//! `skyweave-eval`: metrics. `skyweave-eval mot GT HYP [--iou 0.5]` prints CLEAR-MOT and
//! identity metrics per sequence and overall. `skyweave-eval detect LABELS PREDICTIONS` prints
//! detection counts, recall, precision, F1 and AP@IoU per class and overall.
//! `skyweave-eval localize [--config C] [--steps N] [--png H.png] [--svg H.svg]` runs the simulator in
//! process and prints the localization error of the exact foot points and of the truth
//! boxes (mean, geometric mean, median, max, the paper's bins).

mod global_cmd;
mod mot_embed_cmd;
mod mot_export_cmd;
mod soak_cmd;
mod suite_cmd;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use algorithms::mot::MotFile;
use anyhow::{Context, bail};
use clap::{Args, Parser, Subcommand};
use skyweave_eval::det_files::{read_ground_truth, read_predictions};
use skyweave_eval::detect::{self, DetectMetrics, DetectOptions};
use skyweave_eval::mot::{MotCounts, evaluate};
use skyweave_eval::plot::PlotError;

#[derive(Debug, Parser)]
#[command(name = "skyweave-eval", about = "skyweave metrics")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// CLEAR-MOT (MOTA, MOTP, MOTAL) and identity (IDF1, IDP, IDR) metrics, as py-motmetrics.
    ///
    /// GT and HYP are MOTChallenge text files, or directories: GT holding
    /// `<seq>/gt/gt.txt` (or `<seq>/gt.txt`) and HYP holding `<seq>.txt`; every sequence with
    /// both is evaluated.
    Mot {
        gt: PathBuf,
        hyp: PathBuf,
        /// Smallest IoU at which a hypothesis may match an object.
        #[arg(long, default_value_t = 0.5)]
        iou: f64,
    },
    /// Detection metrics: total positives, TP, FP, FN, recall, precision, F1 and AP.
    ///
    /// LABELS: a folder of YOLO label files (`class cx cy w h`, normalised, one `.txt` per
    /// image) or a COCO ground-truth JSON. PREDICTIONS: a folder of YOLO files with a score
    /// column (`class cx cy w h score`) or a COCO results JSON
    /// (`[{image_id, category_id, bbox, score}]`, with COCO ground truth). Predictions are
    /// matched greedily by descending score, each ground-truth box at most once, per class;
    /// counts are at `--conf`, AP over every prediction, in all-point (VOC2010+) and COCO
    /// 101-point interpolation. Malformed lines are reported and skipped.
    ///
    /// With `--sim` instead: the config's `[detector]` on the simulator's own frames, in
    /// process, against their truth boxes (labelled as the dataset export labels them); with
    /// `--h264-bitrate` the frames go through H.264 first, as from `skyweave-sim-camera`.
    Detect {
        #[arg(required_unless_present = "sim")]
        labels: Option<PathBuf>,
        #[arg(required_unless_present = "sim")]
        predictions: Option<PathBuf>,
        #[command(flatten)]
        opts: DetectOptions,
        #[command(flatten)]
        sim: SimDetectArgs,
    },
    /// Localization error over a simulated run, in process: each drone's truth boxes
    /// become a tracks message, the localizer library places them on the ground, each
    /// target is matched to its sim-truth actor through the truth boxes (IoU) and its
    /// horizontal distance from the actor's feet is the error. The exact projected foot
    /// points are localized too (the geometry alone, expected ~0).
    Localize(LocalizeArgs),
    /// The global tracker over a simulated scenario, in process: each step every drone's
    /// targets (true positions, or truth boxes through the per-drone tracker and the
    /// localizer), Algorithm 1 and SORT in world coordinates; the share of steps with the
    /// right count, MOTA, IDF1 and ID switches in world coordinates, the paper's figure.
    Global(global_cmd::GlobalArgs),
    /// Simulates a deployment and writes one MOTChallenge sequence per drone:
    /// `OUT/drone{D}/gt/gt.txt` (the labelled sim truth) and `OUT/drone{D}/det/det.txt`:
    /// the config's `[detector]` run over the rendered frames as the service does
    /// (`--detections detector`), or the truth corrupted like a detector's output
    /// (`--detections noise`), for the trackers to be scored against sim truth
    /// (`tools/sim-mot-table.sh`).
    MotExport(mot_export_cmd::MotExportArgs),
    /// Appearance embeddings of a `mot-export` directory's detections from the real re-id
    /// model (`[embedder]`) on the rendered crops: the simulation replayed, every det.txt
    /// box cropped from its frame, `DIR/embeddings-reid/drone{D}.txt` for `skyweave-tracker
    /// --embeddings` (`tools/sim-mot-table.sh`, preset `deepsort-reid`).
    MotEmbed(mot_embed_cmd::MotEmbedArgs),
    /// The soak (`cargo xtask soak`): `record` a running fabric's latency, rates, drops,
    /// memory and shared memory over time; `report` them against the targets, with a figure.
    #[command(subcommand)]
    Soak(soak_cmd::SoakCmd),
    /// A scenario suite (`configs/suites/*.toml`): scenes drawn from the file's
    /// distributions, each through the whole chain twice (true boxes, then the detector's
    /// boxes on the rendered frames); per scene, pooled and per movement: detection AP@0.5
    /// and recall/precision, per-drone MOTA/IDF1, localization error, the global count and
    /// world MOTA/IDF1, and each detector-fed / truth-fed ratio. Prints a table, writes
    /// `suite.json` and `suite.png`.
    Suite(suite_cmd::SuiteArgs),
}

fn main() -> ExitCode {
    runtime::init_logging_at("warn");
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Mot { gt, hyp, iou } => run_mot(&gt, &hyp, iou),
        Command::Global(a) => global_cmd::run(&a),
        Command::Suite(a) => suite_cmd::run(&a),
        Command::MotExport(a) => mot_export_cmd::run(&a),
        Command::MotEmbed(a) => mot_embed_cmd::run(&a),
        // A report whose targets do not all hold exits 3 (after printing it).
        Command::Soak(c) => match soak_cmd::run(&c) {
            Ok(false) => return ExitCode::from(3),
            other => other.map(|_| ()),
        },
        Command::Detect {
            labels,
            predictions,
            opts,
            sim,
        } => match (labels, predictions) {
            (Some(l), Some(p)) if !sim.sim => run_detect(&l, &p, &opts),
            _ => run_sim_detect(&sim, &opts),
        },
        Command::Localize(a) => run_localize(a),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("skyweave-eval: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn pairs(gt: &Path, hyp: &Path) -> anyhow::Result<Vec<(String, PathBuf, PathBuf)>> {
    if gt.is_file() && hyp.is_file() {
        let name = hyp.display().to_string();
        return Ok(vec![(name, gt.to_owned(), hyp.to_owned())]);
    }
    if !(gt.is_dir() && hyp.is_dir()) {
        bail!(
            "GT ({}) and HYP ({}) must both be files or both directories",
            gt.display(),
            hyp.display()
        );
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(gt).with_context(|| format!("cannot list {}", gt.display()))? {
        let dir = e?.path();
        let Some(name) = dir.file_name().map(|s| s.to_string_lossy().into_owned()) else {
            continue;
        };
        let g = [dir.join("gt/gt.txt"), dir.join("gt.txt")]
            .into_iter()
            .find(|p| p.is_file());
        let h = hyp.join(format!("{name}.txt"));
        if let Some(g) = g
            && h.is_file()
        {
            out.push((name, g, h));
        }
    }
    out.sort();
    if out.is_empty() {
        bail!(
            "no sequence has both ground truth under {} and tracks under {}",
            gt.display(),
            hyp.display()
        );
    }
    Ok(out)
}

fn run_mot(gt: &Path, hyp: &Path, iou: f64) -> anyhow::Result<()> {
    if !(0.0..=1.0).contains(&iou) {
        bail!("--iou {iou} is outside [0, 1]");
    }
    let list = pairs(gt, hyp)?;
    let mut overall = MotCounts::default();
    println!(
        "{:<16} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>4} {:>4} {:>4} {:>6} {:>6} {:>5} {:>5} {:>6} {:>7} {:>7} {:>6}",
        "",
        "IDF1",
        "IDP",
        "IDR",
        "Rcll",
        "Prcn",
        "GT",
        "MT",
        "PT",
        "ML",
        "FP",
        "FN",
        "IDs",
        "FM",
        "MOTA",
        "MOTP",
        "MOTP%",
        "MOTAL"
    );
    let many = list.len() > 1;
    for (name, g, h) in &list {
        let gf = MotFile::read(g)?;
        let hf = MotFile::read(h)?;
        let c = evaluate(&gf, &hf, iou);
        print_row(name, &c);
        overall.add(&c);
    }
    if many {
        print_row("OVERALL", &overall);
    }
    Ok(())
}

fn print_row(name: &str, c: &MotCounts) {
    let m = c.metrics();
    let p = |v: f64| 100.0 * v;
    println!(
        "{:<16} {:>6.1} {:>6.1} {:>6.1} {:>6.1} {:>6.1} {:>6} {:>4} {:>4} {:>4} {:>6} {:>6} {:>5} {:>5} {:>6.1} {:>7.3} {:>7.1} {:>6.1}",
        name,
        p(m.idf1),
        p(m.idp),
        p(m.idr),
        p(m.recall),
        p(m.precision),
        c.unique_objects,
        c.mostly_tracked,
        c.partially_tracked,
        c.mostly_lost,
        c.false_positives,
        c.misses,
        c.switches,
        c.fragmentations,
        p(m.mota),
        m.motp,
        m.motp_iou_percent,
        p(m.motal)
    );
}

/// `skyweave-eval detect --sim`: the detector on simulated frames, raw or after H.264.
#[derive(Debug, Args)]
struct SimDetectArgs {
    /// Score the config's `[detector]` on simulated frames instead of LABELS/PREDICTIONS.
    #[arg(long, conflicts_with_all = ["labels", "predictions"])]
    sim: bool,
    /// Deployment config of `--sim`: drones, cameras, scene and `[detector]`.
    #[arg(long, default_value = "configs/default.toml", requires = "sim")]
    config: PathBuf,
    /// Simulated steps (one frame per drone each).
    #[arg(long, default_value_t = 150, requires = "sim")]
    steps: u64,
    /// Seconds per step (default: 1 / fabric.rate_hz).
    #[arg(long, requires = "sim")]
    dt: Option<f64>,
    /// Pass every frame through H.264 at this bitrate first (x264enc zerolatency, a stream
    /// per drone at fabric.rate_hz, then avdec_h264), kbit/s.
    #[arg(long, value_name = "KBPS", requires = "sim", value_parser = clap::value_parser!(u32).range(10..=200_000))]
    h264_bitrate: Option<u32>,
    /// The detector's score threshold for the run (AP is taken over every prediction).
    #[arg(long, default_value_t = 0.001, requires = "sim")]
    min_score: f32,
}

fn check_detect_options(opts: &DetectOptions) -> anyhow::Result<()> {
    if !(0.0..=1.0).contains(&opts.iou) {
        bail!("--iou {} is outside [0, 1]", opts.iou);
    }
    if !opts.conf.is_finite() {
        bail!("--conf {} is not a number", opts.conf);
    }
    Ok(())
}

fn run_sim_detect(a: &SimDetectArgs, opts: &DetectOptions) -> anyhow::Result<()> {
    use skyweave_eval::detector_boxes::DetectorBoxes;
    check_detect_options(opts)?;
    if !(0.0..=1.0).contains(&a.min_score) {
        bail!("--min-score {} is outside [0, 1]", a.min_score);
    }
    let cfg = ipc_types::DeploymentConfig::load(&a.config)?;
    let dt_s = a.dt.unwrap_or(1.0 / cfg.fabric.rate_hz);
    if !(dt_s > 0.0 && dt_s.is_finite()) {
        bail!("--dt {dt_s} must be a positive number of seconds");
    }
    let mut d = cfg.section::<detector::DetectorConfig>()?;
    d.conf_threshold = a.min_score;
    let mut boxes = DetectorBoxes::new(&cfg, &d).with_context(|| {
        format!(
            "{}: [detector] model {} (run `cargo xtask setup` if ONNX Runtime is missing)",
            a.config.display(),
            d.model.display()
        )
    })?;
    if let Some(kbps) = a.h264_bitrate {
        boxes = boxes.with_h264(kbps, cfg.fabric.rate_hz)?;
    }
    let r = skyweave_eval::sim_detect::run(&cfg, a.steps, dt_s, &mut boxes)?;
    println!(
        "{}: {} steps of {dt_s:.4} s, frames {}",
        a.config.display(),
        a.steps,
        match a.h264_bitrate {
            Some(k) => format!("after H.264 at {k} kbit/s (x264enc zerolatency, avdec_h264)"),
            None => "as rendered (no compression)".into(),
        }
    );
    let names = std::collections::BTreeMap::from([(0u32, "person".to_string())]);
    print_detect_report(r.images, &r.gt, &r.preds, &names, opts);
    Ok(())
}

fn run_detect(labels: &Path, predictions: &Path, opts: &DetectOptions) -> anyhow::Result<()> {
    check_detect_options(opts)?;
    let gt = read_ground_truth(labels)?;
    let preds = read_predictions(predictions, &gt)?;
    for m in gt.malformed.iter().chain(&preds.malformed) {
        eprintln!("skyweave-eval: {m} (skipped)");
    }
    print_detect_report(gt.images, &gt.boxes, &preds.boxes, &gt.class_names, opts);
    Ok(())
}

fn print_detect_report(
    images: usize,
    gt: &[skyweave_eval::detect::GtBox],
    preds: &[skyweave_eval::detect::PredBox],
    class_names: &std::collections::BTreeMap<u32, String>,
    opts: &DetectOptions,
) {
    let r = detect::evaluate(gt, preds, opts);
    println!(
        "{} images, {} ground-truth boxes, {} predictions; IoU >= {}, counts at score >= {}, AP over all predictions",
        images,
        gt.len(),
        preds.len(),
        opts.iou,
        opts.conf
    );
    let ap = format!("{:.2}", opts.iou);
    println!(
        "{:<16} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>10} {:>10}",
        "class",
        "GT",
        "TP",
        "FP",
        "FN",
        "Rcll",
        "Prcn",
        "F1",
        format!("AP{ap}-all"),
        format!("AP{ap}-101")
    );
    for (c, m) in &r.per_class {
        let name = match class_names.get(c) {
            Some(n) => format!("{c} {n}"),
            None => c.to_string(),
        };
        print_detect_row(&name, m);
    }
    print_detect_row("all", &r.all);
    println!(
        "AP{ap}-all: all-point interpolation (PASCAL VOC 2010+): area under the precision envelope at every recall step"
    );
    println!(
        "AP{ap}-101: COCO 101-point interpolation: mean envelope precision at recall 0, 0.01, ..., 1"
    );
    println!(
        "all: counts summed over classes; AP the mean over the {} class(es) with ground truth",
        r.ap_classes
    );
}

fn print_detect_row(name: &str, m: &DetectMetrics) {
    let p = |v: f64| 100.0 * v;
    let ap = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:.2}", p(v)));
    println!(
        "{:<16} {:>7} {:>7} {:>7} {:>7} {:>7.2} {:>7.2} {:>7.2} {:>10} {:>10}",
        name,
        m.positives,
        m.tp,
        m.fp,
        m.fn_,
        p(m.recall),
        p(m.precision),
        p(m.f1),
        ap(m.ap_all_point),
        ap(m.ap_coco101)
    );
}

/// The options of `skyweave-eval localize`.
#[derive(Debug, Args)]
struct LocalizeArgs {
    /// Deployment config: drones, cameras, scene and `[localizer]`.
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// Simulated steps (frames per drone).
    #[arg(long, default_value_t = 150)]
    steps: u64,
    /// Seconds per step (default: 1 / fabric.rate_hz).
    #[arg(long)]
    dt: Option<f64>,
    /// Drones to use (default: all).
    #[arg(long, num_args = 1.., value_delimiter = ',')]
    drones: Vec<u32>,
    /// Smallest visible fraction of an actor whose truth box is used.
    #[arg(long, default_value_t = 0.95)]
    min_visible: f32,
    /// Histogram of the truth-box errors as a PNG.
    #[arg(long)]
    png: Option<PathBuf>,
    /// The same histogram as an SVG (for documents; may be given with `--png`).
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Histogram bars.
    #[arg(long, default_value_t = 40)]
    bins: usize,
    /// Histogram range, metres (default: the largest error).
    #[arg(long)]
    range: Option<f64>,
    /// Evaluate this records file (JSON lines of drone, seq, actors, truth boxes and
    /// targets, as a recorder writes them) instead of simulating.
    #[arg(long, value_name = "FILE")]
    records: Option<PathBuf>,
    /// Also write the simulated run's records to FILE.
    #[arg(long, value_name = "FILE", conflicts_with = "records")]
    write_records: Option<PathBuf>,
    /// Smallest IoU of a target's box with a truth box to match.
    #[arg(long, default_value_t = 0.5)]
    iou: f32,
    /// Also render every frame and run the config's `[detector]` (its model, mode,
    /// thresholds) over them as the service does; its boxes are localized and
    /// matched too, and `--png` then shows their errors.
    #[arg(long, conflicts_with = "records")]
    detector: bool,
    /// With `--detector`: track each drone's detections first (the per-drone tracker
    /// with this preset: sort, paper, byte) and localize the confirmed tracks' boxes.
    #[arg(long, requires = "detector", value_name = "PRESET")]
    track: Option<String>,
    /// With `--detector`: pass every frame through H.264 at this bitrate before the
    /// detector (x264enc zerolatency, a stream per drone at fabric.rate_hz, then
    /// avdec_h264), kbit/s.
    #[arg(long, requires = "detector", value_name = "KBPS", value_parser = clap::value_parser!(u32).range(10..=200_000))]
    h264_bitrate: Option<u32>,
}

fn run_localize(a: LocalizeArgs) -> anyhow::Result<()> {
    use skyweave_eval::detector_boxes::DetectorBoxes;
    use skyweave_eval::localize::{
        ErrorStats, FrameDetector, SimRunOptions, histogram_png, histogram_svg, read_records,
        run_sim_with,
    };
    type HistogramWriter = fn(&[f64], usize, f64, &Path) -> Result<(), PlotError>;
    if !(0.0..=1.0).contains(&a.iou) {
        bail!("--iou {} is outside [0, 1]", a.iou);
    }
    let show = |name: &str, e: &[f64]| match ErrorStats::of(e) {
        Some(s) => println!("{name:<12} {s}"),
        None => println!("{name:<12} no samples"),
    };
    let errors = if let Some(path) = &a.records {
        let f =
            std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let (records, bad) = read_records(std::io::BufReader::new(f))
            .with_context(|| format!("cannot read {}", path.display()))?;
        for b in &bad {
            eprintln!("skyweave-eval: {}: {b} (skipped)", path.display());
        }
        let (mut errors, mut unmatched, mut targets) = (Vec::new(), 0, 0);
        for r in records
            .iter()
            .filter(|r| a.drones.is_empty() || a.drones.contains(&r.drone))
        {
            let m = r.matches(a.iou);
            targets += r.targets.len();
            unmatched += m.unmatched;
            errors.extend(m.matched.iter().map(|m| m.error_m));
        }
        println!(
            "{}: {} records, {} targets, {} matched to an actor (IoU >= {}), {} unmatched, {} malformed lines",
            path.display(),
            records.len(),
            targets,
            errors.len(),
            a.iou,
            unmatched,
            bad.len()
        );
        show("targets", &errors);
        errors
    } else {
        let cfg = ipc_types::DeploymentConfig::load(&a.config)?;
        let dt_s = a.dt.unwrap_or(1.0 / cfg.fabric.rate_hz);
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            bail!("--dt {dt_s} must be a positive number of seconds");
        }
        let opts = SimRunOptions {
            steps: a.steps,
            dt_s,
            min_visible: a.min_visible,
            drones: a.drones.clone(),
            min_iou: a.iou,
            keep_records: a.write_records.is_some(),
            track_detections: match a.track.as_deref() {
                None => None,
                Some(name) => Some(
                    name.parse::<tracker::Preset>()
                        .map_err(|e| anyhow::anyhow!("--track: {e}"))?,
                ),
            },
        };
        let mut boxes = if a.detector {
            let d = cfg.section::<detector::DetectorConfig>()?;
            let b = DetectorBoxes::new(&cfg, &d).with_context(|| {
                format!(
                    "{}: [detector] model {} (run `cargo xtask setup` if ONNX Runtime is missing)",
                    a.config.display(),
                    d.model.display()
                )
            })?;
            Some(match a.h264_bitrate {
                Some(kbps) => {
                    println!(
                        "frames after H.264 at {kbps} kbit/s (x264enc zerolatency, avdec_h264)"
                    );
                    b.with_h264(kbps, cfg.fabric.rate_hz)?
                }
                None => b,
            })
        } else {
            None
        };
        let r = run_sim_with(
            &cfg,
            &cfg.section()?,
            &opts,
            boxes.as_mut().map(|b| b as &mut dyn FrameDetector),
        )?;
        println!(
            "{}: {} steps of {:.4} s, {} drone(s); truth boxes used {}, left out {} (occluded, \
             at the frame edge or under {} visible), refused {}, unmatched {}",
            a.config.display(),
            a.steps,
            dt_s,
            if opts.drones.is_empty() {
                cfg.drones.len()
            } else {
                opts.drones.len()
            },
            r.truth_box_errors.len(),
            r.skipped_boxes,
            a.min_visible,
            r.refused,
            r.unmatched
        );
        show("foot points", &r.foot_point_errors);
        show("truth boxes", &r.truth_box_errors);
        show("figure box", &r.figure_box_errors);
        show("residual", &r.residuals);
        if a.detector {
            println!(
                "detector: {} detections, {} matched to an actor (IoU >= {}), {} unmatched",
                r.detections,
                r.detector_errors.len(),
                a.iou,
                r.detector_unmatched
            );
            show("detector", &r.detector_errors);
            show("det (feet)", &r.detector_errors_feet_visible);
        }
        println!(
            "foot points: exact projected feet localized back (the geometry alone); truth boxes: \
             foot pixel ([localizer] foot_point) of each truth box; figure box: foot pixel of the box the figure's \
             shape projects to (the lean of a tall figure); residual: truth-box target to \
             figure-box target"
        );
        if let Some(p) = &a.write_records {
            let mut text = String::new();
            for rec in &r.records {
                text.push_str(&serde_json::to_string(rec)?);
                text.push('\n');
            }
            std::fs::write(p, text).with_context(|| format!("cannot write {}", p.display()))?;
            println!("records: {} ({} lines)", p.display(), r.records.len());
        }
        if a.detector {
            r.detector_errors
        } else {
            r.truth_box_errors
        }
    };
    let max = a
        .range
        .or_else(|| ErrorStats::of(&errors).map(|s| s.max * 1.0001))
        .filter(|m| *m > 0.0 && m.is_finite())
        .unwrap_or(1.2);
    let figures: [(&Option<PathBuf>, HistogramWriter); 2] =
        [(&a.png, histogram_png), (&a.svg, histogram_svg)];
    for (p, write) in figures {
        let Some(p) = p else { continue };
        write(&errors, a.bins, max, p).with_context(|| format!("cannot write {}", p.display()))?;
        println!(
            "histogram: {} ({} bars of {:.4} m from 0 to {max:.4} m)",
            p.display(),
            a.bins,
            max / a.bins as f64
        );
    }
    Ok(())
}
