//! `skyweave check CONFIG`: the whole deployment file, every section, checked the way each
//! service checks it at start, without starting anything.

use ipc_types::DeploymentConfig;
use ipc_types::config::ConfigError;

/// Reads every section of `cfg` that a service owns; the first that is refused is the error.
/// `skyweave up` runs it before it starts anything.
pub fn check_sections(cfg: &DeploymentConfig) -> Result<(), ConfigError> {
    cfg.section::<detector::DetectorConfig>()?;
    cfg.section::<embedder::EmbedderConfig>()?;
    cfg.section::<localizer::Settings>()?;
    cfg.section::<guidance::GuidanceConfig>()?;
    cfg.section::<global_tracker::GlobalConfig>()?;
    cfg.section::<ingest::IngestConfig>()?;
    cfg.section::<sim::SimConfig>()?;
    cfg.section::<skyweave_console::ConsoleConfig>()?;
    cfg.section::<gateway::GatewayConfig>()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const DRONE: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    /// Every deployment and scenario file of the project loads with every section (the one
    /// test of them all: each section's own tests check its keys and ranges).
    #[test]
    fn every_shipped_config_passes_and_a_bad_section_is_named() {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs");
        let mut files = 0;
        for dir in [root.to_string(), format!("{root}/scenarios")] {
            for e in std::fs::read_dir(&dir).expect("configs folder") {
                let p = e.expect("entry").path();
                if p.extension().is_some_and(|x| x == "toml") {
                    let cfg = DeploymentConfig::load(&p).expect("a shipped config loads");
                    check_sections(&cfg).unwrap_or_else(|e| panic!("{e}"));
                    files += 1;
                }
            }
        }
        assert!(files >= 5, "only {files} configs found");
        let text = format!("{DRONE}[guidance]\ngain_forward = -1.0\n");
        let cfg = DeploymentConfig::parse(&text, "t.toml").expect("the core is fine");
        let e = check_sections(&cfg).unwrap_err();
        assert_eq!(e.key, "guidance.gain_forward", "{e}");
        let text = format!("{DRONE}[global]\nmin_hits = 0\n");
        let cfg = DeploymentConfig::parse(&text, "t.toml").expect("the core is fine");
        assert_eq!(check_sections(&cfg).unwrap_err().key, "global.min_hits");
        let text = format!("{DRONE}[gateway]\nsite = \"a\"\nout = [\"drone/9/targets\"]\n");
        let cfg = DeploymentConfig::parse(&text, "t.toml").expect("the core is fine");
        assert_eq!(check_sections(&cfg).unwrap_err().key, "gateway.out[0]");
        let text = format!("{DRONE}[detector]\nmodle = \"x.onnx\"\n");
        let cfg = DeploymentConfig::parse(&text, "t.toml").expect("the core is fine");
        let e = check_sections(&cfg).unwrap_err();
        assert!(e.to_string().starts_with("t.toml:5:"), "{e}");
    }
}
