//! The `[console]` section of the deployment config: `cfg.section::<ConsoleConfig>()`.

use std::net::SocketAddr;
use std::path::PathBuf;

use ipc_types::DeploymentConfig;
use ipc_types::section::Section;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The operator console: where it listens, who may use it, and what its previews cost.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ConsoleConfig {
    /// Address and port of the page. On loopback (the default) no token is asked; on any
    /// other address every request needs the token of `token_file`.
    pub listen: SocketAddr,
    /// File holding the access token (one line, at least 16 characters), required when
    /// `listen` is beyond loopback. Relative to the working directory.
    pub token_file: Option<PathBuf>,
    /// Preview frames per second and drone, while someone watches that drone.
    #[schemars(range(min = 0.1, max = 60.0))]
    pub preview_hz: f64,
    /// Width of a preview frame, pixels (the height keeps the camera's aspect).
    #[schemars(range(min = 16, max = 4096))]
    pub preview_width: u32,
    /// JPEG quality of the previews, 1-100.
    #[schemars(range(min = 1, max = 100))]
    pub jpeg_quality: u8,
    /// Selections one client may send per second (a burst of twice that is allowed).
    #[schemars(range(min = 0.1, max = 1000.0))]
    pub selections_per_s: f64,
    /// Origins allowed on the WebSocket besides the page's own (`http://host:port`), e.g.
    /// a reverse proxy's.
    pub allowed_origins: Vec<String>,
    /// A service whose heartbeat is older than this is shown down, ms.
    #[schemars(range(min = 1, max = 600_000))]
    pub down_after_ms: u64,
    /// Points of each global track's trail on the map.
    #[schemars(range(max = 10_000))]
    pub trail_len: usize,
}

impl Default for ConsoleConfig {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token_file: None,
            preview_hz: 10.0,
            preview_width: 320,
            jpeg_quality: 70,
            selections_per_s: 5.0,
            allowed_origins: Vec::new(),
            down_after_ms: 1500,
            trail_len: 60,
        }
    }
}

impl ConsoleConfig {
    /// Whether the console is reachable only from this host.
    pub fn loopback_only(&self) -> bool {
        self.listen.ip().is_loopback()
    }
}

impl Section for ConsoleConfig {
    const NAME: &'static str = "console";

    fn validate(&self, cfg: &DeploymentConfig) -> Result<(), (String, String)> {
        let beat = cfg.fabric.health_interval_ms;
        if self.down_after_ms <= beat {
            return Err((
                "down_after_ms".into(),
                format!(
                    "{} is not above fabric.health_interval_ms = {beat}: every service would \
                     flicker down between heartbeats",
                    self.down_after_ms
                ),
            ));
        }
        if !self.loopback_only() && self.token_file.is_none() {
            return Err((
                "token_file".into(),
                format!(
                    "listen = {} is beyond loopback: name a token file (token_file = \"...\") \
                     or listen on 127.0.0.1",
                    self.listen
                ),
            ));
        }
        for o in &self.allowed_origins {
            if !(o.starts_with("http://") || o.starts_with("https://")) || o.ends_with('/') {
                return Err((
                    "allowed_origins".into(),
                    format!("{o:?} is not an origin like \"https://host:port\""),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn section(text: &str) -> Result<ConsoleConfig, ipc_types::config::ConfigError> {
        DeploymentConfig::parse(text, "t.toml")?.section::<ConsoleConfig>()
    }

    #[test]
    fn console_section_defaults_and_ranges() {
        let c = section(MINIMAL).unwrap();
        assert_eq!(c, ConsoleConfig::default());
        assert!(c.loopback_only());
        let c = section(&format!(
            "[console]\nlisten = \"0.0.0.0:9000\"\ntoken_file = \"/etc/skyweave/token\"\n{MINIMAL}"
        ))
        .unwrap();
        assert!(!c.loopback_only());
        for (line, key) in [
            ("listen = \"10.0.0.5:8080\"", "console.token_file"),
            ("preview_hz = 0.0", "console.preview_hz"),
            ("jpeg_quality = 0", "console.jpeg_quality"),
            ("down_after_ms = 100", "console.down_after_ms"),
            ("allowed_origins = [\"host:1\"]", "console.allowed_origins"),
        ] {
            let e = section(&format!("[console]\n{line}\n{MINIMAL}")).unwrap_err();
            assert_eq!(e.key, key, "{line}: {e}");
        }
        let e = section(&format!("[console]\nlisten = \"nowhere\"\n{MINIMAL}")).unwrap_err();
        assert!(e.to_string().contains("t.toml"), "{e}");
        assert!(section(&format!("[console]\nport = 1\n{MINIMAL}")).is_err());
    }
}
