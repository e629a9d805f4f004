//! The `[global]` section of the deployment config, owned here: what [`crate::Fusion`]
//! (Algorithm 1 and the options around it), [`crate::WorldSort`] and the service's
//! timesteps use, deserialised straight into those settings (no copy of their own), and
//! its range checks: `cfg.section::<global_tracker::GlobalConfig>()`.

use ipc_types::section::check::in_range;
use ipc_types::{DeploymentConfig, Section};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How the global tracker measures the distance of a world track to a detection.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum GlobalGating {
    /// Euclidean distance, gated at `gate_m`.
    #[default]
    Euclidean,
    /// Mahalanobis distance with the track's and the detection's covariances, gated at
    /// `gate_chi2` (chi-square, 2 degrees of freedom).
    Mahalanobis,
}

/// Where a de-duplicated object's position comes from.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum GlobalFusion {
    /// The paper: the detection Algorithm 1 kept, as it is.
    #[default]
    Select,
    /// The kept detection fused with the ones it absorbed, weighted by inverse covariance.
    Covariance,
}

/// What the live count counts.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum GlobalCount {
    /// SORT's reported tracks: matched this step with a hit streak of `min_hits`.
    #[default]
    Reported,
    /// Every confirmed track not yet deleted, coasting ones too, except a coasting one
    /// within half the gate of a matched track (taken for its duplicate).
    Confirmed,
}

/// The global tracker: Algorithm 1 across cameras, then SORT in world coordinates.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GlobalConfig {
    /// Algorithm 1's cluster radius, metres (the paper: 2 m).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub cluster_radius_m: f64,
    /// How a world track's distance to a detection is measured.
    pub gating: GlobalGating,
    /// Euclidean gate, metres.
    #[schemars(range(min = 0.01, max = 1000.0))]
    pub gate_m: f64,
    /// Mahalanobis gate, squared distance (9.21 = 99 % for 2 degrees of freedom).
    #[schemars(range(min = 0.01, max = 1000.0))]
    pub gate_chi2: f64,
    /// Steps a track may go unmatched before it is deleted.
    #[schemars(range(min = 0, max = 100_000))]
    pub max_age: u32,
    /// Consecutive matches before a track is confirmed.
    #[schemars(range(min = 1, max = 1000))]
    pub min_hits: u32,
    /// White-noise acceleration of the constant-velocity model, m/s^2 (1 sigma).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub accel_sigma: f64,
    /// Smallest position noise of a detection, metres (1 sigma), also used for a target
    /// without a usable covariance.
    #[schemars(range(min = 0.001, max = 100.0))]
    pub meas_sigma_m: f64,
    /// A timestep is fused this long after its first message even when not every live
    /// drone has reported, ms.
    #[schemars(range(min = 1, max = 60_000))]
    pub step_timeout_ms: u64,
    /// A drone that sent nothing for this long drops out of the fusion until it sends
    /// again, ms (not below `step_timeout_ms`).
    #[schemars(range(max = 3_600_000))]
    pub drone_timeout_ms: u64,
    /// Use only targets of confirmed per-drone tracks.
    pub confirmed_only: bool,
    /// With `confirmed_only`: a coasting per-drone track's predicted target (state `Lost`,
    /// its covariance widened by the localizer) is used too while it has missed at most
    /// this many frames (0 = never), so that one camera's missed detection does not lose
    /// the object at once.
    #[schemars(range(max = 1000))]
    pub coast_frames: u32,
    /// A detection Algorithm 1's cluster would absorb is split off as another person when
    /// its squared Mahalanobis distance to the kept detection (their covariances summed,
    /// `meas_sigma_m` squared added to each variance of both) is above this (0 = never,
    /// the paper; 9.21: 99 % for 2 degrees of freedom). Two people walking within
    /// `cluster_radius_m` of each other, each seen by another camera, stay two.
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub split_chi2: f64,
    /// Two objects of a timestep that Algorithm 1 left apart are joined into one when no
    /// drone saw both (their drones differ) and their squared Mahalanobis distance (their
    /// covariances summed, `meas_sigma_m` squared added to each variance of both) is at
    /// most this (0 = never, the paper; 9.21: 99 % for 2 degrees of freedom): one person
    /// whose views lie further apart than `cluster_radius_m` (a far or steep camera's
    /// larger localization error, or a cluster taken around another pair) is not counted
    /// twice. The nearest pairs are joined first; a joined object's position is the
    /// inverse-covariance fusion of the two with `fusion = "covariance"`, else that of the
    /// one with more views.
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub join_chi2: f64,
    /// What the live count counts.
    pub count: GlobalCount,
    /// Where a de-duplicated object's position comes from.
    pub fusion: GlobalFusion,
    /// Keep a global id through camera hand-over by the per-drone track ids that fed it.
    pub keep_ids_by_drone_tracks: bool,
    /// A detection Algorithm 1 removed is kept as an object of its own when its per-drone
    /// track fed another global track than the detection kept in its cluster (two people
    /// within the radius, each camera seeing one).
    pub restore_by_drone_tracks: bool,
    /// A track whose position no reporting camera sees is held (it does not age), not
    /// deleted.
    pub hold_out_of_view: bool,
    /// How fast the gate of a held track widens while it is held (walking speed), m/s.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub held_gate_mps: f64,
    /// A track held longer than this is deleted after all (it may have left the area
    /// where no camera looks, or the drone that saw it fell silent), s.
    #[schemars(range(min = 0.0, max = 86_400.0))]
    pub hold_max_s: f64,
    /// With `count = "confirmed"`: a coasting track beside a matched one is not taken for
    /// its duplicate when the two were matched side by side (two objects in one step) in
    /// `min_hits` steps.
    pub keep_side_by_side: bool,
    /// Margin inside the image border within which a camera counts as seeing a point,
    /// pixels.
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub view_margin_px: f64,
    /// Multi-view evidence ([`crate::evidence`]): an object inside several cameras'
    /// footprints but reported by one of them only, and still, is held back from the count.
    pub multi_view_evidence: bool,
    /// ... once it was so for this long, s.
    #[schemars(range(min = 0.0, max = 86_400.0))]
    pub evidence_after_s: f64,
    /// ... unless it went this far from where it was first seen (walked), m.
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub evidence_move_m: f64,
    /// ... no faster than this on average (faster is a jump, not a walk), m/s.
    #[schemars(range(min = 0.01, max = 1000.0))]
    pub evidence_max_speed_mps: f64,
    /// A track born where a held-back one stood within this long is held back at once, s.
    #[schemars(range(min = 0.0, max = 86_400.0))]
    pub evidence_memory_s: f64,
    /// Appearance ([`crate::appearance`]): the per-drone tracks' re-id embeddings
    /// (`drone/{d}/track_embeddings`) as an extra cost in Algorithm 1's clusters and the
    /// world association. Targets without one are unaffected.
    pub appearance: bool,
    /// ... cost per unit of cosine distance, in the gating distance's units (metres, or
    /// squared Mahalanobis).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub appearance_weight: f64,
    /// ... largest cosine distance (0..2) of two appearances of one object: a pair beyond
    /// it is forbidden, and a detection beyond it from every kept one of its Algorithm 1
    /// cluster is another object.
    #[schemars(range(min = 0.0, max = 2.0))]
    pub appearance_gate: f64,
}

impl Default for GlobalConfig {
    fn default() -> Self {
        Self {
            cluster_radius_m: 2.0,
            gating: GlobalGating::Euclidean,
            gate_m: 2.0,
            gate_chi2: 9.21,
            max_age: 10,
            min_hits: 3,
            accel_sigma: 1.0,
            meas_sigma_m: 0.3,
            step_timeout_ms: 100,
            drone_timeout_ms: 1000,
            confirmed_only: false,
            coast_frames: 0,
            split_chi2: 0.0,
            join_chi2: 0.0,
            count: GlobalCount::Reported,
            fusion: GlobalFusion::Select,
            keep_ids_by_drone_tracks: false,
            restore_by_drone_tracks: false,
            hold_out_of_view: false,
            held_gate_mps: 1.5,
            hold_max_s: 30.0,
            keep_side_by_side: false,
            view_margin_px: 10.0,
            multi_view_evidence: false,
            evidence_after_s: 2.0,
            evidence_move_m: 1.5,
            evidence_max_speed_mps: 3.0,
            evidence_memory_s: 30.0,
            appearance: false,
            appearance_weight: 4.0,
            appearance_gate: 0.5,
        }
    }
}

const MS: u64 = 1_000_000;

impl GlobalConfig {
    /// Whether the world tracker remembers which per-drone tracks fed which global track:
    /// both keeping ids through hand-over and restoring absorbed detections use them.
    pub fn keep_links(&self) -> bool {
        self.keep_ids_by_drone_tracks || self.restore_by_drone_tracks
    }

    /// [`Self::step_timeout_ms`] in ns.
    pub fn step_timeout_ns(&self) -> u64 {
        self.step_timeout_ms * MS
    }

    /// [`Self::drone_timeout_ms`] in ns.
    pub fn drone_timeout_ns(&self) -> u64 {
        self.drone_timeout_ms * MS
    }
}

impl Section for GlobalConfig {
    const NAME: &'static str = "global";

    fn validate(&self, _: &DeploymentConfig) -> Result<(), (String, String)> {
        in_range(
            "drone_timeout_ms",
            self.drone_timeout_ms as f64,
            self.step_timeout_ms as f64,
            3_600_000.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn section(text: &str) -> Result<GlobalConfig, ipc_types::config::ConfigError> {
        DeploymentConfig::parse(text, "t.toml")?.section::<GlobalConfig>()
    }

    #[test]
    fn global_section_defaults_and_ranges() {
        let c = section(MINIMAL).unwrap();
        assert_eq!(c, GlobalConfig::default());
        assert_eq!(c.cluster_radius_m, 2.0);
        let text = format!(
            "[global]\ncluster_radius_m = 1.5\ngating = \"mahalanobis\"\nfusion = \"covariance\"\n\
             count = \"confirmed\"\nhold_out_of_view = true\nappearance = true\n\
             appearance_gate = 0.4\n{MINIMAL}"
        );
        let c = section(&text).unwrap();
        assert_eq!(c.cluster_radius_m, 1.5);
        assert_eq!(c.gating, GlobalGating::Mahalanobis);
        assert_eq!(c.fusion, GlobalFusion::Covariance);
        assert_eq!(c.count, GlobalCount::Confirmed);
        assert!(c.hold_out_of_view);
        assert!(c.appearance && !GlobalConfig::default().appearance);
        assert_eq!(c.appearance_gate, 0.4);
        for (line, key) in [
            ("min_hits = 0", "global.min_hits"),
            ("gate_m = 0.0", "global.gate_m"),
            ("cluster_radius_m = -1.0", "global.cluster_radius_m"),
            ("drone_timeout_ms = 10", "global.drone_timeout_ms"),
            ("appearance_gate = 2.5", "global.appearance_gate"),
            ("appearance_weight = -1.0", "global.appearance_weight"),
        ] {
            let text = format!("[global]\n{line}\n{MINIMAL}");
            let e = section(&text).unwrap_err();
            assert_eq!(e.key, key, "{line}");
            assert!(e.problem.contains("out of range"), "{e}");
        }
        let text = format!("[global]\nradius = 2.0\n{MINIMAL}");
        let e = section(&text).unwrap_err();
        assert!(e.to_string().starts_with("t.toml:2:"), "{e}");
        assert!(e.problem.contains("radius"), "{e}");
    }

    #[test]
    fn what_is_derived_from_the_section() {
        let c = GlobalConfig {
            step_timeout_ms: 40,
            drone_timeout_ms: 900,
            ..GlobalConfig::default()
        };
        assert_eq!(
            (c.step_timeout_ns(), c.drone_timeout_ns()),
            (40_000_000, 900_000_000)
        );
        assert!(!c.keep_links());
        let ids = GlobalConfig {
            keep_ids_by_drone_tracks: true,
            ..c
        };
        let restore = GlobalConfig {
            restore_by_drone_tracks: true,
            ..c
        };
        assert!(ids.keep_links() && restore.keep_links());
    }
}
