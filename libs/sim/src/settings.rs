//! The `[sim]` section of the deployment file: the simulated world (area, actors, trees,
//! ground), its light, and how the simulated drones respond to guidance commands. The
//! simulator runs on this section as it is deserialised; what it derives (the light, the
//! command timeout in seconds) are methods or are computed where they are used.

use ipc_types::messages::MAX_ACTORS;
use ipc_types::section::check::{finite, in_range};
use ipc_types::{DeploymentConfig, Section};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How simulated actors walk (the paper's scenario patterns).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum ActorPattern {
    /// Each walks to random points of the area, one after another.
    #[default]
    RandomWalk,
    /// Side by side in a line, all walking the same way.
    StraightLine,
    /// Toward the centre from around the area, across it and back.
    CrossPath,
    /// Standing still.
    Static,
    /// In groups of two to four walking together, each group a random walk and its
    /// members side by side or one behind the other about a metre apart.
    Groups,
    /// Random walks that stop: each walks for 2-8 s, then stands for 1-5 s, and again.
    StopAndGo,
}

/// Kind of ground texture; each seed varies the layout.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum GroundStyle {
    /// Grass with a road and gravel paths.
    #[default]
    Park,
    /// Paving with planters and a road (a background never used for training).
    Plaza,
    /// Dry field with dirt tracks.
    Field,
    /// Domain-randomised ground for detector training: each seed draws its own palette,
    /// noise scales, periodic pattern (none, stripes, grid or bricks, any period and
    /// angle), patches and roads, so a detector trained on it learns people rather than
    /// the look of a few grounds.
    Randomized,
}

/// The simulated world: `[sim]`.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of the world: the people's starts and walks, the trees, the ground's layout.
    pub seed: u64,
    /// The world is `[-x, x] x [-y, y]` metres around the origin.
    #[schemars(inner(range(min = 1.0, max = 10_000.0)))]
    pub half_extent: [f64; 2],
    /// Number of people walking.
    #[schemars(range(max = 128))]
    pub actors: usize,
    /// How they walk.
    pub pattern: ActorPattern,
    /// Walking speed range `[slowest, fastest]`, m/s; each person walks at a speed drawn
    /// from it (the second not below the first).
    #[schemars(inner(range(min = 0.0, max = 20.0)))]
    pub actor_speed: [f64; 2],
    /// Number of trees (occluders, with their shadows).
    #[schemars(range(max = 256))]
    pub trees: usize,
    /// Kind of ground texture.
    pub ground: GroundStyle,
    /// Sun elevation above the horizon, degrees (shading and shadow length).
    #[schemars(range(min = 5.0, max = 90.0))]
    pub sun_elevation_deg: f64,
    /// Sun azimuth, degrees counter-clockwise from +x.
    pub sun_azimuth_deg: f64,
    /// Overall light level (1 = noon).
    #[schemars(range(min = 0.1, max = 2.0))]
    pub brightness: f64,
    /// Drone response to guidance commands.
    pub dynamics: DynamicsConfig,
    /// A drone with no command for this long goes back to its scripted path, ms.
    pub command_timeout_ms: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 42,
            half_extent: [25.0, 25.0],
            actors: 6,
            pattern: ActorPattern::RandomWalk,
            actor_speed: [0.8, 1.6],
            trees: 8,
            ground: GroundStyle::Park,
            sun_elevation_deg: 55.0,
            sun_azimuth_deg: 135.0,
            brightness: 1.0,
            dynamics: DynamicsConfig::default(),
            command_timeout_ms: 1000,
        }
    }
}

impl SimConfig {
    /// [`command_timeout_ms`](Self::command_timeout_ms) in seconds.
    pub fn command_timeout_s(&self) -> f64 {
        self.command_timeout_ms as f64 / 1000.0
    }
}

/// First-order response of a simulated drone to velocity and yaw-rate set-points.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsConfig {
    /// Time constant of the velocity response, s.
    #[schemars(range(min = 0.0, max = 10.0))]
    pub tau_s: f64,
    /// Horizontal speed limit, m/s.
    #[schemars(range(min = 0.0, max = 50.0))]
    pub max_speed: f64,
    /// Vertical speed limit, m/s.
    #[schemars(range(min = 0.0, max = 20.0))]
    pub max_climb: f64,
    /// Yaw-rate limit, rad/s.
    #[schemars(range(min = 0.0, max = 10.0))]
    pub max_yaw_rate: f64,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        Self {
            tau_s: 0.4,
            max_speed: 6.0,
            max_climb: 2.0,
            max_yaw_rate: 1.2,
        }
    }
}

impl Section for SimConfig {
    const NAME: &'static str = "sim";

    fn validate(&self, _: &DeploymentConfig) -> Result<(), (String, String)> {
        // The schema's range of `actors` is MAX_ACTORS written out (a literal there).
        const _: () = assert!(MAX_ACTORS == 128);
        in_range(
            "actor_speed[1]",
            self.actor_speed[1],
            self.actor_speed[0],
            20.0,
        )?;
        finite("sun_azimuth_deg", self.sun_azimuth_deg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DRONE: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    fn read(extra: &str) -> Result<SimConfig, ipc_types::config::ConfigError> {
        DeploymentConfig::parse(&format!("{DRONE}{extra}"), "t.toml")?.section()
    }

    #[test]
    fn minimal_config_gets_defaults() {
        let s = read("").expect("defaults");
        assert_eq!(s.actors, 6);
        assert_eq!(
            (s.pattern, s.ground),
            (ActorPattern::RandomWalk, GroundStyle::Park)
        );
        assert_eq!(s.command_timeout_s(), 1.0);
    }

    #[test]
    fn values_are_read_and_ranges_named_sim_key() {
        let s = read("[sim]\nseed = 9\npattern = \"cross_path\"\n[sim.dynamics]\ntau_s = 0.2\n")
            .expect("parses");
        assert_eq!(
            (s.seed, s.pattern, s.dynamics.tau_s),
            (9, ActorPattern::CrossPath, 0.2)
        );
        let e = read("[sim]\nactors = 100000\n").unwrap_err();
        assert_eq!(e.key, "sim.actors", "{e}");
        assert!(e.problem.contains("out of range"), "{e}");
        let e = read("[sim]\nactor_speed = [1.0, 0.5]\n").unwrap_err();
        assert_eq!(e.key, "sim.actor_speed[1]", "{e}");
        let e = read("[sim.dynamics]\nmax_yaw_rate = 11.0\n").unwrap_err();
        assert_eq!(e.key, "sim.dynamics.max_yaw_rate", "{e}");
        let e = read("[sim]\nbrightnes = 1.0\n").unwrap_err();
        assert!(e.to_string().starts_with("t.toml:5:"), "{e}");
    }
}
