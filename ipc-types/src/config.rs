//! The deployment config (one TOML file, `configs/default.toml`) and its loader, shared by
//! every service. Unknown keys are refused; values are range-checked; an error names the
//! file, the key and the problem in one line.

use std::path::Path;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::section::check::{finite, in_range};
use crate::section::check_ranges;

use crate::camera::{CameraInfo, CameraMount};
use crate::messages::MAX_DRONES;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeploymentConfig {
    #[serde(default)]
    pub fabric: FabricConfig,
    /// Camera of every drone that does not set its own.
    #[serde(default)]
    pub camera: CameraConfig,
    #[serde(rename = "drone")]
    pub drones: Vec<DroneConfig>,
    #[serde(default, rename = "ingest")]
    _ingest: serde::de::IgnoredAny,
    /// `[sim]`: the simulator's section (`sim::SimConfig`).
    #[serde(default, rename = "sim")]
    _sim: serde::de::IgnoredAny,
    /// `[detector]`: the detector crate's section (`detector::DetectorConfig`).
    #[serde(default, rename = "detector")]
    _detector: serde::de::IgnoredAny,
    /// `[embedder]`: the embedder crate's section (`embedder::EmbedderConfig`).
    #[serde(default, rename = "embedder")]
    _embedder: serde::de::IgnoredAny,
    /// `[localizer]`: the localizer crate's section (`localizer::Settings`).
    #[serde(default, rename = "localizer")]
    _localizer: serde::de::IgnoredAny,
    /// `[guidance]`: the guidance crate's section (`guidance::GuidanceConfig`).
    #[serde(default, rename = "guidance")]
    _guidance: serde::de::IgnoredAny,
    /// `[global]`: the global tracker's section (`global_tracker::GlobalConfig`).
    #[serde(default, rename = "global")]
    _global: serde::de::IgnoredAny,
    /// `[console]`: the operator console's section (`skyweave_console::ConsoleConfig`).
    #[serde(default, rename = "console")]
    _console: serde::de::IgnoredAny,
    /// `[gateway]`: the gateway's section (`gateway::GatewayConfig`).
    #[serde(default, rename = "gateway")]
    _gateway: serde::de::IgnoredAny,
    /// Processes `skyweave up` starts, in order.
    #[serde(default, rename = "service")]
    pub services: Vec<ServiceConfig>,
    /// The text it was parsed from, for [`DeploymentConfig::section`].
    #[serde(skip)]
    source: Source,
}

/// A config's file name and text.
#[derive(Debug, Clone, Default)]
struct Source {
    file: String,
    text: std::sync::Arc<str>,
}

/// Sizing of the shared-memory services and the pace of the fabric.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct FabricConfig {
    /// Frames per second each drone publishes.
    #[schemars(range(min = 0.1, max = 1000.0))]
    pub rate_hz: f64,
    /// Most subscribers of one drone's frame topic (detector, recorder, probe, viewer).
    #[schemars(range(min = 1, max = 16))]
    pub frame_subscribers: usize,
    /// Frames queued for a subscriber; when full the oldest is overwritten (a stale frame
    /// dropped for a newer one, counted by the receiver as a sequence gap). 1 = newest only.
    #[schemars(range(min = 1, max = 16))]
    pub frame_buffer: usize,
    /// Most subscribers of any other topic.
    #[schemars(range(min = 1, max = 64))]
    pub message_subscribers: usize,
    /// Messages a subscriber of any other topic may hold queued.
    #[schemars(range(min = 1, max = 256))]
    pub message_buffer: usize,
    /// Most publishers of one topic (a restarted service briefly overlaps its dead self).
    #[schemars(range(min = 1, max = 16))]
    pub publishers: usize,
    /// Most iceoryx2 nodes (processes) on one service.
    #[schemars(range(min = 2, max = 1024))]
    pub nodes: usize,
    /// Interval of health heartbeats, ms.
    #[schemars(range(min = 10, max = 60_000))]
    pub health_interval_ms: u64,
    /// /dev/shm the fabric may use, MiB (a 64 MB /dev/shm is common on small ground PCs);
    /// a config whose services could outgrow it is refused at load.
    pub shm_budget_mib: u64,
}

/// Units (health topics) the budget allows for: ingest, detector, global tracker, probe and
/// supervisor, plus tracker, localizer, guidance and MAVLink bridge per drone.
const FIXED_UNITS: usize = 5;
const UNITS_PER_DRONE: usize = 4;

impl FabricConfig {
    /// Samples one publisher of a topic preallocates (iceoryx2's rule: every subscriber's
    /// buffer and borrowed samples, the history, and the publisher's own loans).
    fn samples(subscribers: usize, buffer: usize, history: usize, loans: usize) -> u64 {
        (subscribers * (buffer + crate::ports::BORROWED) + history + loans) as u64
    }

    /// Upper bound of the /dev/shm the fabric's data segments reach when every sample of
    /// every pool is in use, for drones with frames of `frame_bytes` each.
    pub fn shm_estimate(&self, frame_bytes: &[usize]) -> u64 {
        use std::mem::size_of;
        let per_msg = |size: usize| {
            Self::samples(self.message_subscribers, self.message_buffer, 0, 2) * size as u64
        };
        let frames: u64 = frame_bytes
            .iter()
            .map(|&b| Self::samples(self.frame_subscribers, self.frame_buffer, 0, 1) * b as u64)
            .sum();
        let per_drone = per_msg(size_of::<crate::Detections>())
            + per_msg(size_of::<crate::Embeddings>())
            + per_msg(size_of::<crate::Tracks>())
            + per_msg(size_of::<crate::TrackEmbeddings>())
            + per_msg(size_of::<crate::Targets>())
            + per_msg(size_of::<crate::GuidanceCommand>())
            + Self::samples(self.message_subscribers, 2, 1, 2)
                * (size_of::<crate::TargetSelection>() + size_of::<crate::DronePose>()) as u64;
        let health =
            Self::samples(self.message_subscribers, 2, 1, 2) * size_of::<crate::Health>() as u64;
        let n = frame_bytes.len();
        frames
            + n as u64 * per_drone
            + per_msg(size_of::<crate::GlobalTracks>())
            + per_msg(size_of::<crate::SimTruth>())
            + (FIXED_UNITS + UNITS_PER_DRONE * n) as u64 * health
    }
}

impl Default for FabricConfig {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            frame_subscribers: 4,
            frame_buffer: 1,
            message_subscribers: 6,
            message_buffer: 4,
            publishers: 2,
            nodes: 32,
            health_interval_ms: 500,
            shm_budget_mib: 64,
        }
    }
}

/// A drone's camera: image size, intrinsics and how it is mounted.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width, pixels.
    #[schemars(range(min = 16, max = 8192))]
    pub width: u32,
    /// Image height, pixels.
    #[schemars(range(min = 16, max = 8192))]
    pub height: u32,
    /// Horizontal field of view, degrees, used when `fx` is not given.
    #[schemars(range(min = 1.0, max = 170.0))]
    pub hfov_deg: f64,
    /// Focal length along x, pixels (not given: from `hfov_deg`).
    #[schemars(range(min = 1.0, max = 1e6))]
    pub fx: Option<f64>,
    /// Focal length along y, pixels (not given: `fx`).
    #[schemars(range(min = 1.0, max = 1e6))]
    pub fy: Option<f64>,
    /// Principal point x, pixels, 0 to `width` (not given: the image centre).
    pub cx: Option<f64>,
    /// Principal point y, pixels, 0 to `height` (not given: the image centre).
    pub cy: Option<f64>,
    /// Angle between the optical axis and straight down, degrees (0 = nadir, 90 = horizon).
    #[schemars(range(min = 0.0, max = 89.0))]
    pub off_nadir_deg: f64,
    /// How the camera is carried.
    pub mount: CameraMount,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 360,
            hfov_deg: 90.0,
            fx: None,
            fy: None,
            cx: None,
            cy: None,
            off_nadir_deg: 53.2392,
            mount: CameraMount::Gimbal,
        }
    }
}

impl CameraConfig {
    pub fn info(&self) -> CameraInfo {
        let mut info = CameraInfo::from_hfov(
            self.width,
            self.height,
            self.hfov_deg.to_radians(),
            self.off_nadir_deg.to_radians(),
        );
        if let Some(fx) = self.fx {
            info.fx = fx;
            info.fy = fx;
        }
        if let Some(fy) = self.fy {
            info.fy = fy;
        }
        if let Some(cx) = self.cx {
            info.cx = cx;
        }
        if let Some(cy) = self.cy {
            info.cy = cy;
        }
        info.mount = self.mount as u32;
        info
    }

    pub fn frame_bytes(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }
}

/// One drone of the deployment: `[[drone]]`.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DroneConfig {
    /// The drone's id, 0 to 15, unique; its topics are `skyweave/drone/{id}/...`.
    pub id: u32,
    /// Start position, ENU metres; the altitude (the third) above 0.5 m.
    pub start: [f64; 3],
    /// Start heading, degrees counter-clockwise from +x (ENU east).
    #[serde(default)]
    pub yaw_deg: f64,
    /// The scripted flight path the simulated drone flies when guidance does not steer it.
    #[serde(default)]
    pub path: PathConfig,
    /// Replaces the top-level `[camera]` for this drone.
    pub camera: Option<CameraConfig>,
    /// The drone's autopilot link, for `skyweave-mavlink --drone D`.
    pub mavlink: Option<MavlinkConfig>,
}

/// One drone's MAVLink link (`[drone.mavlink]`): where its autopilot listens, and whom the
/// bridge speaks as. Command-line flags of `skyweave-mavlink` override each key.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MavlinkConfig {
    /// Autopilot endpoint the bridge sends to, `HOST:PORT`.
    pub udp: String,
    /// Local address the bridge receives on (the autopilot answers to where the bridge
    /// sends from).
    #[serde(default = "MavlinkConfig::default_bind")]
    pub bind: String,
    /// MAVLink system id of the autopilot.
    #[serde(default = "MavlinkConfig::one")]
    pub target_system: u8,
    /// MAVLink component id of the autopilot.
    #[serde(default = "MavlinkConfig::one")]
    pub target_component: u8,
    /// Where the autopilot's local NED origin (its EKF origin) lies in the world, ENU m.
    #[serde(default)]
    pub local_origin: [f64; 3],
}

impl MavlinkConfig {
    /// The port PX4 and ArduPilot send to a ground station by default.
    pub fn default_bind() -> String {
        "0.0.0.0:14550".into()
    }

    fn one() -> u8 {
        1
    }
}

/// A scripted flight path (`[drone.path]`, its `kind` picks one).
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema, PartialEq, Default)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum PathConfig {
    /// Stay at the start position.
    #[default]
    Hover,
    /// Circle `center` at `radius`; `speed` m/s along the circle; the drone faces the centre
    /// when `look_at_center`, else along its path.
    Orbit {
        /// Centre of the circle, ENU x, y metres.
        center: [f64; 2],
        /// Radius, m (0.1 to 10 000).
        radius: f64,
        /// Speed along the circle, m/s (0 to 50).
        speed: f64,
        /// Fly clockwise seen from above.
        #[serde(default)]
        clockwise: bool,
        /// Face the centre (else along the path).
        #[serde(default = "yes")]
        look_at_center: bool,
    },
    /// Fly through `points` (ENU x, y, z) at `speed`, back to the first when `cyclic`.
    Waypoints {
        /// ENU x, y, z of each waypoint, m; at least one, each above 0.5 m.
        points: Vec<[f64; 3]>,
        /// Speed, m/s (0.01 to 50).
        speed: f64,
        /// Back to the first point after the last.
        #[serde(default = "yes")]
        cyclic: bool,
    },
    /// Back-and-forth sweep of the rectangle `origin` + `size` with lanes `spacing` apart.
    Lawnmower {
        /// Corner of the rectangle, ENU x, y metres.
        origin: [f64; 2],
        /// Extent of the rectangle along x and y, m (each 0.1 to 10 000).
        size: [f64; 2],
        /// Distance between lanes, m (0.1 to 10 000).
        spacing: f64,
        /// Speed, m/s (0.01 to 50).
        speed: f64,
    },
}

fn yes() -> bool {
    true
}

/// When `skyweave up` restarts a child (the systemd `Restart=` values it mirrors).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, JsonSchema, PartialEq, Eq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never restarted.
    No,
    /// Restarted when it exits with a status other than 0, or is killed by a signal.
    #[default]
    OnFailure,
    /// Restarted whenever it exits.
    Always,
}

/// A process `skyweave up` starts: `[[service]]`.
#[derive(Debug, Clone, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ServiceConfig {
    /// Unit name, also the health topic (`skyweave/health/{name}`).
    pub name: String,
    /// Program; a bare name is looked up beside the `skyweave` binary, then on PATH.
    pub program: String,
    /// Its command-line arguments.
    #[serde(default)]
    pub args: Vec<String>,
    /// When it is restarted (systemd's `Restart=`).
    #[serde(default)]
    pub restart: RestartPolicy,
    /// First restart delay, s; doubles on each quick failure.
    #[serde(default = "default_restart_sec")]
    #[schemars(range(min = 0.0, max = 600.0))]
    pub restart_sec: f64,
    /// At most this many starts within `start_limit_interval_sec`, then the unit is failed.
    #[serde(default = "default_burst")]
    #[schemars(range(min = 1))]
    pub start_limit_burst: u32,
    /// The window of `start_limit_burst`, s.
    #[serde(default = "default_interval")]
    #[schemars(range(min = 0.0, max = 3600.0))]
    pub start_limit_interval_sec: f64,
    /// Watchdog, s: a service whose event loop sends no `WATCHDOG=1` for this long after it
    /// was ready is killed and restarted (systemd's `WatchdogSec=`, mirrored by
    /// `skyweave up`); 0 turns it off.
    #[serde(default = "default_watchdog")]
    #[schemars(range(min = 0.0, max = 3600.0))]
    pub watchdog_sec: f64,
    /// Scheduling priority, -20 (first) to 19 (last), 0 by default: systemd's `Nice=`,
    /// applied by `skyweave up` to the process it starts. When the cores are full, a unit
    /// 5 above another gets about a third of its share of the CPU. A value below 0 needs
    /// CAP_SYS_NICE (root). The shipped deployment keeps every unit at 0: deferring the
    /// console, the probe and guidance measured worse (docs/src/performance.md, "Soak").
    #[serde(default)]
    #[schemars(range(min = -20, max = 19))]
    pub nice: i32,
}

fn default_restart_sec() -> f64 {
    0.2
}
fn default_burst() -> u32 {
    5
}
fn default_interval() -> f64 {
    10.0
}
/// The units' `WatchdogSec=3s`.
fn default_watchdog() -> f64 {
    3.0
}

/// A config that cannot be used: which file, which key, what is wrong.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{file}: {key}: {problem}")]
pub struct ConfigError {
    pub file: String,
    pub key: String,
    pub problem: String,
}

/// The text of the file at `path` and the name errors give it (its path), or an error naming
/// the file.
pub fn read_text(path: &Path) -> Result<(String, String), ConfigError> {
    let file = path.display().to_string();
    match std::fs::read_to_string(path) {
        Ok(text) => Ok((text, file)),
        Err(e) => Err(ConfigError {
            file,
            key: "-".into(),
            problem: format!("cannot read: {e}"),
        }),
    }
}

impl DeploymentConfig {
    /// Reads, parses and validates `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let (text, file) = read_text(path)?;
        Self::parse(&text, &file)
    }

    /// Parses and validates TOML text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let mut cfg: DeploymentConfig =
            toml::from_str(text).map_err(|e| toml_error(text, file, &e))?;
        cfg.validate().map_err(|(key, problem)| ConfigError {
            file: file.to_string(),
            key,
            problem,
        })?;
        cfg.source = Source {
            file: file.to_string(),
            text: text.into(),
        };
        Ok(cfg)
    }

    /// The section `T` of this deployment (its defaults where the file has no such table),
    /// parsed from the same text with the same errors: `file:line:col` for what does not
    /// parse or an unknown key, `section.key` for what [`crate::Section::validate`] refuses.
    pub fn section<T: crate::Section>(&self) -> Result<T, ConfigError> {
        let text = &self.source.text;
        let file = &self.source.file;
        let only: crate::section::Only<T> =
            toml::from_str(text).map_err(|e| toml_error(text, file, &e))?;
        let section = only.0.unwrap_or_default();
        crate::section::check_ranges("", &section)
            .and_then(|()| section.validate(self))
            .map_err(|(key, problem)| ConfigError {
                file: file.clone(),
                key: format!("{}.{key}", T::NAME),
                problem,
            })?;
        Ok(section)
    }

    /// The camera of drone `id` (its own, or the top-level default).
    pub fn camera_of<'a>(&'a self, drone: &'a DroneConfig) -> &'a CameraConfig {
        drone.camera.as_ref().unwrap_or(&self.camera)
    }

    pub fn drone(&self, id: u32) -> Option<&DroneConfig> {
        self.drones.iter().find(|d| d.id == id)
    }

    /// Largest frame of any drone, bytes (sizes the frame services).
    pub fn max_frame_bytes(&self) -> usize {
        self.drones
            .iter()
            .map(|d| self.camera_of(d).frame_bytes())
            .max()
            .unwrap_or(0)
    }

    /// The core's checks, in order: `[fabric]`, `[camera]` and the drones, the shared-memory
    /// budget, the services. (Each section's own checks are its [`crate::Section::validate`].)
    fn validate(&self) -> Result<(), (String, String)> {
        check_ranges("fabric", &self.fabric)?;
        self.validate_drones()?;
        self.validate_shm_budget()?;
        self.validate_services()
    }

    fn validate_drones(&self) -> Result<(), (String, String)> {
        check_ranges("camera", &self.camera)?;
        validate_camera("camera", &self.camera)?;
        if self.drones.is_empty() {
            return Err(("drone".into(), "at least one [[drone]] is needed".into()));
        }
        if self.drones.len() > MAX_DRONES {
            return Err((
                "drone".into(),
                format!("{} drones, at most {MAX_DRONES}", self.drones.len()),
            ));
        }
        for (i, d) in self.drones.iter().enumerate() {
            self.validate_drone(i, d)?;
        }
        Ok(())
    }

    fn validate_drone(&self, i: usize, d: &DroneConfig) -> Result<(), (String, String)> {
        let key = format!("drone[{i}]");
        check_ranges(&key, d)?;
        if d.id as usize >= MAX_DRONES {
            return Err((
                format!("{key}.id"),
                format!("{} is out of range 0..{MAX_DRONES}", d.id),
            ));
        }
        if self.drones[..i].iter().any(|o| o.id == d.id) {
            return Err((
                format!("{key}.id"),
                format!("drone id {} is used twice", d.id),
            ));
        }
        for (j, v) in d.start.iter().enumerate() {
            finite(&format!("{key}.start[{j}]"), *v)?;
        }
        if d.start[2] <= 0.5 {
            return Err((
                format!("{key}.start[2]"),
                format!("altitude {} m must be above 0.5 m", d.start[2]),
            ));
        }
        finite(&format!("{key}.yaw_deg"), d.yaw_deg)?;
        if let Some(c) = &d.camera {
            check_ranges(&format!("{key}.camera"), c)?;
            validate_camera(&format!("{key}.camera"), c)?;
        }
        validate_path(&format!("{key}.path"), &d.path)?;
        if let Some(m) = &d.mavlink {
            if m.udp.trim().is_empty() {
                return Err((format!("{key}.mavlink.udp"), "must be HOST:PORT".into()));
            }
            for (j, v) in m.local_origin.iter().enumerate() {
                finite(&format!("{key}.mavlink.local_origin[{j}]"), *v)?;
            }
        }
        Ok(())
    }

    /// Every drone's services fit `fabric.shm_budget_mib`.
    fn validate_shm_budget(&self) -> Result<(), (String, String)> {
        let f = &self.fabric;
        let frames: Vec<usize> = self
            .drones
            .iter()
            .map(|d| self.camera_of(d).frame_bytes())
            .collect();
        let need = f.shm_estimate(&frames);
        if need > f.shm_budget_mib << 20 {
            return Err((
                "fabric.shm_budget_mib".into(),
                format!(
                    "{} drones' services can take {:.1} MiB of /dev/shm, over the budget of {} MiB \
                     (lower fabric.frame_subscribers, frame_buffer or message_buffer, or raise the budget)",
                    frames.len(),
                    need as f64 / (1u64 << 20) as f64,
                    f.shm_budget_mib
                ),
            ));
        }
        Ok(())
    }

    fn validate_services(&self) -> Result<(), (String, String)> {
        for (i, s) in self.services.iter().enumerate() {
            let key = format!("service[{i}]");
            if s.name.is_empty()
                || !s
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                return Err((
                    format!("{key}.name"),
                    format!("{:?} must be letters, digits, '-' or '_'", s.name),
                ));
            }
            if self.services[..i].iter().any(|o| o.name == s.name) {
                return Err((format!("{key}.name"), format!("{:?} is used twice", s.name)));
            }
            if s.program.is_empty() {
                return Err((format!("{key}.program"), "must not be empty".into()));
            }
            check_ranges(&key, s)?;
        }
        Ok(())
    }
}

/// What the schema's ranges ([`check_ranges`]) cannot say: the principal point inside the
/// image.
fn validate_camera(key: &str, c: &CameraConfig) -> Result<(), (String, String)> {
    if let Some(cx) = c.cx {
        in_range(&format!("{key}.cx"), cx, 0.0, c.width as f64)?;
    }
    if let Some(cy) = c.cy {
        in_range(&format!("{key}.cy"), cy, 0.0, c.height as f64)?;
    }
    Ok(())
}

fn validate_path(key: &str, p: &PathConfig) -> Result<(), (String, String)> {
    match p {
        PathConfig::Hover => Ok(()),
        PathConfig::Orbit {
            center,
            radius,
            speed,
            ..
        } => {
            finite(&format!("{key}.center[0]"), center[0])?;
            finite(&format!("{key}.center[1]"), center[1])?;
            in_range(&format!("{key}.radius"), *radius, 0.1, 10_000.0)?;
            in_range(&format!("{key}.speed"), *speed, 0.0, 50.0)
        }
        PathConfig::Waypoints { points, speed, .. } => {
            if points.is_empty() {
                return Err((format!("{key}.points"), "needs at least one point".into()));
            }
            for (i, p) in points.iter().enumerate() {
                for (j, v) in p.iter().enumerate() {
                    finite(&format!("{key}.points[{i}][{j}]"), *v)?;
                }
                if p[2] <= 0.5 {
                    return Err((
                        format!("{key}.points[{i}][2]"),
                        format!("altitude {} m must be above 0.5 m", p[2]),
                    ));
                }
            }
            in_range(&format!("{key}.speed"), *speed, 0.01, 50.0)
        }
        PathConfig::Lawnmower {
            origin,
            size,
            spacing,
            speed,
        } => {
            finite(&format!("{key}.origin[0]"), origin[0])?;
            finite(&format!("{key}.origin[1]"), origin[1])?;
            in_range(&format!("{key}.size[0]"), size[0], 0.1, 10_000.0)?;
            in_range(&format!("{key}.size[1]"), size[1], 0.1, 10_000.0)?;
            in_range(&format!("{key}.spacing"), *spacing, 0.1, 10_000.0)?;
            in_range(&format!("{key}.speed"), *speed, 0.01, 50.0)
        }
    }
}

/// A TOML error as one line: `file:line:col`, the key on that line, the problem.
/// A TOML parse error of `text` (read from `file`) as one line: the file with the line and
/// column, the key of that line, the problem. For other TOML files of the project too.
pub fn toml_error(text: &str, file: &str, e: &toml::de::Error) -> ConfigError {
    let (line, col) = e.span().map(|s| line_col(text, s.start)).unwrap_or((0, 0));
    ConfigError {
        file: format!("{file}:{line}:{col}"),
        key: key_at(text, e.span().map(|s| s.start)).unwrap_or_else(|| "-".into()),
        problem: e.message().trim().to_string(),
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before
        .rsplit('\n')
        .next()
        .map(|l| l.chars().count())
        .unwrap_or(0)
        + 1;
    (line, col)
}

/// The key on the line where a parse error points, for the one-line message.
fn key_at(text: &str, offset: Option<usize>) -> Option<String> {
    let offset = offset?.min(text.len());
    let start = text[..offset].rfind('\n').map(|i| i + 1).unwrap_or(0);
    let line = text[start..].lines().next()?;
    let key = line
        .split('=')
        .next()?
        .trim()
        .trim_matches(|c| c == '[' || c == ']');
    (!key.is_empty()).then(|| key.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";

    #[test]
    fn minimal_config_gets_defaults() {
        let c = DeploymentConfig::parse(MINIMAL, "t.toml").unwrap();
        assert_eq!(c.fabric.rate_hz, 30.0);
        assert_eq!(c.camera.width, 640);
        assert_eq!(c.drones[0].path, PathConfig::Hover);
    }

    #[test]
    fn unknown_key_is_named_with_file_and_line() {
        let text = format!("{MINIMAL}colour = 3\n");
        let e = DeploymentConfig::parse(&text, "t.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("t.toml:4:"), "{msg}");
        assert!(msg.contains("colour"), "{msg}");
    }

    #[test]
    fn out_of_range_value_is_named() {
        let text = format!("[camera]\noff_nadir_deg = 95.0\n{MINIMAL}");
        let e = DeploymentConfig::parse(&text, "t.toml").unwrap_err();
        assert_eq!(e.key, "camera.off_nadir_deg");
        assert!(e.problem.contains("out of range"), "{e}");
    }

    #[test]
    fn duplicate_drone_ids_are_refused() {
        let text = format!("{MINIMAL}{MINIMAL}");
        let e = DeploymentConfig::parse(&text, "t.toml").unwrap_err();
        assert_eq!(e.key, "drone[1].id");
    }

    #[test]
    fn four_default_drones_fit_the_default_budget_and_sixteen_do_not() {
        let c = DeploymentConfig::parse(MINIMAL, "t.toml").unwrap();
        let four = c.fabric.shm_estimate(&[640 * 360 * 3; 4]);
        assert!(four < 64 << 20, "{four}");
        let mut text = String::from("[fabric]\nframe_buffer = 4\n");
        for i in 0..8 {
            text.push_str(&format!("[[drone]]\nid = {i}\nstart = [0.0, 0.0, 20.0]\n"));
        }
        let e = DeploymentConfig::parse(&text, "t.toml").unwrap_err();
        assert_eq!(e.key, "fabric.shm_budget_mib", "{e}");
    }

    #[test]
    fn four_drones_with_embeddings_fit_the_default_budget() {
        // The embeddings and track-embeddings topics (issue 16) are in the estimate: four
        // default drones fit 64 MiB with them. The embedder is a thread of the detector's
        // process; as a service of its own it would take a fifth frame subscriber, at least
        // one more frame sample per drone.
        let mut c = DeploymentConfig::parse(MINIMAL, "t.toml").unwrap();
        let frame = 640 * 360 * 3;
        let four = c.fabric.shm_estimate(&[frame; 4]);
        let emb = FabricConfig::samples(6, 4, 0, 2) * size_of::<crate::Embeddings>() as u64;
        let track_emb =
            FabricConfig::samples(6, 4, 0, 2) * size_of::<crate::TrackEmbeddings>() as u64;
        assert!(four < 64 << 20, "{four}");
        assert!(emb > 0 && 4 * emb < 8 << 20, "{emb}");
        assert!(track_emb > 0 && 4 * track_emb < 2 << 20, "{track_emb}");
        c.fabric.frame_subscribers = 5;
        let five = c.fabric.shm_estimate(&[frame; 4]);
        assert!(five >= four + 4 * frame as u64, "{four} -> {five}");
    }

    #[test]
    fn intrinsics_override_hfov() {
        let text = format!("[camera]\nfx = 400.0\ncy = 170.0\n{MINIMAL}");
        let c = DeploymentConfig::parse(&text, "t.toml").unwrap();
        let info = c.camera.info();
        assert_eq!(
            (info.fx, info.fy, info.cx, info.cy),
            (400.0, 400.0, 320.0, 170.0)
        );
    }
}
