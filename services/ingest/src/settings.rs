//! The `[ingest]` section of the deployment file: which source, how fast.

use std::path::PathBuf;

use ipc_types::section::check::in_range;
use ipc_types::{DeploymentConfig, Section};
use serde::Deserialize;

/// Where ingest's frames come from.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    #[default]
    Sim,
    Images,
}

/// How fast ingest publishes.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Pacing {
    /// At `fabric.rate_hz` in wall-clock time.
    #[default]
    Realtime,
    /// As fast as the slowest frame subscriber takes frames (offline runs, benchmarks).
    Consumers,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngestConfig {
    pub source: SourceKind,
    pub pacing: Pacing,
    /// Stop after this many steps (0 = run until stopped).
    pub max_steps: u64,
    /// In consumer pacing, how long to wait for a subscriber to take a frame before the
    /// step goes on without it (counted as `consumer_timeouts`). Long: consumer pacing is
    /// for lossless offline runs, and a loaded machine may infer slowly; a subscriber
    /// that goes away ends the wait at once.
    pub consumer_timeout_ms: u64,
    /// Folder of frames for `source = "images"` (MOTChallenge `img1/` layout or flat).
    pub images_dir: Option<PathBuf>,
    /// Optional per-frame pose CSV for the images source.
    pub images_pose_csv: Option<PathBuf>,
    /// Drone id that the images are published as.
    pub images_drone: u32,
    /// Replay from the first frame again at the end of the folder.
    pub images_loop: bool,
    /// Images source: a `drone/{d}/pose` from the autopilot (MAVLink bridge) received at
    /// most this long ago replaces the pose CSV's in a frame's origin; older or missing,
    /// the frame keeps the CSV pose and is counted as `pose_stale`, ms.
    pub pose_max_age_ms: u64,
}

impl Default for IngestConfig {
    fn default() -> Self {
        Self {
            source: SourceKind::Sim,
            pacing: Pacing::Realtime,
            max_steps: 0,
            consumer_timeout_ms: 60_000,
            images_dir: None,
            images_pose_csv: None,
            images_drone: 0,
            images_loop: false,
            pose_max_age_ms: 500,
        }
    }
}

impl Section for IngestConfig {
    const NAME: &'static str = "ingest";

    fn validate(&self, cfg: &DeploymentConfig) -> Result<(), (String, String)> {
        if self.source == SourceKind::Images && self.images_dir.is_none() {
            return Err((
                "images_dir".into(),
                "source = \"images\" needs images_dir".into(),
            ));
        }
        if self.source == SourceKind::Images && cfg.drone(self.images_drone).is_none() {
            return Err((
                "images_drone".into(),
                format!("no [[drone]] has id {}", self.images_drone),
            ));
        }
        in_range(
            "consumer_timeout_ms",
            self.consumer_timeout_ms as f64,
            1.0,
            3_600_000.0,
        )?;
        in_range(
            "pose_max_age_ms",
            self.pose_max_age_ms as f64,
            1.0,
            60_000.0,
        )
    }
}

impl IngestConfig {
    /// The loop's tick: a frame period in real time; in consumer pacing, paced by the
    /// consumers' acknowledgements, the tick only keeps the loop turning.
    pub fn tick(&self, rate_hz: f64) -> std::time::Duration {
        match self.pacing {
            Pacing::Realtime => std::time::Duration::from_secs_f64(1.0 / rate_hz),
            Pacing::Consumers => std::time::Duration::from_millis(1),
        }
    }

    pub fn consumer_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.consumer_timeout_ms)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DRONE: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn read(extra: &str) -> Result<IngestConfig, ipc_types::config::ConfigError> {
        DeploymentConfig::parse(&format!("{DRONE}{extra}"), "t.toml")?.section()
    }

    #[test]
    fn defaults_ranges_and_the_images_source_checks() {
        let d = read("").expect("defaults");
        assert_eq!((d.source, d.pacing), (SourceKind::Sim, Pacing::Realtime));
        let e = read("[ingest]\nsource = \"images\"\n").unwrap_err();
        assert_eq!(e.key, "ingest.images_dir", "{e}");
        let e = read("[ingest]\nsource = \"images\"\nimages_dir = \"x\"\nimages_drone = 3\n")
            .unwrap_err();
        assert_eq!(e.key, "ingest.images_drone", "{e}");
        let e = read("[ingest]\npose_max_age_ms = 0\n").unwrap_err();
        assert_eq!(e.key, "ingest.pose_max_age_ms", "{e}");
        let e = read("[ingest]\nsorce = \"sim\"\n").unwrap_err();
        assert!(e.to_string().starts_with("t.toml:5:"), "{e}");
    }
}
