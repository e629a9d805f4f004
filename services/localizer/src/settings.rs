//! The `[localizer]` section of the deployment config, read straight into what
//! [`crate::localize_pixel`] uses: `cfg.section::<localizer::Settings>()`.

use ipc_types::DeploymentConfig;
use ipc_types::section::{Section, check};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The per-drone localizer (track box -> ground point in ENU).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Height of the ground plane the targets stand on, ENU metres.
    #[schemars(range(min = -1000.0, max = 10_000.0))]
    pub ground_z: f64,
    /// Standard deviation of the foot point in the image, pixels (box noise; u and v each).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub pixel_sigma_px: f64,
    /// Standard deviation of the camera height above the ground, metres.
    #[schemars(range(min = 0.0, max = 100.0))]
    pub altitude_sigma_m: f64,
    /// Rays meeting the ground further than this from its normal (90 = grazing) are
    /// refused as too oblique to trust, degrees.
    #[schemars(range(min = 1.0, max = 89.9))]
    pub max_incidence_deg: f64,
    /// Which pixel of a box stands for the target's feet ([`crate::foot_pixel`]).
    pub foot_point: FootPoint,
    /// A coasting track's target (its predicted box) is less sure by this much for every
    /// frame since its last match, metres (1 sigma: `k` frames add `(k * coast_sigma_m)^2`
    /// to each variance).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub coast_sigma_m: f64,
}

/// Which pixel of a target's box is taken as its foot point.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum FootPoint {
    /// The middle of the box's bottom edge (the paper's choice).
    BottomCentre,
    /// Where the image of the vertical through the box centre meets the box's bottom
    /// edge: a standing figure off the image centre of a tilted camera leans along the
    /// image of the vertical, so its feet are not below the box centre.
    #[default]
    VerticalAxis,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            ground_z: 0.0,
            pixel_sigma_px: 2.0,
            altitude_sigma_m: 0.3,
            max_incidence_deg: 85.0,
            foot_point: FootPoint::default(),
            coast_sigma_m: 0.15,
        }
    }
}

impl Settings {
    /// Largest accepted angle between a ray and the ground normal, radians.
    pub fn max_incidence_rad(&self) -> f64 {
        self.max_incidence_deg.to_radians()
    }
}

impl Section for Settings {
    const NAME: &'static str = "localizer";

    fn validate(&self, _: &DeploymentConfig) -> Result<(), (String, String)> {
        check::finite("ground_z", self.ground_z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn section(text: &str) -> Result<Settings, ipc_types::config::ConfigError> {
        DeploymentConfig::parse(text, "t.toml")?.section::<Settings>()
    }

    #[test]
    fn localizer_section_defaults_and_ranges() {
        assert_eq!(section(MINIMAL).unwrap(), Settings::default());
        let text = format!("[localizer]\nground_z = 1.5\nmax_incidence_deg = 80.0\n{MINIMAL}");
        let c = section(&text).unwrap();
        assert_eq!((c.ground_z, c.max_incidence_deg), (1.5, 80.0));
        let text = format!("[localizer]\nmax_incidence_deg = 90.0\n{MINIMAL}");
        let e = section(&text).unwrap_err();
        assert_eq!(e.key, "localizer.max_incidence_deg");
        let text = format!("[localizer]\npixel_sigma_px = -1.0\n{MINIMAL}");
        let e = section(&text).unwrap_err();
        assert_eq!(e.key, "localizer.pixel_sigma_px");
        let text = format!("[localizer]\nground = 0.0\n{MINIMAL}");
        let e = section(&text).unwrap_err();
        assert!(e.problem.contains("ground"), "{e}");
        let text = format!("[localizer]\nfoot_point = \"bottom_centre\"\n{MINIMAL}");
        assert_eq!(section(&text).unwrap().foot_point, FootPoint::BottomCentre);
    }
}
