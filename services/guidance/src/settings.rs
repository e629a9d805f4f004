//! The `[guidance]` section of the deployment config, read straight into what
//! [`crate::Guidance`] uses: `cfg.section::<guidance::GuidanceConfig>()`.

use ipc_types::DeploymentConfig;
use ipc_types::section::{Section, check};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How guidance smooths its commands over the previous ones (the paper: "smoothed
/// considering their previous values", to spare Deep SORT abrupt camera motion).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum GuidanceSmoothing {
    /// Exponential, time constant `smoothing_tau_s` (independent of the frame rate).
    #[default]
    Exponential,
    /// Mean of the last `smoothing_window` commands.
    MovingAverage,
    /// Each command as it is computed.
    None,
}

/// Per-drone guidance: box centre -> velocity and yaw-rate commands (the paper's
/// equations 13 and 14), hold and search.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GuidanceConfig {
    /// Forward speed per unit of vertical box offset (eq. 13's `vel`, offset / half
    /// height), m/s. A box below the image centre is nearer than the aim point: back off.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub gain_forward: f64,
    /// Sideways speed per unit of horizontal box offset (offset / half width), m/s.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub gain_lateral: f64,
    /// Yaw rate per unit of horizontal box offset (eq. 14), rad/s.
    #[schemars(range(min = 0.0, max = 20.0))]
    pub gain_yaw: f64,
    /// How commands are smoothed over the previous ones.
    pub smoothing: GuidanceSmoothing,
    /// Time constant of `smoothing = "exponential"`, s.
    #[schemars(range(min = 0.0, max = 60.0))]
    pub smoothing_tau_s: f64,
    /// Commands averaged by `smoothing = "moving_average"`.
    #[schemars(range(min = 1, max = 1000))]
    pub smoothing_window: usize,
    /// Horizontal speed limit of a command, m/s.
    #[schemars(range(min = 0.0, max = 50.0))]
    pub max_speed: f64,
    /// Vertical speed limit, m/s.
    #[schemars(range(min = 0.0, max = 20.0))]
    pub max_climb: f64,
    /// Yaw-rate limit, rad/s.
    #[schemars(range(min = 0.0, max = 10.0))]
    pub max_yaw_rate: f64,
    /// Altitude to hold, ENU metres; not given: the altitude of the first pose guidance
    /// sees (the paper keeps the altitude constant).
    #[schemars(range(min = 1.0, max = 10_000.0))]
    pub altitude_m: Option<f64>,
    /// Climb rate per metre of altitude error, 1/s.
    #[schemars(range(min = 0.0, max = 10.0))]
    pub altitude_gain: f64,
    /// After the followed target is lost for good, hold position this long before
    /// searching again, s. Long enough for a walker hidden behind a tree to come out
    /// (several seconds at the default 53 degree view from 15 m, more than the tracker's
    /// max-age of 2 s), so the hold, not the search, finds them again.
    #[schemars(range(min = 0.0, max = 3600.0))]
    pub hold_s: f64,
    /// Area of the search pattern's random waypoints: ENU `[x_min, y_min, x_max, y_max]`, m.
    pub search_area: [f64; 4],
    /// Search flight speed, m/s.
    #[schemars(range(min = 0.0, max = 50.0))]
    pub search_speed: f64,
    /// A search waypoint this close counts as reached, m.
    #[schemars(range(min = 0.1, max = 1000.0))]
    pub waypoint_radius_m: f64,
    /// Seed of the search waypoints (combined with the drone id).
    pub seed: u64,
    /// Rate of the check for missing input, Hz.
    #[schemars(range(min = 0.1, max = 1000.0))]
    pub rate_hz: f64,
    /// With no `tracks` message for this long, guidance commands a hold (it will not fly
    /// on without perception), ms. Shorter than `sim.command_timeout_ms` (after which the
    /// simulated drone would fly back to its path), longer than a slow detector's frame
    /// interval on a loaded ground PC.
    #[schemars(range(min = 1, max = 60_000))]
    pub input_timeout_ms: u64,
}

impl Default for GuidanceConfig {
    fn default() -> Self {
        Self {
            gain_forward: 4.0,
            gain_lateral: 2.0,
            gain_yaw: 0.8,
            smoothing: GuidanceSmoothing::Exponential,
            smoothing_tau_s: 0.3,
            smoothing_window: 5,
            max_speed: 4.0,
            max_climb: 1.0,
            max_yaw_rate: 0.8,
            altitude_m: None,
            altitude_gain: 0.5,
            hold_s: 10.0,
            search_area: [-20.0, -20.0, 20.0, 20.0],
            search_speed: 2.0,
            waypoint_radius_m: 2.0,
            seed: 1,
            rate_hz: 10.0,
            input_timeout_ms: 800,
        }
    }
}

impl Section for GuidanceConfig {
    const NAME: &'static str = "guidance";

    fn validate(&self, _: &DeploymentConfig) -> Result<(), (String, String)> {
        let [x0, y0, x1, y1] = self.search_area;
        for (i, v) in self.search_area.iter().enumerate() {
            check::finite(&format!("search_area[{i}]"), *v)?;
        }
        if !(x1 > x0 && y1 > y0) {
            return Err((
                "search_area".into(),
                format!(
                    "[{x0}, {y0}, {x1}, {y1}] is not [x_min, y_min, x_max, y_max] with max > min"
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn section(text: &str) -> Result<GuidanceConfig, ipc_types::config::ConfigError> {
        DeploymentConfig::parse(text, "t.toml")?.section::<GuidanceConfig>()
    }

    #[test]
    fn guidance_section_defaults_and_ranges() {
        let c = section(MINIMAL).unwrap();
        assert_eq!(c, GuidanceConfig::default());
        assert_eq!(c.altitude_m, None);
        let text = format!(
            "[guidance]\nsmoothing = \"moving_average\"\nsmoothing_window = 3\naltitude_m = 12.0\n\
             search_area = [-5.0, -6.0, 5.0, 6.0]\n{MINIMAL}"
        );
        let c = section(&text).unwrap();
        assert_eq!(c.smoothing, GuidanceSmoothing::MovingAverage);
        assert_eq!(c.smoothing_window, 3);
        assert_eq!(c.altitude_m, Some(12.0));
        assert_eq!(c.search_area, [-5.0, -6.0, 5.0, 6.0]);
        for (line, key) in [
            ("max_speed = -1.0", "guidance.max_speed"),
            ("smoothing_window = 0", "guidance.smoothing_window"),
            ("altitude_m = 0.2", "guidance.altitude_m"),
            (
                "search_area = [5.0, 0.0, -5.0, 10.0]",
                "guidance.search_area",
            ),
            (
                "search_area = [0.0, nan, 5.0, 10.0]",
                "guidance.search_area[1]",
            ),
            ("gain_yaw = nan", "guidance.gain_yaw"),
        ] {
            let text = format!("[guidance]\n{line}\n{MINIMAL}");
            let e = section(&text).unwrap_err();
            assert_eq!(e.key, key, "{line}");
        }
        let text = format!("[guidance]\nsmoothing = \"kalman\"\n{MINIMAL}");
        assert!(section(&text).is_err());
        let text = format!("[guidance]\ngain = 1.0\n{MINIMAL}");
        let e = section(&text).unwrap_err();
        assert!(e.problem.contains("gain"), "{e}");
    }
}
