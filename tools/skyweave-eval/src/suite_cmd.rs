//! `skyweave-eval suite`: a scenario suite through the whole chain, true boxes against the
//! detector's (see [`skyweave_eval::suite`] and [`skyweave_eval::suite_run`]).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use global_tracker::GlobalConfig;
use skyweave_eval::suite::SuiteFile;
use skyweave_eval::suite_run::{self, SuiteFigure, SuiteOptions, SuiteReport};

#[derive(Debug, clap::Args)]
pub struct SuiteArgs {
    /// The suite file (`configs/suites/dev.toml`).
    suite: PathBuf,
    /// Where `suite.json` and `suite.png` go (default `target/suite/<name>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Where each scene's detector boxes are kept and read back.
    #[arg(long, default_value = "target/suite-cache")]
    cache: PathBuf,
    /// Run the detector on every scene even when its boxes are kept.
    #[arg(long)]
    no_cache: bool,
    /// Fewer steps per scene than the suite file's.
    #[arg(long)]
    steps: Option<u64>,
    /// Only these scenes (indices, as `0,3,7`).
    #[arg(long, value_delimiter = ',')]
    scenes: Vec<usize>,
    /// Also run, on the same inputs, the config with each `[global]` option beyond the
    /// paper turned the other way, and the paper's method
    /// ([`skyweave_eval::suite_run::option_variants`]).
    #[arg(long)]
    compare: bool,
    /// The per-drone tracker preset instead of the suite file's (sort, paper, byte,
    /// deepsort).
    #[arg(long)]
    tracker: Option<tracker::Preset>,
    /// The detector's operating threshold instead of the base config's (the kept boxes
    /// serve any threshold from 0.1 up).
    #[arg(long)]
    conf: Option<f32>,
    /// The deployment file whose `[detector]`, `[embedder]`, `[localizer]` and `[global]`
    /// the scenes take, instead of the suite file's `base` (a candidate config on the same
    /// scenes).
    #[arg(long)]
    base: Option<PathBuf>,
    /// Write each scene's deployment file (`<scene>.toml`, what `skyweave-eval global
    /// --scenario` and the demo run) into this folder and stop.
    #[arg(long)]
    write_configs: Option<PathBuf>,
}

pub fn run(a: &SuiteArgs) -> anyhow::Result<()> {
    let suite = SuiteFile::load(&a.suite)?;
    let base_path = a.base.clone().unwrap_or_else(|| suite.base_path());
    let base = suite_run::read_base(&base_path).with_context(|| match &a.base {
        Some(b) => format!("--base {}", b.display()),
        None => format!("{}: suite.base", a.suite.display()),
    })?;
    let base_cfg = ipc_types::DeploymentConfig::load(&base_path)?;
    let global: GlobalConfig = base_cfg.section()?;
    let op = match a.conf {
        Some(c) if !(suite_run::AP_FLOOR..=1.0).contains(&c) => anyhow::bail!(
            "--conf {c}: the operating threshold is from {} to 1",
            suite_run::AP_FLOOR
        ),
        Some(c) => c,
        None => {
            base_cfg
                .section::<detector::DetectorConfig>()?
                .conf_threshold
        }
    };
    let mut variants = vec![("config".to_string(), global)];
    if a.compare {
        variants.extend(suite_run::option_variants(global));
    }
    let opts = SuiteOptions {
        cache_dir: (!a.no_cache).then(|| a.cache.join(&suite.suite.name)),
        variants,
        steps: a.steps,
        tracker: a.tracker,
        conf_threshold: Some(op),
    };
    let scenes = suite.scenes();
    if let Some(&bad) = a.scenes.iter().find(|&&k| k >= scenes.len()) {
        anyhow::bail!(
            "--scenes {bad}: the suite has {} scenes (0 to {})",
            scenes.len(),
            scenes.len() - 1
        );
    }
    if let Some(dir) = &a.write_configs {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        for (k, scene) in scenes.iter().enumerate() {
            if !a.scenes.is_empty() && !a.scenes.contains(&k) {
                continue;
            }
            let file = dir.join(format!("{}.toml", scene.name));
            std::fs::write(&file, scene.config_text(suite.suite.rate_hz, &base))
                .with_context(|| format!("cannot write {}", file.display()))?;
            println!("{}", file.display());
        }
        return Ok(());
    }
    let steps = a.steps.unwrap_or(suite.suite.steps);
    eprintln!(
        "suite {} ({}): {} scenes of {steps} steps at {} Hz, per-drone {}, base {}",
        suite.suite.name,
        a.suite.display(),
        scenes.len(),
        suite.suite.rate_hz,
        opts.tracker(&suite).name(),
        base_path.display()
    );
    let started = Instant::now();
    let mut results = Vec::new();
    for (k, scene) in scenes.iter().enumerate() {
        if !a.scenes.is_empty() && !a.scenes.contains(&k) {
            continue;
        }
        let t = Instant::now();
        let r = suite_run::run_scene(&suite, &base, scene, &opts)?;
        eprintln!(
            "{}: {:.1} s ({}), count right {:.1} % true boxes, {:.1} % detector",
            scene.name,
            t.elapsed().as_secs_f64(),
            if r.detector_ran {
                "detector ran"
            } else {
                "boxes read back"
            },
            100.0 * r.figures.truth.count_share,
            100.0 * r.figures.detector.count_share,
        );
        results.push(r);
    }
    let names: Vec<String> = opts.variants.iter().map(|v| v.0.clone()).collect();
    let report = SuiteReport::new(&suite, steps, op, opts.tracker(&suite), &names, results);
    print!("{}", report.table());
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("target/suite").join(&suite.suite.name));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let json = out.join("suite.json");
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(&json, text + "\n")
        .with_context(|| format!("cannot write {}", json.display()))?;
    let png = out.join("suite.png");
    skyweave_eval::plot::write_png(&SuiteFigure { report: &report }, &png)
        .with_context(|| format!("cannot write {}", png.display()))?;
    println!(
        "written: {}, {} ({:.0} s in all)",
        json.display(),
        png.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
