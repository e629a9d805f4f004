//! File mode: JSON lines (the format of [`crate::jsonl`]) from a file or stdin, one result
//! line each to stdout, with the `[localizer]` section of a config, or its defaults.

use std::io::BufRead;
use std::path::{Path, PathBuf};

use ipc_types::DeploymentConfig;
use ipc_types::config::ConfigError;

use crate::jsonl::{self, RunSummary};
use crate::settings::Settings;

/// The options of file mode.
#[derive(Debug, Clone, clap::Args)]
pub struct FileArgs {
    /// File mode: JSON lines from FILE, or stdin when FILE is `-` or not given.
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-")]
    pub jsonl: Option<PathBuf>,
}

/// Why a file run failed: its config or its input file (cannot start), or reading and
/// writing lines (failed while running).
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("cannot open {path}: {source}")]
    Open {
        path: String,
        source: std::io::Error,
    },
    #[error("reading or writing lines: {0}")]
    Lines(std::io::Error),
}

impl FileError {
    /// The run could not start (as opposed to failing on the way).
    pub fn at_start(&self) -> bool {
        !matches!(self, FileError::Lines(_))
    }
}

/// The settings of file mode: the `[localizer]` section of `config`, or the section's
/// defaults without one.
pub fn settings(config: Option<&Path>) -> Result<Settings, ConfigError> {
    Ok(match config {
        Some(p) => DeploymentConfig::load(p)?.section::<Settings>()?,
        None => Settings::default(),
    })
}

/// Localizes every line of `input` (a file, or stdin for `-`) to stdout with the settings
/// of `config` (see [`settings`]), and logs the run.
pub fn run(input: &Path, config: Option<&Path>) -> Result<RunSummary, FileError> {
    let settings = settings(config)?;
    let lines: Box<dyn BufRead> = if input.as_os_str() == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        let f = std::fs::File::open(input).map_err(|source| FileError::Open {
            path: input.display().to_string(),
            source,
        })?;
        Box::new(std::io::BufReader::new(f))
    };
    let out = std::io::BufWriter::new(std::io::stdout().lock());
    let sum = jsonl::run(lines, out, &settings).map_err(FileError::Lines)?;
    tracing::info!(points = sum.points, errors = sum.errors, "localized");
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_a_config_the_section_defaults_are_used_and_a_bad_one_is_named() {
        assert_eq!(settings(None).unwrap(), Settings::default());
        let e = settings(Some(Path::new("/nonexistent/deployment.toml"))).unwrap_err();
        assert!(
            e.to_string().contains("/nonexistent/deployment.toml"),
            "{e}"
        );
        let e = run(Path::new("/nonexistent/in.jsonl"), None).unwrap_err();
        assert!(e.at_start(), "{e}");
        assert!(
            e.to_string()
                .starts_with("cannot open /nonexistent/in.jsonl"),
            "{e}"
        );
    }
}
