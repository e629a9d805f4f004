//! `cargo xtask setup | test | bench | demo | soak | docs | figures` — the project's build
//! tasks.
//!
//! Every child process started from here gets `ORT_DYLIB_PATH` (see [`ort_dylib_path`]).

mod docs;
mod figures;
mod setup;
mod soak;

use std::ffi::OsStr;
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

/// Bench harnesses that are binaries rather than criterion benches: (binary, package dir).
/// Each runs with `cargo run --release` after `cargo bench`.
const BENCH_BINARIES: &[(&str, &str)] = &[("skyweave-bench-hop", "tools/bench-hop")];

/// The cargo profile the demo builds with: release without debug info (Cargo.toml), into
/// `target/demo-build/`.
const DEMO_PROFILE: &str = "demo-build";

/// How long `cargo xtask demo` runs the fabric unless `--for` says otherwise.
const DEMO_DURATION: &str = "30s";

const ENVIRONMENT: &str = "\
Environment:
  ORT_DYLIB_PATH  ONNX Runtime library to use; default: the bundled copy that setup installs
                  in target/onnxruntime/lib/";

#[derive(Debug, Parser)]
#[command(
    name = "xtask",
    bin_name = "cargo xtask",
    about = "The project's build tasks: setup | test | bench | demo | soak | docs | figures",
    after_help = ENVIRONMENT
)]
struct Cli {
    #[command(subcommand)]
    command: Task,
}

#[derive(Debug, Subcommand)]
enum Task {
    /// Install what is missing (ONNX Runtime, Debian packages); quiet when done.
    Setup,
    /// Setup, fmt check, build, all tests, clippy, deploy checks (ARGS go to the test
    /// runner, e.g. a test-name filter).
    Test {
        /// Arguments for the test runner, e.g. a test-name filter (options after `--`).
        #[arg(value_name = "ARGS")]
        runner_args: Vec<String>,
    },
    /// Setup, criterion benches (ARGS go to criterion, e.g. a filter), then the bench
    /// binaries.
    Bench {
        /// Arguments for criterion, e.g. a filter (options after `--`); a filter also selects
        /// the bench binaries by name.
        #[arg(value_name = "ARGS")]
        criterion_args: Vec<String>,
    },
    /// Set up what the demo runs, build its binaries (release), run the four-drone
    /// simulated deployment under `skyweave up` for DUR (default 30s), print what it did.
    Demo {
        /// How long the fabric runs: 30s, 2m, 1m30s, 500ms, or a number of seconds.
        #[arg(long = "for", value_name = "DUR", default_value = DEMO_DURATION,
              value_parser = parse_duration)]
        duration: Duration,
    },
    /// Setup, release build, the default deployment under `skyweave up` for DUR (default
    /// 10m), recorded: rates, drops, latency, memory, shared memory; prints which targets
    /// hold (exit 1 when one does not) and draws DIR/soak.png.
    Soak(soak::SoakArgs),
    /// Write the generated reference pages (configuration, topics), check every internal
    /// link, build the book into target/book/ (mdBook).
    Docs {
        /// Compare the generated pages with the committed ones instead of writing them
        /// (fails when they differ: CI).
        #[arg(long)]
        check: bool,
    },
    /// Run the commands that make the book's figures again (docs/figures/*.toml), each
    /// one's output in target/figures/ID.log.
    Figures {
        /// Only these figures (ids from --list).
        #[arg(value_name = "ID")]
        ids: Vec<String>,
        /// List the figures and their commands, run nothing.
        #[arg(long)]
        list: bool,
    },
}

/// A duration as humantime reads it (`30s`, `2m`, `1m 30s`), or a plain number of seconds
/// as `skyweave up --for` also takes it.
fn parse_duration(s: &str) -> Result<Duration, String> {
    match humantime::parse_duration(s) {
        Ok(d) => Ok(d),
        Err(e) => s
            .trim()
            .parse::<f64>()
            .ok()
            .and_then(|secs| Duration::try_from_secs_f64(secs).ok())
            .ok_or_else(|| format!("{e} (e.g. 30s, 2m, 1m30s, 500ms)")),
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // Help goes to stdout with success; a usage error to stderr with status 1.
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::FAILURE
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(f) = e.downcast_ref::<Failed>() {
                eprintln!("xtask: {f}");
                return ExitCode::from(f.code);
            }
            eprintln!("xtask: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(task: Task) -> Result<()> {
    match task {
        Task::Setup => setup::setup(),
        Task::Test { runner_args } => test(&runner_args),
        Task::Bench { criterion_args } => bench(&criterion_args),
        Task::Demo { duration } => demo(duration),
        Task::Soak(a) => soak::soak(&a),
        Task::Docs { check } => docs::docs(check),
        Task::Figures { ids, list } => figures::figures(&ids, list),
    }
}

// ---------------------------------------------------------------------------------------
// Paths and the environment of children

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives in the workspace root")
        .to_path_buf()
}

/// Cargo's target directory (`CARGO_TARGET_DIR` if set, else `<root>/target`).
pub fn target_dir() -> PathBuf {
    match std::env::var_os("CARGO_TARGET_DIR").filter(|v| !v.is_empty()) {
        Some(d) => root().join(d),
        None => root().join("target"),
    }
}

/// The ONNX Runtime library children load (ort `load-dynamic`): the user's
/// `ORT_DYLIB_PATH` if set, else the bundled copy that `setup` installs.
pub fn ort_dylib_path() -> PathBuf {
    match std::env::var_os("ORT_DYLIB_PATH").filter(|v| !v.is_empty()) {
        Some(p) => PathBuf::from(p),
        None => setup::bundled_ort_link(),
    }
}

/// A command run in the workspace root with `ORT_DYLIB_PATH` exported.
pub(crate) fn command(program: impl AsRef<OsStr>) -> Command {
    let mut c = Command::new(program);
    c.current_dir(root())
        .env("ORT_DYLIB_PATH", ort_dylib_path());
    c
}

fn cargo() -> Command {
    command(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
}

/// A child that exited unsuccessfully; `main` exits with `code`.
#[derive(Debug)]
struct Failed {
    what: String,
    code: u8,
}

impl fmt::Display for Failed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} failed (exit status {})", self.what, self.code)
    }
}

impl std::error::Error for Failed {}

/// Exit code of a finished child, shell style (128 + signal when killed).
fn exit_code(status: ExitStatus) -> u8 {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => u8::try_from(c).unwrap_or(1),
        (None, Some(s)) => u8::try_from(128 + s).unwrap_or(1),
        _ => 1,
    }
}

pub(crate) fn describe(c: &Command) -> String {
    let prog = Path::new(c.get_program())
        .file_name()
        .unwrap_or(c.get_program())
        .to_string_lossy()
        .into_owned();
    let args: Vec<_> = c.get_args().map(|a| a.to_string_lossy()).collect();
    format!("`{prog} {}`", args.join(" "))
}

/// Runs `c` with inherited stdio; an unsuccessful exit becomes [`Failed`].
pub(crate) fn run_cmd(mut c: Command) -> Result<()> {
    let what = describe(&c);
    eprintln!("xtask: {what}");
    let status = c.status().with_context(|| format!("cannot start {what}"))?;
    succeeded(what, status)
}

/// `Ok` when `status` is a success, else a [`Failed`] naming `what` with its exit code (at
/// least 1).
pub(crate) fn succeeded(what: String, status: ExitStatus) -> Result<()> {
    if status.success() {
        return Ok(());
    }
    Err(Failed {
        what,
        code: exit_code(status).max(1),
    }
    .into())
}

// ---------------------------------------------------------------------------------------
// test

#[derive(Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Pass,
    Fail,
    /// Could not be checked here; reported, never counted as a pass.
    Skip,
    NotRun,
}

struct Step {
    name: &'static str,
    outcome: Outcome,
    took: Duration,
    note: String,
}

/// Exit status a check script uses for "could not check here" (automake's convention).
const EXIT_SKIP: i32 = 77;

fn step(name: &'static str, c: Command) -> Step {
    let what = describe(&c);
    eprintln!("\nxtask: ---- {name}: {what}");
    let t = Instant::now();
    let mut c = c;
    let (outcome, note) = match c.status() {
        Ok(s) if s.success() => (Outcome::Pass, String::new()),
        Ok(s) if s.code() == Some(EXIT_SKIP) => (Outcome::Skip, "tool not available here".into()),
        Ok(s) => (Outcome::Fail, format!("exit status {}", exit_code(s))),
        Err(e) => (Outcome::Fail, format!("cannot start: {e}")),
    };
    Step {
        name,
        outcome,
        took: t.elapsed(),
        note,
    }
}

/// A step run in this process: `f`'s error is the step's failure.
fn step_fn(name: &'static str, f: impl FnOnce() -> Result<()>) -> Step {
    eprintln!("\nxtask: ---- {name}");
    let t = Instant::now();
    let (outcome, note) = match f() {
        Ok(()) => (Outcome::Pass, String::new()),
        Err(e) => {
            eprintln!("xtask: {name}: {e:#}");
            (Outcome::Fail, format!("{e:#}"))
        }
    };
    Step {
        name,
        outcome,
        took: t.elapsed(),
        note,
    }
}

fn not_run(name: &'static str, why: &str) -> Step {
    Step {
        name,
        outcome: Outcome::NotRun,
        took: Duration::ZERO,
        note: why.into(),
    }
}

fn have_nextest() -> bool {
    cargo()
        .args(["nextest", "--version"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// What a clean `cargo xtask test` writes under the target directory, with margin (a clean
/// clone measured 2.6 GB on 2026-12-15).
const TEST_NEEDS_BYTES: u64 = 4_000_000_000;

/// Bytes free to this user on the filesystem holding `dir`, from `df` (no statvfs binding
/// needed for one number); `None` where `df` is missing or says something unexpected.
fn free_bytes(dir: &Path) -> Option<u64> {
    let out = Command::new("df").arg("-Pk").arg(dir).output().ok()?;
    let text = String::from_utf8(out.stdout).ok()?;
    parse_df_available_kib(&text).map(|kib| kib * 1024)
}

/// The "Available" column (KiB) of `df -Pk`'s one data line.
fn parse_df_available_kib(df_output: &str) -> Option<u64> {
    let line = df_output.lines().nth(1)?;
    line.split_whitespace().nth(3)?.parse().ok()
}

/// A full disk fails the build with errors that do not say so at the top; say it first.
fn warn_if_disk_is_short(dir: &Path) {
    if let Some(free) = free_bytes(dir)
        && free < TEST_NEEDS_BYTES
    {
        eprintln!(
            "xtask: warning: only {:.1} GB free on the filesystem of {}; a clean build and test \
             run writes about {:.0} GB there (free some space, or set CARGO_TARGET_DIR)",
            free as f64 / 1e9,
            dir.display(),
            TEST_NEEDS_BYTES as f64 / 1e9
        );
    }
}

fn test(runner_args: &[String]) -> Result<()> {
    let t0 = Instant::now();
    setup::setup()?;
    warn_if_disk_is_short(&target_dir());
    let mut steps = Vec::new();

    let mut c = cargo();
    c.args(["fmt", "--all", "--", "--check"]);
    steps.push(step("fmt", c));

    let mut c = cargo();
    c.args(["build", "--workspace", "--all-targets"]);
    let build = step("build", c);
    let built = build.outcome == Outcome::Pass;
    steps.push(build);

    if built {
        if have_nextest() {
            let mut c = cargo();
            c.args([
                "nextest",
                "run",
                "--workspace",
                "--no-fail-fast",
                "--no-tests=warn",
            ])
            .args(runner_args);
            steps.push(step("tests (nextest)", c));
            // nextest does not run doctests; a run narrowed by runner arguments skips them.
            if runner_args.is_empty() {
                let mut c = cargo();
                c.args(["test", "--workspace", "--doc", "--no-fail-fast"]);
                steps.push(step("doctests", c));
            }
        } else {
            let mut c = cargo();
            c.args(["test", "--workspace", "--no-fail-fast"]);
            if !runner_args.is_empty() {
                c.arg("--").args(runner_args);
            }
            steps.push(step("tests (cargo test)", c));
        }
    } else {
        steps.push(not_run("tests", "build failed"));
    }

    let mut c = cargo();
    c.args([
        "clippy",
        "--workspace",
        "--all-targets",
        "--",
        "-D",
        "warnings",
    ]);
    steps.push(step("clippy", c));

    // The book: the generated reference pages equal the committed ones, no broken internal
    // link, and mdBook builds it. In this process: the build above may have replaced this
    // very binary on disk.
    steps.push(step_fn("docs: reference pages, links, book", || {
        docs::docs(true)
    }));

    let mut c = command("bash");
    c.args(["deploy/test.sh", "install"]);
    steps.push(step("deploy: install.sh", c));
    let mut c = command("bash");
    c.args(["deploy/test.sh", "verify"]);
    steps.push(step("deploy: systemd-analyze verify", c));
    // The fabric under a real systemd in private namespaces, on the debug build above.
    if built {
        let mut c = command("bash");
        c.arg("deploy/systemd-test.sh");
        steps.push(step("deploy: fabric under systemd", c));
    } else {
        steps.push(not_run("deploy: fabric under systemd", "build failed"));
    }

    eprintln!("\nxtask test summary ({:.0?} in all):", t0.elapsed());
    for s in &steps {
        let tag = match s.outcome {
            Outcome::Pass => "PASS",
            Outcome::Fail => "FAIL",
            Outcome::Skip => "SKIP",
            Outcome::NotRun => "----",
        };
        let note = if s.note.is_empty() {
            String::new()
        } else {
            format!("  ({})", s.note)
        };
        eprintln!(
            "  {tag}  {:<32} {:>7.1}s{note}",
            s.name,
            s.took.as_secs_f64()
        );
    }
    let count = |o| steps.iter().filter(|s| s.outcome == o).count();
    let (fail, skip, not_run) = (
        count(Outcome::Fail),
        count(Outcome::Skip),
        count(Outcome::NotRun),
    );
    eprintln!(
        "  {} passed, {fail} failed, {skip} skipped (not checked), {not_run} not run",
        count(Outcome::Pass)
    );
    if fail > 0 || not_run > 0 {
        return Err(Failed {
            what: "test".into(),
            code: 1,
        }
        .into());
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// bench

fn bench(args: &[String]) -> Result<()> {
    setup::setup()?;
    // `--bench '*'`: only bench targets, so criterion flags never reach a libtest harness.
    let mut c = cargo();
    c.args(["bench", "--workspace", "--bench", "*"]);
    if !args.is_empty() {
        c.arg("--").args(args);
    }
    run_cmd(c)?;
    // A filter also selects bench binaries by name; other arguments are criterion's.
    let filters: Vec<&String> = args.iter().filter(|a| !a.starts_with('-')).collect();
    for (bin, dir) in BENCH_BINARIES {
        if !filters.is_empty() && !filters.iter().any(|f| bin.contains(f.as_str())) {
            continue;
        }
        let mut c = cargo();
        c.args(["run", "--release", "--manifest-path"])
            .arg(root().join(dir).join("Cargo.toml"))
            .args(["--bin", bin]);
        run_cmd(c)?;
    }
    // A short soak: the fabric's own figures, from this code (see soak.rs); a target it
    // misses is reported, not a failed bench.
    if filters.is_empty() || filters.iter().any(|f| "soak".contains(f.as_str())) {
        soak::build_release()?;
        soak::run(
            Duration::from_secs(60),
            Duration::from_secs(10),
            &soak::Plan::default(),
            &target_dir().join("bench-soak"),
        )?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// demo

/// Prints what the fabric did, from the health counters `skyweave up` collected.
fn print_demo_summary(text: &str) -> Result<()> {
    let v: serde_json::Value = serde_json::from_str(text).context("summary is not JSON")?;
    let services = v["services"].as_array().cloned().unwrap_or_default();
    let counters = |name: &str| {
        services
            .iter()
            .find(|s| s["name"] == name)
            .map(|s| s["counters"].clone())
            .unwrap_or(serde_json::Value::Null)
    };
    println!(
        "\n== skyweave demo: {:.0} s of the four-drone simulation ==",
        v["ran_s"].as_f64().unwrap_or(0.0)
    );
    for s in &services {
        println!(
            "  {:<10} starts {}  restarts {}  last exit {}",
            s["name"].as_str().unwrap_or("?"),
            s["starts"],
            s["restarts"],
            s["last_exit"].as_str().unwrap_or("-")
        );
    }
    let ingest = counters("ingest");
    println!(
        "ingest: {} steps, {} frames sent, last four-drone render {} us; {} guidance commands \
         applied, the last {:.1} ms after its frame's capture (the whole loop)",
        ingest["steps"],
        ingest["frames_sent"],
        ingest["render_us"],
        ingest["commands_applied"],
        ingest["command_latency_us"].as_u64().unwrap_or(0) as f64 / 1000.0
    );
    let probe = counters("probe");
    let det = counters("detector");
    println!(
        "detector: {} frames in, {} full and {} partial batches, {} stale frames dropped, last inference {} us",
        det["frames_in"],
        det["batches_full"],
        det["batches_partial"],
        det["frames_stale"],
        det["infer_us"]
    );
    // [embedder] enabled: the re-id embeddings of every detection (issue 16), on the
    // embedder's thread in the detector's process, for the trackers' deepsort preset.
    if !det["embed_us"].is_null() {
        let n = |k: &str| det[k].as_u64().unwrap_or(0);
        let (done, left) = (n("embed_steps"), n("embed_steps_left_out"));
        println!(
            "embedder: {done} of {} steps embedded ({left} left out whole: its thread was busy), \
             last step {} crops in {:.1} ms (handed over -> published {:.1} ms); {} embeddings out, \
             {} crops left out by the cap",
            done + left,
            n("embed_crops"),
            n("embed_us") as f64 / 1000.0,
            n("embed_latency_us") as f64 / 1000.0,
            n("embeddings_out"),
            n("crops_left_out")
        );
        let sum = |k: &str| {
            (0..16)
                .map(|d| counters(&format!("tracker-{d}"))[k].as_u64().unwrap_or(0))
                .sum::<u64>()
        };
        println!(
            "deepsort trackers: {} frames with their embeddings, {} without ({} past the \
             deadline from capture, {} left out by the embedder, {} skipped), {} detections \
             without an embedding, {} fallback matches",
            sum("frames_with_embeddings"),
            sum("frames_no_embeddings"),
            sum("embeddings_timeout"),
            sum("embeddings_left_out"),
            sum("embeddings_skipped"),
            sum("dets_no_embedding"),
            sum("fallback_matches")
        );
    }
    println!(
        "per drone, as the probe received them (hop = publisher's send -> probe woken; age = capture -> probe):"
    );
    for d in 0..16 {
        let k = |topic: &str, f: &str| probe[format!("d{d}.{topic}.{f}")].as_u64();
        let Some(frames) = k("frame", "msgs") else {
            continue;
        };
        println!(
            "  drone {d}: frames {frames} at {:.1} Hz (hop p50 {} us, p99 {} us, missed {}, invalid {})",
            k("frame", "rate_mhz").unwrap_or(0) as f64 / 1000.0,
            k("frame", "hop_p50_us").unwrap_or(0),
            k("frame", "hop_p99_us").unwrap_or(0),
            k("frame", "missed").unwrap_or(0),
            k("frame", "invalid").unwrap_or(0),
        );
        for (topic, what) in [
            ("det", "detections"),
            ("trk", "tracks"),
            ("tgt", "targets"),
            ("cmd", "commands"),
        ] {
            let Some(msgs) = k(topic, "msgs") else {
                continue;
            };
            // A command is one set-point: no list of items to count.
            let items = match topic {
                "cmd" => String::new(),
                _ => format!(", {} {what}", k(topic, "items").unwrap_or(0)),
            };
            println!(
                "           {what:<10} {msgs} messages{items}, age p50 {:.1} ms",
                k(topic, "age_p50_us").unwrap_or(0) as f64 / 1000.0,
            );
        }
        let g = counters(&format!("guidance-{d}"));
        if !g.is_null() {
            println!(
                "           guidance   follow {}, hold {}, search {} commands",
                g["mode_follow"], g["mode_hold"], g["mode_search"]
            );
        }
    }
    let global = counters("global-tracker");
    if !global.is_null() {
        let k = |f: &str| probe[format!("global.{f}")].as_u64();
        println!(
            "global tracker: {} steps from {} live drones, last count {} unique objects, last step {} us; \
             global/tracks {} messages, age p50 {:.1} ms",
            global["steps_out"],
            global["live_drones"],
            global["count"],
            global["step_us"],
            k("msgs").unwrap_or(0),
            k("age_p50_us").unwrap_or(0) as f64 / 1000.0,
        );
    }
    Ok(())
}

/// `d` as `skyweave up --for` reads it: whole or decimal seconds (`30s`, `1.5s`).
fn seconds(d: Duration) -> String {
    format!("{}s", d.as_secs_f64())
}

/// The demo, step by step: build, run the fabric for `duration`, show what it did.
/// Prints the profiler's table (what it printed) and where its trace and figure are.
fn print_profile(
    ended: std::io::Result<ExitStatus>,
    table: &std::path::Path,
    dir: &std::path::Path,
) {
    let text = std::fs::read_to_string(table).unwrap_or_default();
    match ended {
        Ok(s) if s.success() => {
            println!(
                "\n== per-stage latency (skyweave profile, every stage from one trace stamp to another) =="
            );
            print!("{text}");
            println!(
                "trace (ui.perfetto.dev, chrome://tracing): {}\nbreakdown beside the paper's: {}",
                dir.join("trace.json").display(),
                dir.join("breakdown.png").display()
            );
        }
        Ok(s) => println!("\nthe profiler failed ({s}); it printed:\n{text}"),
        Err(e) => println!("\nthe profiler did not run: {e}"),
    }
}

/// The demo's deployment, `target/demo/demo.toml`: `configs/default.toml` with `[embedder]
/// enabled` and every per-drone tracker on `--preset deepsort`, so the demo shows the
/// embeddings on the fabric and their cost. The default deployment leaves both off: on two
/// cores the embedder's thread embeds only part of the steps (README, "Re-identification
/// embeddings"), and with the bundled re-id model deepsort is not ahead of byte (README,
/// "Deep SORT").
fn demo_config(out_dir: &std::path::Path) -> Result<std::path::PathBuf> {
    let mut doc = default_config()?;
    paper_pipeline(&mut doc);
    let out = out_dir.join("demo.toml");
    let text = format!(
        "# Written by `cargo xtask demo`: configs/default.toml with [embedder] enabled and the\n\
         # trackers on --preset deepsort.\n{}",
        toml::to_string(&doc).context("demo config")?
    );
    std::fs::write(&out, text).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(out)
}

/// `configs/default.toml`, parsed.
pub(crate) fn default_config() -> Result<toml::Table> {
    read_config(&root().join("configs/default.toml"))
}

/// A deployment config, parsed.
pub(crate) fn read_config(src: &Path) -> Result<toml::Table> {
    let text =
        std::fs::read_to_string(src).with_context(|| format!("cannot read {}", src.display()))?;
    text.parse()
        .with_context(|| format!("{} is not TOML", src.display()))
}

/// The paper's whole pipeline on a deployment: `[embedder] enabled` and every per-drone
/// tracker on `--preset deepsort` (the demo's, and `cargo xtask soak --deepsort`'s).
pub(crate) fn paper_pipeline(doc: &mut toml::Table) {
    let emb = doc
        .entry("embedder")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let Some(t) = emb.as_table_mut() {
        t.insert("enabled".into(), toml::Value::Boolean(true));
    }
    let services = doc.get_mut("service").and_then(toml::Value::as_array_mut);
    for s in services.into_iter().flatten() {
        let Some(s) = s.as_table_mut() else { continue };
        if s.get("program").and_then(toml::Value::as_str) != Some("skyweave-tracker") {
            continue;
        }
        if let Some(args) = s.get_mut("args").and_then(toml::Value::as_array_mut) {
            args.extend(["--preset", "deepsort"].map(|a| toml::Value::String(a.into())));
        }
    }
}

/// The binaries the demo runs: every `[[service]]` program of its config, and `skyweave`
/// (the supervisor, the probe, the profiler and the recorder), each once.
fn demo_programs(config: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(config)
        .with_context(|| format!("cannot read {}", config.display()))?;
    let doc: toml::Table = text
        .parse()
        .with_context(|| format!("{} is not TOML", config.display()))?;
    let mut bins = vec!["skyweave".to_string()];
    let services = doc.get("service").and_then(toml::Value::as_array);
    for s in services.into_iter().flatten() {
        if let Some(p) = s.get("program").and_then(toml::Value::as_str)
            && !bins.iter().any(|b| b == p)
        {
            bins.push(p.to_string());
        }
    }
    Ok(bins)
}

/// Every workspace member's package name and manifest, in `workspace.members` order.
pub(crate) fn workspace_manifests() -> Result<Vec<(String, toml::Table)>> {
    let ws: toml::Table = std::fs::read_to_string(root().join("Cargo.toml"))?
        .parse()
        .context("Cargo.toml is not TOML")?;
    let members = ws
        .get("workspace")
        .and_then(|w| w.get("members"))
        .and_then(toml::Value::as_array)
        .context("Cargo.toml has no workspace.members")?;
    let mut out = Vec::new();
    for m in members.iter().filter_map(toml::Value::as_str) {
        let path = root().join(m).join("Cargo.toml");
        let t: toml::Table = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?
            .parse()
            .with_context(|| format!("{} is not TOML", path.display()))?;
        let name = t
            .get("package")
            .and_then(|p| p.get("name"))
            .and_then(toml::Value::as_str)
            .with_context(|| format!("{} has no package.name", path.display()))?;
        out.push((name.to_string(), t));
    }
    Ok(out)
}

/// The workspace packages that hold `bins`, each once, from every member's `[[bin]]` names
/// (or its package name for a `src/main.rs` binary).
fn bin_packages(bins: &[String]) -> Result<Vec<String>> {
    let mut owner: Vec<(String, String)> = Vec::new();
    for (pkg, t) in workspace_manifests()? {
        owner.push((pkg.clone(), pkg.clone()));
        for b in t
            .get("bin")
            .and_then(toml::Value::as_array)
            .into_iter()
            .flatten()
        {
            if let Some(n) = b.get("name").and_then(toml::Value::as_str) {
                owner.push((n.to_string(), pkg.clone()));
            }
        }
    }
    let mut pkgs: Vec<String> = Vec::new();
    for b in bins {
        let p = owner
            .iter()
            .find(|(n, _)| n == b)
            .map(|(_, p)| p.clone())
            .with_context(|| format!("no workspace package builds the binary {b}"))?;
        if !pkgs.contains(&p) {
            pkgs.push(p);
        }
    }
    Ok(pkgs)
}

/// The demo's phases, numbered, each with the time it took.
struct Phases {
    n: usize,
    done: Vec<(&'static str, Duration)>,
    started: Instant,
}

impl Phases {
    fn start(&mut self, name: &'static str, what: &str) {
        self.started = Instant::now();
        self.done.push((name, Duration::ZERO));
        eprintln!("\n== demo [{}/{}] {name}: {what}", self.done.len(), self.n);
    }

    fn end(&mut self) {
        let i = self.done.len();
        if let Some(last) = self.done.last_mut() {
            last.1 = self.started.elapsed();
            eprintln!(
                "== demo [{i}/{}] {} done in {:.1} s",
                self.n,
                last.0,
                last.1.as_secs_f64()
            );
        }
    }

    fn summary(&self) -> String {
        let parts: Vec<String> = (self.done.iter())
            .map(|(n, d)| format!("{n} {:.0} s", d.as_secs_f64()))
            .collect();
        let total: Duration = self.done.iter().map(|d| d.1).sum();
        format!(
            "{} ({:.0} min {:.0} s in all)",
            parts.join(", "),
            (total.as_secs() / 60) as f64,
            (total.as_secs() % 60) as f64
        )
    }
}

fn demo(duration: Duration) -> Result<()> {
    let mut phases = Phases {
        n: 4,
        done: Vec::new(),
        started: Instant::now(),
    };
    phases.start(
        "set-up",
        "GStreamer's headers (Debian) and the bundled ONNX Runtime, where missing",
    );
    setup::setup_demo()?;
    phases.end();

    let out_dir = target_dir().join("demo");
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let config_path = demo_config(&out_dir)?;
    let bins = demo_programs(&config_path)?;
    phases.start(
        "build",
        &format!(
            "the {} binaries it runs (profile {DEMO_PROFILE}: release without debug info): {}",
            bins.len(),
            bins.join(" ")
        ),
    );
    // `-p` for each binary's package: features are unified over the packages named only, so
    // the CLI's gateway dependency stays without its Zenoh link (`--bin` alone would select
    // every member of the workspace, the gateway's binary crate with its default features).
    let mut c = cargo();
    c.args(["build", "--profile", DEMO_PROFILE]);
    for p in bin_packages(&bins)? {
        c.args(["-p", &p]);
    }
    for b in &bins {
        c.args(["--bin", b]);
    }
    run_cmd(c)?;
    phases.end();
    phases.start(
        "run",
        &format!(
            "{} of the four-drone simulation under `skyweave up` ({}), with a probe, the \
             profiler and the recorder",
            humantime::format_duration(duration),
            config_path.display()
        ),
    );
    let summary = out_dir.join("summary.json");
    // Mosaics of an earlier run would be mistaken for this one's.
    for e in std::fs::read_dir(&out_dir)?.filter_map(|e| e.ok()) {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "png") {
            std::fs::remove_file(&p).with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    // Never print a summary left by an earlier run.
    match std::fs::remove_file(&summary) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e).with_context(|| format!("cannot remove {}", summary.display())),
    }

    let config = config_path.to_string_lossy().into_owned();
    let skyweave = target_dir().join(DEMO_PROFILE).join("skyweave");
    // A second probe saves a few 2x2 mosaics of what the drones see while the fabric runs.
    let secs = Some(duration.as_secs_f64())
        .filter(|s| *s > 4.0)
        .unwrap_or(30.0);
    let mut snap = command(skyweave.clone());
    snap.args(["probe", "--config", &config, "--name", "demo-snapshots"])
        .args(["--every", &format!("{}s", (secs / 4.0).max(1.0))])
        .args(["--for", &format!("{}s", secs - 2.0)])
        .arg("--snapshot")
        .arg(&out_dir)
        .stdout(std::process::Stdio::null());
    let mut snap = snap.spawn().context("cannot start the snapshot probe")?;
    // The profiler joins every message's trace stamps: its per-stage table ends the demo,
    // its Chrome trace and breakdown PNG stay in target/demo/profile/.
    let profile_dir = out_dir.join("profile");
    let profile_txt = out_dir.join("profile.txt");
    let mut prof = command(skyweave.clone());
    prof.args(["profile", "--config", &config, "--name", "demo-profile"])
        .args(["--for", &format!("{}s", secs - 2.0), "--out"])
        .arg(&profile_dir)
        .stdout(
            std::fs::File::create(&profile_txt)
                .with_context(|| format!("cannot write {}", profile_txt.display()))?,
        );
    let mut prof = prof.spawn().context("cannot start the profiler")?;
    // The run is recorded for `skyweave replay` and `skyweave export` (messages only: the
    // default deployment's frame_subscribers are all taken).
    let recording = out_dir.join("run.mcap");
    let mut rec = command(skyweave.clone());
    rec.args([
        "record",
        "--config",
        &config,
        "--frames",
        "none",
        "--name",
        "demo-recorder",
    ])
    .args(["--for", &seconds(duration)])
    .arg("--out")
    .arg(&recording)
    .stdout(std::process::Stdio::null());
    let mut rec = rec.spawn().context("cannot start the recorder")?;

    let mut c = command(&skyweave);
    c.args(["up", &config, "--for", &seconds(duration), "--summary"])
        .arg(&summary);
    let up = run_cmd(c);
    let _ = snap.wait();
    let profiled = prof.wait();
    let recorded = rec.wait();
    up?;
    phases.end();
    phases.start(
        "report",
        "what the fabric did, from its health counters and trace stamps",
    );

    let text = std::fs::read_to_string(&summary).with_context(|| {
        format!(
            "`skyweave up` succeeded but wrote no summary at {}",
            summary.display()
        )
    })?;
    print_demo_summary(&text)?;
    let mut mosaics: Vec<_> = std::fs::read_dir(&out_dir)?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("mosaic-"))
        })
        .collect();
    mosaics.sort();
    println!(
        "\nsaved {} mosaics of the four drones' frames:",
        mosaics.len()
    );
    for m in &mosaics {
        println!("  {}", m.display());
    }
    println!("summary: {}", summary.display());
    if recorded.is_ok_and(|s| s.success()) {
        let sw = skyweave.display();
        let r = recording.display();
        println!(
            "recording: {r}\n  replay the detections into a running fabric: {sw} replay {r} --topics 'drone/*/detections'"
        );
        println!("  open it in Foxglove: {sw} export {r} --foxglove target/demo/run-foxglove.mcap");
    }
    print_profile(profiled, &profile_txt, &profile_dir);
    phases.end();
    println!("\ndemo phases: {}", phases.summary());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Task, clap::Error> {
        Cli::try_parse_from(std::iter::once("xtask").chain(args.iter().copied())).map(|c| c.command)
    }

    #[test]
    fn the_command_line_definition_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn runner_arguments_pass_through_after_the_separator() {
        let Ok(Task::Test { runner_args }) = parse(&["test", "--", "-x", "y"]) else {
            panic!("test -- -x y");
        };
        assert_eq!(runner_args, ["-x", "y"]);
        let Ok(Task::Bench { criterion_args }) = parse(&["bench", "hop"]) else {
            panic!("bench hop");
        };
        assert_eq!(criterion_args, ["hop"]);
        let Ok(Task::Test { runner_args }) = parse(&["test"]) else {
            panic!("test");
        };
        assert!(runner_args.is_empty());
        // An option before `--` is refused, not passed on.
        assert!(parse(&["test", "--release"]).is_err());
        assert!(parse(&["setup", "extra"]).is_err());
        assert!(parse(&["frobnicate"]).is_err());
        assert!(parse(&[]).is_err());
    }

    #[test]
    fn the_demo_config_turns_the_embedder_and_deepsort_on_and_nothing_else() {
        let dir = std::env::temp_dir().join(format!("xtask-demo-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = demo_config(&dir).unwrap();
        let demo: toml::Table = std::fs::read_to_string(&path).unwrap().parse().unwrap();
        let text = std::fs::read_to_string(root().join("configs/default.toml")).unwrap();
        let default: toml::Table = text.parse().unwrap();
        assert_eq!(demo["embedder"]["enabled"].as_bool(), Some(true));
        let services = |t: &toml::Table| t["service"].as_array().unwrap().clone();
        let (d, s) = (services(&default), services(&demo));
        assert_eq!(d.len(), s.len());
        let mut trackers = 0;
        for (a, b) in d.iter().zip(&s) {
            let (mut a, b) = (a.clone(), b.clone());
            if a["program"].as_str() == Some("skyweave-tracker") {
                trackers += 1;
                let args = a.get_mut("args").unwrap().as_array_mut().unwrap();
                args.extend(["--preset", "deepsort"].map(|x| toml::Value::String(x.into())));
            }
            assert_eq!(a, b);
        }
        assert_eq!(trackers, 4);
        for k in ["fabric", "detector", "sim", "drone", "global"] {
            assert_eq!(demo[k], default[k], "{k}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_demo_builds_the_programs_of_its_services_and_skyweave_only() {
        let dir = std::env::temp_dir().join(format!("xtask-demo-bins-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bins = demo_programs(&demo_config(&dir).unwrap()).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(bins[0], "skyweave");
        for b in [
            "skyweave-ingest",
            "skyweave-detector",
            "skyweave-tracker",
            "skyweave-localizer",
            "skyweave-guidance",
            "skyweave-global-tracker",
            "skyweave-console",
        ] {
            assert_eq!(
                bins.iter().filter(|x| *x == b).count(),
                1,
                "{b} in {bins:?}"
            );
        }
        for b in [
            "skyweave-gateway",
            "skyweave-eval",
            "skyweave-sim-camera",
            "skyweave-mavlink",
        ] {
            assert!(!bins.iter().any(|x| x == b), "{b} in {bins:?}");
        }
        // Built by their packages alone: the gateway (Zenoh) is none of them.
        let pkgs = bin_packages(&bins).unwrap();
        assert_eq!(
            pkgs,
            [
                "skyweave",
                "ingest",
                "detector",
                "tracker",
                "localizer",
                "guidance",
                "global-tracker",
                "skyweave-console"
            ]
        );
        assert!(bin_packages(&["no-such-binary".to_string()]).is_err());
    }

    #[test]
    fn demo_duration_defaults_and_overrides() {
        let demo = |args: &[&str]| match parse(args) {
            Ok(Task::Demo { duration }) => Ok(duration),
            Ok(other) => panic!("{other:?}"),
            Err(e) => Err(e),
        };
        assert_eq!(demo(&["demo"]).unwrap(), Duration::from_secs(30));
        assert_eq!(
            demo(&["demo", "--for", "5s"]).unwrap(),
            Duration::from_secs(5)
        );
        assert_eq!(
            demo(&["demo", "--for=1m"]).unwrap(),
            Duration::from_secs(60)
        );
        assert_eq!(
            demo(&["demo", "--for", "1m30s"]).unwrap(),
            Duration::from_secs(90)
        );
        assert_eq!(
            demo(&["demo", "--for", "2.5"]).unwrap(),
            Duration::from_millis(2500)
        );
        assert!(demo(&["demo", "--for", "soon"]).is_err());
        assert!(demo(&["demo", "--for", "5x"]).is_err());
        assert!(demo(&["demo", "--bogus"]).is_err());
        // What `skyweave up --for` is given.
        assert_eq!(seconds(Duration::from_secs(30)), "30s");
        assert_eq!(seconds(Duration::from_secs(90)), "90s");
        assert_eq!(seconds(Duration::from_millis(1500)), "1.5s");
    }

    #[test]
    fn exit_codes_follow_the_shell() {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(exit_code(ExitStatus::from_raw(3 << 8)), 3);
        assert_eq!(exit_code(ExitStatus::from_raw(9)), 137);
    }

    #[test]
    fn df_available_column_is_read() {
        let df = "Filesystem     1024-blocks     Used Available Capacity Mounted on\n\
                  /dev/vda         264091164 88713744   7088404      93% /\n";
        assert_eq!(parse_df_available_kib(df), Some(7_088_404));
        assert_eq!(parse_df_available_kib("Filesystem\n"), None);
        assert_eq!(parse_df_available_kib(""), None);
    }

    #[test]
    fn bundled_ort_lives_under_the_target_dir() {
        let link = setup::bundled_ort_link();
        assert!(link.starts_with(target_dir()));
        assert!(link.ends_with("onnxruntime/lib/libonnxruntime.so"));
        assert!(
            setup::bundled_ort_lib()
                .to_string_lossy()
                .ends_with(setup::ORT_VERSION)
        );
    }
}
