//! `skyweave`: the fabric's command line: `up`, `status`, `probe`.

mod probe;
mod status;
mod up;

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use ipc_types::runtime::{init_logging, load_config_or_exit};
use skyweave_cli::parse_duration;

#[derive(Parser)]
#[command(name = "skyweave", about = "skyweave ground-station fabric")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start every [[service]] of CONFIG and supervise them.
    Up {
        config: PathBuf,
        /// Stop after this long (e.g. 30s); default: until Ctrl-C.
        #[arg(long = "for", value_parser = parse_duration)]
        duration: Option<std::time::Duration>,
        /// Write a JSON summary (restarts, exit states, last health counters) here.
        #[arg(long)]
        summary: Option<PathBuf>,
    },
    /// List the fabric's nodes and each service's health counters.
    Status {
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
    },
    /// Subscribe to topics and report rates, latency and losses.
    Probe {
        /// Topics such as drone/0/frame, drone/1/detections, global/tracks (default: all frames).
        topics: Vec<String>,
        #[arg(long, default_value = "configs/default.toml")]
        config: PathBuf,
        /// Stop after this long.
        #[arg(long = "for", value_parser = parse_duration)]
        duration: Option<std::time::Duration>,
        /// Print a report this often.
        #[arg(long, default_value = "5s", value_parser = parse_duration)]
        every: std::time::Duration,
        /// Unit name (node name and health topic).
        #[arg(long, default_value = "probe")]
        name: String,
        /// Save a 2x2 mosaic of the first four frame topics into DIR every report.
        #[arg(long, value_name = "DIR")]
        snapshot: Option<PathBuf>,
    },
}

fn main() {
    init_logging();
    let cli = Cli::parse();
    let code = match cli.cmd {
        Cmd::Up {
            config,
            duration,
            summary,
        } => {
            let cfg = load_config_or_exit(&config);
            up::run(up::UpArgs {
                config_path: config,
                config: cfg,
                duration,
                summary,
            })
        }
        Cmd::Status { config } => status::run(&load_config_or_exit(&config)).map(|_| 0),
        Cmd::Probe {
            topics,
            config,
            duration,
            every,
            name,
            snapshot,
        } => {
            let cfg = load_config_or_exit(&config);
            probe::run(probe::ProbeArgs {
                config: cfg,
                topics,
                duration,
                every,
                name,
                snapshot,
            })
            .map(|_| 0)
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
