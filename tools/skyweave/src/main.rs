//! `skyweave`: the fabric's command line: `up`, `check`, `status`, `probe`, `flow`, `record`,
//! `replay`, `export`, `profile`, `top`, `config reference`, `topics reference`.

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
    /// The deployment file's reference, written from the code.
    Config {
        #[command(subcommand)]
        cmd: ConfigCmd,
    },
    /// The fabric's topics and message types, written from ipc-types.
    Topics {
        #[command(subcommand)]
        cmd: TopicsCmd,
    },
}

#[derive(Subcommand)]
enum ConfigCmd {
    /// Every table and key: type, default, range and meaning, as Markdown (the book's
    /// reference/configuration.md).
    Reference {
        /// Write it to FILE instead of stdout.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum TopicsCmd {
    /// Every topic with its message type, size and fields, as Markdown (the book's
    /// reference/topics.md).
    Reference {
        /// Write it to FILE instead of stdout.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
}

/// Prints `text` or writes it to `out`.
fn emit(text: &str, out: Option<PathBuf>) -> anyhow::Result<i32> {
    match out {
        None => print!("{text}"),
        Some(p) => std::fs::write(&p, text)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", p.display()))?,
    }
    Ok(0)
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
        Cmd::Config {
            cmd: ConfigCmd::Reference { out },
        } => emit(&skyweave_cli::reference::generate(), out),
        Cmd::Topics {
            cmd: TopicsCmd::Reference { out },
        } => emit(&skyweave_cli::topics_reference::generate(), out),
    };
    match code {
        Ok(c) => std::process::exit(c),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}
