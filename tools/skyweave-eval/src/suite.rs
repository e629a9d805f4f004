//! The scenario suite (`skyweave-eval suite`): a suite file states distributions of whole
//! scenes (drone height, off-nadir angle, formation, number of drones, people, movement,
//! walking speed, trees, ground, camera size, sun, area) and a seed; [`SuiteFile::scenes`]
//! draws its scenes from them, each a deployment config the in-process chain runs on
//! ([`crate::suite_run`]). The same file and seed always give the same scenes.
//!
//! A suite file (`configs/suites/dev.toml`):
//!
//! ```toml
//! [suite]
//! name = "dev"
//! seed = 1
//! scenes = 24
//! steps = 300
//! base = "../default.toml"   # [detector], [localizer], [global], [embedder] from here
//!
//! [draw]
//! height_m = [8.0, 40.0]
//! off_nadir_deg = [30.0, 70.0]
//! formations = ["corners", "line", "circle", "sides"]
//! drones = [1, 6]
//! people = [2, 25]
//! movements = ["random_walk", "cross_path", "groups", "straight_line", "static", "stop_and_go"]
//! speed_mps = [0.6, 1.8]
//! trees = [0, 20]
//! grounds = ["park", "field", "plaza"]
//! cameras = ["640x360", "1280x720"]
//! sun_elevation_deg = [25.0, 85.0]
//! area_half_m = [8.0, 18.0]
//! ```
//!
//! Ranges are `[low, high]`, both drawn uniformly (integers inclusive); lists are drawn from
//! with equal chances. Unknown keys, empty lists, inverted or out-of-bounds ranges and kinds
//! that do not exist are refused with the file and the key.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use ipc_types::config::{ConfigError, toml_error};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim::{ActorPattern, GroundStyle};

/// Horizontal field of view of every suite camera, degrees (the default camera's).
pub const HFOV_DEG: f64 = 90.0;

/// A suite file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SuiteFile {
    pub suite: SuiteSettings,
    pub draw: Draw,
    /// The file it was read from.
    #[serde(skip)]
    pub path: PathBuf,
}

/// `[suite]`: what is run.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SuiteSettings {
    /// Name of the suite: the scenes are `{name}-00`, `{name}-01`, ...
    pub name: String,
    /// Seed of the draws.
    pub seed: u64,
    /// Number of scenes.
    pub scenes: usize,
    /// Steps of each scene (global-tracker timesteps).
    pub steps: u64,
    /// Steps per second.
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// The deployment file whose `[detector]`, `[embedder]`, `[localizer]` and `[global]`
    /// every scene uses, relative to the suite file.
    pub base: PathBuf,
    /// The per-drone tracker preset (sort, paper, byte).
    #[serde(default = "default_preset")]
    pub tracker_preset: String,
}

fn default_rate() -> f64 {
    10.0
}

fn default_preset() -> String {
    "byte".into()
}

/// `[draw]`: the distributions the scenes are drawn from.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Draw {
    /// Drone height above the ground, m.
    pub height_m: [f64; 2],
    /// Camera angle off nadir, degrees.
    pub off_nadir_deg: [f64; 2],
    /// Where the drones stand around the area.
    pub formations: Vec<Formation>,
    /// Number of drones.
    pub drones: [usize; 2],
    /// Number of people.
    pub people: [usize; 2],
    /// How the people move.
    pub movements: Vec<ActorPattern>,
    /// Walking speeds, m/s: each scene draws a speed from this range and its people walk
    /// within 0.3 m/s of it.
    pub speed_mps: [f64; 2],
    /// Number of trees (occluders with their shadows).
    pub trees: [usize; 2],
    /// Ground kinds.
    pub grounds: Vec<GroundStyle>,
    /// Camera sizes, `"WIDTHxHEIGHT"`.
    pub cameras: Vec<CameraSize>,
    /// Sun elevation, degrees (the azimuth is drawn over the whole circle).
    pub sun_elevation_deg: [f64; 2],
    /// Half the side of the area people walk in (along x; along y 0.6 to 1 times it), m;
    /// shrunk where the drones cannot see it all, until they see [`MIN_SEEN`] of it.
    pub area_half_m: [f64; 2],
}

/// Where the drones stand, each looking at the area.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Formation {
    /// Toward the corners of the area (a fifth and sixth drone on the long sides).
    Corners,
    /// In a row along one side, all looking across.
    Line,
    /// Evenly around a circle.
    Circle,
    /// One drone per side (a fifth and sixth at corners).
    Sides,
}

impl Formation {
    pub fn name(self) -> &'static str {
        match self {
            Self::Corners => "corners",
            Self::Line => "line",
            Self::Circle => "circle",
            Self::Sides => "sides",
        }
    }
}

/// A camera size, `"WIDTHxHEIGHT"` in a suite file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(try_from = "String", into = "String")]
pub struct CameraSize {
    pub width: u32,
    pub height: u32,
}

impl TryFrom<String> for CameraSize {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        let bad = || format!("camera size {s:?} is not WIDTHxHEIGHT (as \"640x360\")");
        let (w, h) = s.split_once('x').ok_or_else(bad)?;
        let (width, height) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(format!(
                "camera size {s:?}: each side must be 16 to 4096 pixels"
            ));
        }
        Ok(Self { width, height })
    }
}

impl From<CameraSize> for String {
    fn from(c: CameraSize) -> String {
        format!("{}x{}", c.width, c.height)
    }
}

/// The name of a movement as suite files and configs write it.
pub fn movement_name(p: ActorPattern) -> &'static str {
    match p {
        ActorPattern::RandomWalk => "random_walk",
        ActorPattern::StraightLine => "straight_line",
        ActorPattern::CrossPath => "cross_path",
        ActorPattern::Static => "static",
        ActorPattern::Groups => "groups",
        ActorPattern::StopAndGo => "stop_and_go",
    }
}

/// The name of a ground as suite files and configs write it.
pub fn ground_name(g: GroundStyle) -> &'static str {
    match g {
        GroundStyle::Park => "park",
        GroundStyle::Plaza => "plaza",
        GroundStyle::Field => "field",
        GroundStyle::Randomized => "randomized",
    }
}

/// One drone of a scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SceneDrone {
    /// ENU metres; `z` is the height above the ground.
    pub start: [f64; 3],
    /// Heading of the camera, degrees counter-clockwise from +x.
    pub yaw_deg: f64,
}

/// One drawn scene.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scene {
    pub name: String,
    pub index: usize,
    /// Seed of the simulated world.
    pub sim_seed: u64,
    pub formation: Formation,
    pub height_m: f64,
    pub off_nadir_deg: f64,
    #[serde(serialize_with = "ser_movement")]
    pub movement: ActorPattern,
    pub people: usize,
    pub speed_mps: [f64; 2],
    pub trees: usize,
    #[serde(serialize_with = "ser_ground")]
    pub ground: GroundStyle,
    pub camera: CameraSize,
    pub sun_elevation_deg: f64,
    pub sun_azimuth_deg: f64,
    /// The area is `[-x, x] x [-y, y]`, m.
    pub half_extent: [f64; 2],
    pub drones: Vec<SceneDrone>,
}

fn ser_movement<S: serde::Serializer>(p: &ActorPattern, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(movement_name(*p))
}

fn ser_ground<S: serde::Serializer>(g: &GroundStyle, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(ground_name(*g))
}

/// Bounds a suite file's values must keep (beyond a range's own order).
struct Bounds;

impl Bounds {
    const HEIGHT_M: [f64; 2] = [2.0, 200.0];
    const OFF_NADIR_DEG: [f64; 2] = [0.0, 80.0];
    const DRONES: [usize; 2] = [1, 8];
    const PEOPLE: [usize; 2] = [0, 128];
    const SPEED_MPS: [f64; 2] = [0.0, 10.0];
    const TREES: [usize; 2] = [0, 64];
    const SUN_ELEVATION_DEG: [f64; 2] = [5.0, 90.0];
    const AREA_HALF_M: [f64; 2] = [2.0, 200.0];
}

impl SuiteFile {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let (text, file) = ipc_types::config::read_text(path)?;
        let mut s = Self::parse(&text, &file)?;
        s.path = path.to_path_buf();
        Ok(s)
    }

    /// Parses and checks a suite file's `text` (`file` names it in errors).
    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let s: SuiteFile = toml::from_str(text).map_err(|e| toml_error(text, file, &e))?;
        s.check().map_err(|(key, problem)| ConfigError {
            file: file.to_string(),
            key,
            problem,
        })?;
        Ok(s)
    }

    /// The base deployment file's path (relative to the suite file's folder).
    pub fn base_path(&self) -> PathBuf {
        match self.path.parent() {
            Some(dir) if self.suite.base.is_relative() => dir.join(&self.suite.base),
            _ => self.suite.base.clone(),
        }
    }

    /// The per-drone tracker preset.
    pub fn tracker_preset(&self) -> tracker::Preset {
        // Checked at load.
        self.suite
            .tracker_preset
            .parse()
            .unwrap_or(tracker::Preset::Byte)
    }

    fn check(&self) -> Result<(), (String, String)> {
        let s = &self.suite;
        let bad = |k: &str, p: String| Err((k.to_string(), p));
        if s.name.is_empty()
            || !s
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return bad(
                "suite.name",
                format!("{:?}: letters, digits, - and _ only, not empty", s.name),
            );
        }
        if !(1..=1000).contains(&s.scenes) {
            return bad("suite.scenes", format!("{} is outside [1, 1000]", s.scenes));
        }
        if !(1..=1_000_000).contains(&s.steps) {
            return bad(
                "suite.steps",
                format!("{} is outside [1, 1000000]", s.steps),
            );
        }
        if !(s.rate_hz >= 0.1 && s.rate_hz <= 1000.0) {
            return bad(
                "suite.rate_hz",
                format!("{} is outside [0.1, 1000]", s.rate_hz),
            );
        }
        match s.tracker_preset.parse::<tracker::Preset>() {
            Ok(tracker::Preset::DeepSort) => {
                return bad(
                    "suite.tracker_preset",
                    "deepsort needs appearance, which the suite does not run; sort, paper or byte"
                        .into(),
                );
            }
            Ok(_) => {}
            Err(e) => return bad("suite.tracker_preset", e),
        }
        let d = &self.draw;
        range_f("draw.height_m", d.height_m, Bounds::HEIGHT_M)?;
        range_f("draw.off_nadir_deg", d.off_nadir_deg, Bounds::OFF_NADIR_DEG)?;
        range_u("draw.drones", d.drones, Bounds::DRONES)?;
        range_u("draw.people", d.people, Bounds::PEOPLE)?;
        range_f("draw.speed_mps", d.speed_mps, Bounds::SPEED_MPS)?;
        range_u("draw.trees", d.trees, Bounds::TREES)?;
        range_f(
            "draw.sun_elevation_deg",
            d.sun_elevation_deg,
            Bounds::SUN_ELEVATION_DEG,
        )?;
        range_f("draw.area_half_m", d.area_half_m, Bounds::AREA_HALF_M)?;
        non_empty("draw.formations", d.formations.len())?;
        non_empty("draw.movements", d.movements.len())?;
        non_empty("draw.grounds", d.grounds.len())?;
        non_empty("draw.cameras", d.cameras.len())
    }

    /// The suite's scenes, drawn from its distributions and seed.
    pub fn scenes(&self) -> Vec<Scene> {
        (0..self.suite.scenes).map(|i| self.scene(i)).collect()
    }

    /// Scene `index`: its own RNG from the suite's seed and the index, so a scene does not
    /// change when the suite gets more scenes.
    pub fn scene(&self, index: usize) -> Scene {
        let seed = (self.suite.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15))
            ^ (index as u64).wrapping_add(0x5C3E_0001);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let d = &self.draw;
        let pick = |rng: &mut ChaCha8Rng, n: usize| rng.random_range(0..n);
        let uf = |rng: &mut ChaCha8Rng, r: [f64; 2]| match r[0] < r[1] {
            true => rng.random_range(r[0]..=r[1]),
            false => r[0],
        };
        let uu = |rng: &mut ChaCha8Rng, r: [usize; 2]| rng.random_range(r[0]..=r[1]);
        let formation = d.formations[pick(&mut rng, d.formations.len())];
        let movement = d.movements[pick(&mut rng, d.movements.len())];
        let ground = d.grounds[pick(&mut rng, d.grounds.len())];
        let camera = d.cameras[pick(&mut rng, d.cameras.len())];
        let drones = uu(&mut rng, d.drones);
        let people = uu(&mut rng, d.people);
        let trees = uu(&mut rng, d.trees);
        let height_m = uf(&mut rng, d.height_m);
        let off_nadir_deg = uf(&mut rng, d.off_nadir_deg);
        let speed = uf(&mut rng, d.speed_mps);
        let speed_mps = [
            (speed - 0.3).max(d.speed_mps[0]),
            (speed + 0.3).min(d.speed_mps[1]),
        ];
        let sun_elevation_deg = uf(&mut rng, d.sun_elevation_deg);
        let sun_azimuth_deg = rng.random_range(0.0..360.0);
        let mut hx = uf(&mut rng, d.area_half_m);
        let mut hy = hx * rng.random_range(0.6..=1.0);
        let phase = rng.random_range(0.0..std::f64::consts::TAU);
        let sim_seed = rng.random::<u32>() as u64;
        let reach = height_m * off_nadir_deg.to_radians().tan();
        let n = drones;
        let mut drones = place(formation, n, [hx, hy], height_m, reach, phase);
        // The drones watch the area: where they cannot see it all, it shrinks to what they
        // see (a count is of the people in the area, so a scene must be countable).
        while seen_share(&drones, camera, off_nadir_deg, [hx, hy]) < MIN_SEEN && hx > MIN_HALF_M {
            hx = (hx * 0.92).max(MIN_HALF_M);
            hy *= 0.92;
            drones = place(formation, n, [hx, hy], height_m, reach, phase);
        }
        Scene {
            name: format!("{}-{index:02}", self.suite.name),
            index,
            sim_seed,
            formation,
            height_m,
            off_nadir_deg,
            movement,
            people,
            speed_mps,
            trees,
            ground,
            camera,
            sun_elevation_deg,
            sun_azimuth_deg,
            half_extent: [hx, hy],
            drones,
        }
    }
}

fn range_f(key: &str, r: [f64; 2], b: [f64; 2]) -> Result<(), (String, String)> {
    if !(r[0].is_finite() && r[1].is_finite()) {
        return Err((key.into(), format!("{r:?} is not a pair of numbers")));
    }
    range(key, r, b)
}

fn range_u(key: &str, r: [usize; 2], b: [usize; 2]) -> Result<(), (String, String)> {
    range(key, r, b)
}

/// `r` is a range `[low, high]` inside the bounds `b`.
fn range<T: PartialOrd + std::fmt::Display>(
    key: &str,
    r: [T; 2],
    b: [T; 2],
) -> Result<(), (String, String)> {
    if r[0] > r[1] {
        return Err((
            key.into(),
            format!("[{}, {}] is inverted (low above high)", r[0], r[1]),
        ));
    }
    if r[0] < b[0] || r[1] > b[1] {
        return Err((
            key.into(),
            format!("[{}, {}] is outside [{}, {}]", r[0], r[1], b[0], b[1]),
        ));
    }
    Ok(())
}

fn non_empty(key: &str, n: usize) -> Result<(), (String, String)> {
    match n {
        0 => Err((key.into(), "is empty: list at least one".into())),
        _ => Ok(()),
    }
}

/// Where `n` drones of `formation` stand and look: each at height `h`, `reach` metres
/// (horizontally) from the point of the area its camera's axis meets, yawed toward it.
fn place(
    formation: Formation,
    n: usize,
    half: [f64; 2],
    h: f64,
    reach: f64,
    phase: f64,
) -> Vec<SceneDrone> {
    let [hx, hy] = half;
    let corner = (hy).atan2(hx);
    let pi = std::f64::consts::PI;
    let quarter = (phase / (pi / 2.0)).floor().rem_euclid(4.0) as u32;
    // Directions from the area's centre, and the point each camera looks at.
    let around =
        |dirs: &[f64]| -> Vec<(f64, [f64; 2])> { dirs.iter().map(|&a| (a, [0.0, 0.0])).collect() };
    let dirs: Vec<(f64, [f64; 2])> = match formation {
        Formation::Corners => {
            let all = [corner, pi - corner, pi + corner, -corner, 0.0, pi];
            around(&all[..n.min(6)])
                .into_iter()
                .chain((6..n).map(|k| (phase + k as f64, [0.0, 0.0])))
                .collect()
        }
        Formation::Sides => {
            let all = [0.0, pi / 2.0, pi, -pi / 2.0, corner, pi + corner];
            around(&all[..n.min(6)])
                .into_iter()
                .chain((6..n).map(|k| (phase + k as f64, [0.0, 0.0])))
                .collect()
        }
        Formation::Circle => (0..n)
            .map(|k| {
                (
                    phase + std::f64::consts::TAU * k as f64 / n as f64,
                    [0.0, 0.0],
                )
            })
            .collect(),
        Formation::Line => {
            // A row along one side of the area (the side drawn by the phase), each drone
            // looking across at its own point of the centre line, the points spread over
            // 80 % of the area's length that way.
            let along = match quarter % 2 {
                0 => hx,
                _ => hy,
            };
            let spacing = match n {
                1 => 0.0,
                _ => 1.6 * along / (n - 1) as f64,
            };
            (0..n)
                .map(|k| {
                    let x = (k as f64 - (n as f64 - 1.0) / 2.0) * spacing;
                    (-pi / 2.0, [x, 0.0])
                })
                .collect()
        }
    };
    let rot = match formation {
        Formation::Line => quarter as f64 * pi / 2.0,
        _ => 0.0,
    };
    let (rs, rc) = rot.sin_cos();
    let turn = |p: [f64; 2]| [rc * p[0] - rs * p[1], rs * p[0] + rc * p[1]];
    dirs.into_iter()
        .map(|(a, aim)| {
            let (s, c) = (a + rot).sin_cos();
            let aim = turn(aim);
            let (x, y) = (aim[0] + reach * c, aim[1] + reach * s);
            let yaw = (aim[1] - y).atan2(aim[0] - x).to_degrees();
            SceneDrone {
                start: [x, y, h],
                yaw_deg: yaw,
            }
        })
        .collect()
}

/// Share of the area a scene's cameras must see ([`Scene::seen_share`]).
pub const MIN_SEEN: f64 = 0.95;
/// The area shrinks to what the cameras see down to this half side at most, m.
pub const MIN_HALF_M: f64 = 2.0;
/// How far inside its image border a camera is taken to see a point, pixels.
pub const VIEW_MARGIN_PX: f64 = 10.0;

/// Share of the area `[-x, x] x [-y, y]` (a 21 x 21 grid of its points) that at least one
/// camera sees, [`VIEW_MARGIN_PX`] inside its image (trees and people aside).
fn seen_share(
    drones: &[SceneDrone],
    camera: CameraSize,
    off_nadir_deg: f64,
    half: [f64; 2],
) -> f64 {
    use ipc_types::camera::{CameraInfo, Pose};
    let cam = CameraInfo::from_hfov(
        camera.width,
        camera.height,
        HFOV_DEG.to_radians(),
        off_nadir_deg.to_radians(),
    );
    let poses: Vec<Pose> = drones
        .iter()
        .map(|d| Pose {
            x: d.start[0],
            y: d.start[1],
            z: d.start[2],
            yaw: d.yaw_deg.to_radians(),
            ..Pose::default()
        })
        .collect();
    const N: usize = 21;
    let at = |k: usize, h: f64| -h + 2.0 * h * k as f64 / (N - 1) as f64;
    let mut seen = 0;
    for i in 0..N {
        for j in 0..N {
            let (x, y) = (at(i, half[0]), at(j, half[1]));
            let sees = poses
                .iter()
                .any(|p| global_tracker::evidence::sees(p, &cam, VIEW_MARGIN_PX, 0.0, x, y));
            seen += usize::from(sees);
        }
    }
    seen as f64 / (N * N) as f64
}

impl Scene {
    /// Share of the scene's area its cameras see (at least [`MIN_SEEN`] unless the area
    /// is down to [`MIN_HALF_M`]).
    pub fn seen_share(&self) -> f64 {
        seen_share(
            &self.drones,
            self.camera,
            self.off_nadir_deg,
            self.half_extent,
        )
    }

    /// The point of the ground the axis of drone `k`'s camera meets.
    pub fn aim(&self, k: usize) -> [f64; 2] {
        let d = &self.drones[k];
        let reach = d.start[2] * self.off_nadir_deg.to_radians().tan();
        let (s, c) = d.yaw_deg.to_radians().sin_cos();
        [d.start[0] + reach * c, d.start[1] + reach * s]
    }

    /// The deployment config of the scene: its fabric (the suite's rate), camera, `[sim]`
    /// and drones, with `base`'s `[detector]`, `[embedder]`, `[localizer]` and `[global]`
    /// tables as they are written there.
    pub fn config_text(&self, rate_hz: f64, base: &toml::Table) -> String {
        let mut t = String::new();
        let _ = writeln!(t, "# scene {} of a skyweave-eval suite", self.name);
        let _ = writeln!(
            t,
            "[fabric]\nrate_hz = {rate_hz:?}\nshm_budget_mib = 1000000\n"
        );
        let _ = writeln!(
            t,
            "[camera]\nwidth = {}\nheight = {}\nhfov_deg = {HFOV_DEG:?}\noff_nadir_deg = {:?}\nmount = \"gimbal\"\n",
            self.camera.width, self.camera.height, self.off_nadir_deg
        );
        let _ = writeln!(
            t,
            "[sim]\nseed = {}\nhalf_extent = [{:?}, {:?}]\nactors = {}\npattern = \"{}\"\nactor_speed = [{:?}, {:?}]\ntrees = {}\nground = \"{}\"\nsun_elevation_deg = {:?}\nsun_azimuth_deg = {:?}\n",
            self.sim_seed,
            self.half_extent[0],
            self.half_extent[1],
            self.people,
            movement_name(self.movement),
            self.speed_mps[0],
            self.speed_mps[1],
            self.trees,
            ground_name(self.ground),
            self.sun_elevation_deg,
            self.sun_azimuth_deg,
        );
        for (id, d) in self.drones.iter().enumerate() {
            let _ = writeln!(
                t,
                "[[drone]]\nid = {id}\nstart = [{:?}, {:?}, {:?}]\nyaw_deg = {:?}\n",
                d.start[0], d.start[1], d.start[2], d.yaw_deg
            );
        }
        for name in BASE_SECTIONS {
            if let Some(toml::Value::Table(sec)) = base.get(name) {
                let mut one = toml::Table::new();
                one.insert(name.to_string(), toml::Value::Table(sec.clone()));
                if let Ok(s) = toml::to_string(&one) {
                    let _ = writeln!(t, "{s}");
                }
            }
        }
        t
    }
}

/// The sections every scene takes from the suite's base deployment file.
pub const BASE_SECTIONS: [&str; 4] = ["detector", "embedder", "localizer", "global"];

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
[suite]
name = "t"
seed = 7
scenes = 40
steps = 60
base = "../default.toml"

[draw]
height_m = [8.0, 40.0]
off_nadir_deg = [30.0, 70.0]
formations = ["corners", "line", "circle", "sides"]
drones = [1, 6]
people = [2, 25]
movements = ["random_walk", "cross_path", "groups", "straight_line", "static", "stop_and_go"]
speed_mps = [0.6, 1.8]
trees = [0, 20]
grounds = ["park", "field", "plaza"]
cameras = ["640x360", "1280x720"]
sun_elevation_deg = [25.0, 85.0]
area_half_m = [8.0, 18.0]
"#;

    #[test]
    fn the_same_file_draws_the_same_scenes_and_another_seed_others() {
        let a = SuiteFile::parse(FILE, "a.toml").unwrap().scenes();
        let b = SuiteFile::parse(FILE, "b.toml").unwrap().scenes();
        assert_eq!(a, b);
        let c = SuiteFile::parse(&FILE.replace("seed = 7", "seed = 8"), "c.toml")
            .unwrap()
            .scenes();
        assert_eq!(c.len(), 40);
        assert!(a.iter().zip(&c).all(|(a, c)| a.sim_seed != c.sim_seed));
        // A scene does not change when the suite grows.
        let d = SuiteFile::parse(&FILE.replace("scenes = 40", "scenes = 41"), "d.toml").unwrap();
        assert_eq!(d.scenes()[..40], a[..]);
    }

    #[test]
    fn every_drawn_scene_is_valid_and_the_draws_cover_their_kinds() {
        let s = SuiteFile::parse(&FILE.replace("scenes = 40", "scenes = 300"), "a.toml").unwrap();
        let scenes = s.scenes();
        let mut kinds = std::collections::BTreeSet::new();
        for sc in &scenes {
            let [hx, hy] = sc.half_extent;
            // Drawn from 8-18 m, shrunk to what the cameras see.
            assert!(
                (MIN_HALF_M..=18.0).contains(&hx) && hy <= hx && hy >= 0.6 * 0.92 * hx,
                "{sc:?}"
            );
            assert!(
                sc.seen_share() >= MIN_SEEN || hx <= MIN_HALF_M,
                "the cameras see {:.2} of the area: {sc:?}",
                sc.seen_share()
            );
            assert!((1..=6).contains(&sc.drones.len()) && (2..=25).contains(&sc.people));
            assert!(sc.speed_mps[0] <= sc.speed_mps[1] && sc.speed_mps[0] >= 0.6);
            for (k, d) in sc.drones.iter().enumerate() {
                assert!(
                    (8.0..=40.0).contains(&d.start[2]),
                    "above the ground: {sc:?}"
                );
                // The camera's axis meets the ground inside the area.
                let [x, y] = sc.aim(k);
                assert!(
                    x.abs() <= hx + 1e-6 && y.abs() <= hy + 1e-6,
                    "drone {k} aims at ({x}, {y}): {sc:?}"
                );
            }
            kinds.insert((sc.formation.name(), "f"));
            kinds.insert((movement_name(sc.movement), "m"));
            kinds.insert((ground_name(sc.ground), "g"));
        }
        assert_eq!(kinds.len(), 4 + 6 + 3, "{kinds:?}");
        assert!(
            scenes.iter().any(|s| s.camera.width == 1280)
                && scenes.iter().any(|s| s.camera.width == 640)
        );
    }

    #[test]
    fn a_scene_is_a_config_the_simulator_runs_with_its_people_inside_the_area() {
        let s = SuiteFile::parse(FILE, "a.toml").unwrap();
        let base: toml::Table =
            toml::from_str("[global]\nmax_age = 12\n[localizer]\nground_z = 0.0\n").unwrap();
        for sc in s.scenes().iter().take(12) {
            let text = sc.config_text(10.0, &base);
            let cfg = ipc_types::DeploymentConfig::parse(&text, &sc.name)
                .unwrap_or_else(|e| panic!("{e}\n{text}"));
            assert_eq!(cfg.drones.len(), sc.drones.len());
            let g: global_tracker::GlobalConfig = cfg.section().unwrap();
            assert_eq!(g.max_age, 12);
            let mut sim = sim::Simulator::new(&cfg).unwrap();
            let mut truth: Box<ipc_types::SimTruth> = Box::default();
            for _ in 0..50 {
                sim.step(0.1);
            }
            sim.fill_truth(&mut truth);
            assert_eq!(truth.actors.len(), sc.people);
            for a in truth.actors.iter() {
                assert!(a.x.abs() <= sc.half_extent[0] && a.y.abs() <= sc.half_extent[1]);
            }
        }
    }

    fn refused(text: &str) -> ConfigError {
        SuiteFile::parse(text, "s.toml").expect_err("refused")
    }

    #[test]
    fn a_bad_suite_file_is_refused_naming_the_file_and_the_key() {
        let e = refused(&FILE.replace("trees = [0, 20]", "trees = [0, 20]\nbushes = 3"));
        assert!(e.file.starts_with("s.toml:") && e.key == "bushes", "{e}");
        let e = refused(&FILE.replace("height_m = [8.0, 40.0]", "height_m = [40.0, 8.0]"));
        assert_eq!(
            (e.file.as_str(), e.key.as_str()),
            ("s.toml", "draw.height_m"),
            "{e}"
        );
        assert!(e.problem.contains("inverted"), "{e}");
        let e = refused(&FILE.replace(r#"grounds = ["park", "field", "plaza"]"#, "grounds = []"));
        assert_eq!(e.key, "draw.grounds", "{e}");
        let e = refused(&FILE.replace(r#""circle", "sides""#, r#""circle", "hexagon""#));
        assert!(
            e.key == "formations" && e.problem.contains("hexagon"),
            "{e}"
        );
        let e = refused(&FILE.replace(r#""1280x720""#, r#""1280by720""#));
        assert!(e.key == "cameras" && e.problem.contains("1280by720"), "{e}");
        let e = refused(&FILE.replace("drones = [1, 6]", "drones = [1, 60]"));
        assert!(
            e.key == "draw.drones" && e.problem.contains("outside"),
            "{e}"
        );
        let e = refused(&FILE.replace("steps = 60", "steps = 60\ntracker_preset = \"kalman\""));
        assert_eq!(e.key, "suite.tracker_preset", "{e}");
    }
}
