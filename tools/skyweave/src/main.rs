//! `skyweave`: the fabric's command line: `up`, `status`, `probe`, `flow`.

mod flow;
mod probe;
mod profile;
mod record;
mod replay;
mod status;
mod top;
mod up;

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use ipc_types::DeploymentConfig;
use runtime::init_logging;

#[derive(Parser)]
#[command(name = "skyweave", about = "skyweave ground-station fabric")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start every [[service]] of CONFIG and supervise them.
    Up(up::UpArgs),
    /// Check a whole deployment file, every section, without starting anything (exit 2 and
    /// one line naming the file, the key and the problem when it is refused).
    Check { config: PathBuf },
    /// List the fabric's nodes and each service's health counters.
    Status {
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
    },
    /// Subscribe to topics and report rates, latency and losses.
    Probe(probe::ProbeArgs),
    /// Run a command (a kill, a restart) and time until each topic flows again.
    Flow(flow::FlowArgs),
    /// Record every topic of a running fabric (or --topics) to an MCAP file.
    Record(record::RecordArgs),
    /// Publish a recording back into a fabric (--speed 1.0|N|max, --topics GLOB).
    Replay(replay::ReplayArgs),
    /// Write a recording as Foxglove's well-known schemas (images, annotations, 3D scene, count).
    Export(skyweave_cli::export::ExportArgs),
    /// Join every topic's trace stamps by (drone, seq): per-stage latency, end to end, drops.
    Profile(profile::ProfileArgs),
    /// A live terminal view of every unit: state, restarts, rates, latency, drops, CPU, RSS.
    Top(top::TopArgs),
}

/// The config with every section checked, or exit 2 with the file, key and problem.
fn load_config_or_exit(path: &std::path::Path) -> DeploymentConfig {
    DeploymentConfig::load(path)
        .and_then(|cfg| skyweave_cli::check::check_sections(&cfg).map(|()| cfg))
        .unwrap_or_else(|e| {
            eprintln!("error: {e}");
            std::process::exit(i32::from(runtime::EXIT_CANNOT_START))
        })
}

fn main() {
    let cli = Cli::parse();
    // Top owns the terminal: log lines would write over its screen.
    if !matches!(cli.cmd, Cmd::Top(_)) {
        init_logging();
    }
    let code = match cli.cmd {
        Cmd::Up(a) => {
            let cfg = load_config_or_exit(&a.config_path);
            up::run(a, &cfg)
        }
        Cmd::Check { config } => {
            load_config_or_exit(&config);
            println!("{}: ok", config.display());
            Ok(0)
        }
        Cmd::Status { config } => status::run(&load_config_or_exit(&config)).map(|_| 0),
        Cmd::Probe(a) => {
            let cfg = load_config_or_exit(&a.config_path);
            probe::run(a, &cfg).map(|_| 0)
        }
        Cmd::Flow(a) => {
            let cfg = load_config_or_exit(&a.config_path);
            flow::run(a, &cfg)
        }
        Cmd::Record(a) => {
            let cfg = load_config_or_exit(&a.config_path);
            record::run(a, &cfg).map(|_| 0)
        }
        Cmd::Replay(a) => {
            let cfg = load_config_or_exit(&a.config_path);
            replay::run(a, &cfg).map(|_| 0)
        }
        Cmd::Export(a) => skyweave_cli::export::run(a)
            .map(|_| 0)
            .map_err(anyhow::Error::from),
        Cmd::Profile(a) => {
            let cfg = load_config_or_exit(&a.config_path);
            profile::run(a, &cfg).map(|_| 0)
        }
        Cmd::Top(a) => {
            let cfg = load_config_or_exit(&a.config_path);
            top::run(a, &cfg).map(|_| 0)
        }
    };
    match code {
        Ok(c) => std::process::exit(c),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}
