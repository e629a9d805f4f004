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
//! `cargo xtask bench` runs a 60 s soak as its last step (into `target/bench-soak`): its
//! figures then come from the code and config being benchmarked, never from a soak of an
//! earlier commit lying in a folder.

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::Duration;

use anyhow::{Context, Result};

use crate::{Failed, command, exit_code, parse_duration, run_cmd, target_dir};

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
    let s = run(args.duration, args.window, &out)?;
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

/// Runs the soak on release binaries already built: records `duration` into `out`, prints
/// the report.
pub fn run(duration: Duration, window: Duration, out: &Path) -> Result<Soaked> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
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
        "xtask: soak of {CONFIG} for {} (SKYWEAVE_NAMESPACE={namespace}); fabric log in {}",
        humantime::format_duration(duration),
        log.display()
    );

    let log_file =
        std::fs::File::create(&log).with_context(|| format!("cannot create {}", log.display()))?;
    let mut up = command(bin.join("skyweave"));
    up.env("SKYWEAVE_NAMESPACE", &namespace)
        .args(["up", CONFIG, "--for"])
        // Ended by SIGTERM once the recording is done; this is only the backstop.
        .arg(format!("{}s", (duration + STARTUP * 2).as_secs()))
        .arg("--summary")
        .arg(&summary)
        .stdout(log_file.try_clone()?)
        .stderr(log_file);
    let mut up = up.spawn().context("cannot start `skyweave up`")?;

    let mut rec = command(bin.join("skyweave-eval"));
    rec.env("SKYWEAVE_NAMESPACE", &namespace)
        .args(["soak", "record", "--config", CONFIG, "--for"])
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
    let recorded = recorded?;
    if !recorded.success() {
        return Err(Failed {
            what: format!(
                "`skyweave-eval soak record` (the fabric's log: {})",
                log.display()
            ),
            code: exit_code(recorded).max(1),
        }
        .into());
    }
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
        Some(0) => true,
        Some(3) => false,
        _ => {
            return Err(Failed {
                what: "`skyweave-eval soak report`".into(),
                code: exit_code(status).max(1),
            }
            .into());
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
