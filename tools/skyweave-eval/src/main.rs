//! `skyweave-eval`: metrics. `skyweave-eval mot GT HYP [--iou 0.5]` prints CLEAR-MOT and
//! identity metrics per sequence and overall.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use skyweave_eval::mot::{MotCounts, evaluate};
use tracker::mot::MotFile;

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
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Mot { gt, hyp, iou } => run_mot(&gt, &hyp, iou),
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
