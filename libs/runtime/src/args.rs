//! The arguments every service takes; flatten one into the service's clap parser.

use std::path::PathBuf;

/// The deployment config every service reads.
pub const DEFAULT_CONFIG: &str = "configs/default.toml";

/// `--config FILE [--name UNIT]`: a service of the whole fabric (one per deployment).
#[derive(Debug, Clone, clap::Args)]
pub struct ServiceArgs {
    /// The deployment config.
    #[arg(long, value_name = "FILE", default_value = DEFAULT_CONFIG)]
    pub config: PathBuf,
    /// Unit name (node name and health topic); default: the service's own.
    #[arg(long, value_name = "UNIT")]
    pub name: Option<String>,
}

/// `--drone D --config FILE [--name UNIT]`: a per-drone service (unit `{kind}-{D}`).
#[derive(Debug, Clone, clap::Args)]
pub struct DroneArgs {
    /// The drone this instance serves (a `[[drone]]` id of the config).
    #[arg(long, value_name = "D")]
    pub drone: u32,
    #[command(flatten)]
    pub service: ServiceArgs,
}

impl ServiceArgs {
    /// The unit name: `--name`, else `default`.
    pub fn unit(&self, default: &str) -> String {
        self.name.clone().unwrap_or_else(|| default.to_string())
    }
}
