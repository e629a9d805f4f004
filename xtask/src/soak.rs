//! `cargo xtask soak [--for 10m] [--out DIR]`: the default deployment (four simulated drones
//! at 30 Hz, CPU inference) under `skyweave up` for a long time, recorded and checked.
//!
//! Steps: a release build; `skyweave up configs/default.toml` in a fabric of its own
//! (`SKYWEAVE_NAMESPACE=soak{pid}`, so no other fabric on the machine is measured or
//! disturbed), its log in `DIR/up.log`; `skyweave-eval soak record` on the same fabric for
//! the given time from the first global track (`DIR/series.json`); the fabric stopped;
//! `skyweave-eval soak report` prints the figures and which targets hold, draws
//! `DIR/soak.png` and writes `DIR/report.json`.
//!
//! `--deepsort` soaks the paper's whole pipeline (the demo's deployment: the embedder on,
//! every tracker on `--preset deepsort`). `--replay DUR` measures the ground station
//! without the simulator's rendering on its cores: it first records DUR of the four
//! simulated cameras' frames (`skyweave-ingest` and `skyweave record --frames all` in a
//! fabric of their own, into `DIR/frames.mcap`), then runs the deployment with
//! `skyweave replay --live --loops 0` of that file in ingest's place (the frames restamped
//! as they are sent, looped for the whole soak).
//!
//! `cargo xtask bench` runs a 60 s soak as its last step (into `target/bench-soak`): its
//! figures then come from the code and config being benchmarked, never from a soak of an
//! earlier commit lying in a folder.

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::Duration;

use anyhow::{Context, Result};

use crate::{Failed, command, parse_duration, run_cmd, succeeded, target_dir};

/// The deployment the soak runs.
const CONFIG: &str = "configs/default.toml";

/// How long `skyweave up` may take to bring every service up before the recording starts
/// (the detector loads its model); the recorder gives up after the same time.
const STARTUP: Duration = Duration::from_secs(120);

/// `cargo xtask soak`'s arguments.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// How long to record, from the first global track: 10m, 2m, 90s.
    #[arg(long = "for", value_name = "DUR", default_value = "10m", value_parser = parse_duration)]
    pub duration: Duration,
    /// Where the series, report, figure and fabric log go (default: target/soak).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Length of one reporting window.
    #[arg(long, value_name = "DUR", default_value = "10s", value_parser = parse_duration)]
    pub window: Duration,
    #[command(flatten)]
    pub plan: Plan,
}

/// What the soak runs: which deployment and pipeline, and where its frames come from.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Plan {
    /// The deployment (default configs/default.toml): a variant to measure beside it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The paper's whole pipeline: the embedder on and the trackers on Deep SORT.
    #[arg(long)]
    pub deepsort: bool,
    /// Frames replayed from a recording of the simulator of this length (20s), not rendered
    /// during the soak.
    #[arg(long, value_name = "DUR", value_parser = parse_duration)]
    pub replay: Option<Duration>,
}

/// What a soak came to.
pub struct Soaked {
    pub all_hold: bool,
    pub report: PathBuf,
}

/// `cargo xtask soak`: setup, release build, the soak; fails (exit 1) when a target does
/// not hold.
pub fn soak(args: &SoakArgs) -> Result<()> {
    crate::setup::setup()?;
    build_release()?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| target_dir().join("soak"));
    let s = run(args.duration, args.window, &args.plan, &out)?;
    if !s.all_hold {
        return Err(Failed {
            what: format!("soak (a target does not hold; see {})", s.report.display()),
            code: 1,
        }
        .into());
    }
    Ok(())
}

/// The release binaries the soak runs.
pub fn build_release() -> Result<()> {
    let mut c = crate::cargo();
    c.args(["build", "--release", "--workspace", "--bins"]);
    run_cmd(c)
}

/// Stops `child` with SIGTERM (what `skyweave up` ends cleanly on) and waits for it.
fn terminate(child: &mut Child) {
    if let Ok(None) = child.try_wait() {
        let _ = command("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
    }
    let _ = child.wait();
}

fn remove_if_there(p: &Path) -> Result<()> {
    match std::fs::remove_file(p) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("cannot remove {}", p.display())),
    }
}

/// The soak's deployment, `DIR/soak.toml`: `configs/default.toml` as the plan changes it
/// (the plain default is used as it is, so its paths in messages stay the same).
fn soak_config(plan: &Plan, frames: Option<&Path>, out: &Path) -> Result<PathBuf> {
    let base = plan.base();
    if !plan.deepsort && frames.is_none() {
        return Ok(base);
    }
    let mut doc = crate::read_config(&base)?;
    if plan.deepsort {
        crate::paper_pipeline(&mut doc);
    }
    if let Some(frames) = frames {
        replay_for_ingest(&mut doc, frames)?;
    }
    let path = out.join("soak.toml");
    let text = format!(
        "# Written by `cargo xtask soak` ({plan:?}): {} changed as it says.\n{}",
        base.display(),
        toml::to_string(&doc).context("soak config")?
    );
    std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

impl Plan {
    /// The deployment the soak starts from.
    fn base(&self) -> PathBuf {
        self.config.clone().unwrap_or_else(|| PathBuf::from(CONFIG))
    }
}

/// Puts `skyweave replay --live --loops 0 FRAMES` in the ingest service's place.
fn replay_for_ingest(doc: &mut toml::Table, frames: &Path) -> Result<()> {
    let services = doc
        .get_mut("service")
        .and_then(toml::Value::as_array_mut)
        .context("the soak's config has no [[service]]")?;
    let ingest = services
        .iter_mut()
        .filter_map(toml::Value::as_table_mut)
        .find(|s| s.get("program").and_then(toml::Value::as_str) == Some("skyweave-ingest"))
        .context("the soak's config has no skyweave-ingest service")?;
    let args: Vec<toml::Value> = [
        "replay",
        &frames.display().to_string(),
        "--config",
        "{config}",
        "--live",
        "--loops",
        "0",
        "--topics",
        "drone/*/frame",
        "--name",
        "replay",
    ]
    .into_iter()
    .map(|a| toml::Value::String(a.to_string()))
    .collect();
    ingest.insert("name".into(), toml::Value::String("replay".into()));
    ingest.insert("program".into(), toml::Value::String("skyweave".into()));
    ingest.insert("args".into(), toml::Value::Array(args));
    Ok(())
}

/// Records `length` of the simulated cameras' frames into `file`: `skyweave-ingest` and
/// `skyweave record --frames all` in a fabric of their own.
fn record_frames(config: &Path, length: Duration, file: &Path, log: &Path) -> Result<()> {
    let bin = target_dir().join("release");
    let namespace = format!("soakframes{}", std::process::id());
    eprintln!(
        "xtask: recording {} of the simulator's frames into {}",
        humantime::format_duration(length),
        file.display()
    );
    let log_file =
        std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    let mut rec = command(bin.join("skyweave"));
    rec.env("SKYWEAVE_NAMESPACE", &namespace)
        .args(["record", "--frames", "all", "--topics", "drone/*/frame"])
        .arg("--config")
        .arg(config)
        .arg("--for")
        .arg(format!("{}ms", length.as_millis()))
        .arg("--out")
        .arg(file)
        .stdout(log_file.try_clone()?)
        .stderr(log_file.try_clone()?)
        .stdin(Stdio::null());
    let mut rec = rec.spawn().context("cannot start `skyweave record`")?;
    let mut ingest = command(bin.join("skyweave-ingest"));
    ingest
        .env("SKYWEAVE_NAMESPACE", &namespace)
        .arg("--config")
        .arg(config)
        .stdout(log_file.try_clone()?)
        .stderr(log_file)
        .stdin(Stdio::null());
    let mut ingest = ingest.spawn().context("cannot start `skyweave-ingest`")?;
    let recorded = rec.wait();
    terminate(&mut ingest);
    let recorded = recorded.context("waiting for `skyweave record`")?;
    let what = format!(
        "`skyweave record` of the frames (its log: {})",
        log.display()
    );
    succeeded(what, recorded)
}

/// Runs the soak on release binaries already built: records `duration` into `out`, prints
/// the report.
pub fn run(duration: Duration, window: Duration, plan: &Plan, out: &Path) -> Result<Soaked> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let frames = match plan.replay {
        Some(length) => {
            let file = out.join("frames.mcap");
            record_frames(&plan.base(), length, &file, &out.join("frames.log"))?;
            Some(
                std::fs::canonicalize(&file)
                    .with_context(|| format!("cannot find {}", file.display()))?,
            )
        }
        None => None,
    };
    let config = soak_config(plan, frames.as_deref(), out)?;
    let (series, report, png, summary, log) = (
        out.join("series.json"),
        out.join("report.json"),
        out.join("soak.png"),
        out.join("summary.json"),
        out.join("up.log"),
    );
    // Never report an earlier soak's files as this one's.
    for p in [&series, &report, &png, &summary] {
        remove_if_there(p)?;
    }
    let bin = target_dir().join("release");
    let namespace = format!("soak{}", std::process::id());
    eprintln!(
        "xtask: soak of {} for {} (SKYWEAVE_NAMESPACE={namespace}); fabric log in {}",
        config.display(),
        humantime::format_duration(duration),
        log.display()
    );

    let log_file =
        std::fs::File::create(&log).with_context(|| format!("cannot create {}", log.display()))?;
    let mut up = command(bin.join("skyweave"));
    up.env("SKYWEAVE_NAMESPACE", &namespace)
        .arg("up")
        .arg(&config)
        .arg("--for")
        // Ended by SIGTERM once the recording is done; this is only the backstop.
        .arg(format!("{}s", (duration + STARTUP * 2).as_secs()))
        .arg("--summary")
        .arg(&summary)
        .stdout(log_file.try_clone()?)
        .stderr(log_file);
    let mut up = up.spawn().context("cannot start `skyweave up`")?;

    let mut rec = command(bin.join("skyweave-eval"));
    rec.env("SKYWEAVE_NAMESPACE", &namespace)
        .args(["soak", "record", "--config"])
        .arg(&config)
        .arg("--for")
        .arg(duration.as_secs_f64().to_string())
        .arg("--window")
        .arg(window.as_secs_f64().to_string())
        .arg("--startup-timeout")
        .arg(STARTUP.as_secs().to_string())
        .arg("--out")
        .arg(&series)
        .stdin(Stdio::null());
    let recorded = rec
        .status()
        .context("cannot start `skyweave-eval soak record`");
    terminate(&mut up);
    let what = format!(
        "`skyweave-eval soak record` (the fabric's log: {})",
        log.display()
    );
    succeeded(what, recorded?)?;
    if let Ok(text) = std::fs::read_to_string(&summary) {
        print_restarts(&text);
    }

    let mut rep = command(bin.join("skyweave-eval"));
    rep.args(["soak", "report"])
        .arg(&series)
        .arg("--png")
        .arg(&png)
        .arg("--json")
        .arg(&report);
    let status = rep
        .status()
        .context("cannot start `skyweave-eval soak report`")?;
    // 3: the report was made and a target does not hold.
    let all_hold = match status.code() {
        Some(3) => false,
        _ => {
            succeeded("`skyweave-eval soak report`".into(), status)?;
            true
        }
    };
    println!("series: {}\nreport: {}", series.display(), report.display());
    Ok(Soaked { all_hold, report })
}

/// Names the services `skyweave up` restarted during the soak (none, in a good one).
fn print_restarts(summary: &str) {
    let Ok(v) = serde_json::from_str::<serde_json::Value>(summary) else {
        return;
    };
    let restarted: Vec<String> = v["services"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|s| s["restarts"].as_u64().is_some_and(|r| r > 0))
        .map(|s| format!("{} ({})", s["name"].as_str().unwrap_or("?"), s["restarts"]))
        .collect();
    if restarted.is_empty() {
        println!("skyweave up: no service restarted");
    } else {
        println!("skyweave up: restarted {}", restarted.join(", "));
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use crate::{Cli, Task};

    fn soak(args: &[&str]) -> Result<super::SoakArgs, clap::Error> {
        let argv = ["xtask", "soak"].into_iter().chain(args.iter().copied());
        match Cli::try_parse_from(argv)?.command {
            Task::Soak(a) => Ok(a),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn soak_duration_window_and_folder() {
        let a = soak(&[]).unwrap();
        assert_eq!(a.duration.as_secs(), 600);
        assert_eq!(a.window.as_secs(), 10);
        assert!(a.out.is_none());
        let a = soak(&["--for", "2m", "--out", "/tmp/s", "--window", "5s"]).unwrap();
        assert_eq!(a.duration.as_secs(), 120);
        assert_eq!(a.window.as_secs(), 5);
        assert_eq!(a.out.as_deref(), Some(std::path::Path::new("/tmp/s")));
        assert!(soak(&["--for", "soon"]).is_err());
    }
}
