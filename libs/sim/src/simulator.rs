//! The simulator facade: world + drones + renderer, stepped together.

use ipc_types::Section;
use ipc_types::config::{ConfigError, DeploymentConfig};
use ipc_types::{ActorTruth, CameraInfo, DroneTruth, Pose, SimTruth, TruthBox};

use crate::flight::Drone;
use crate::ground::{Ground, Light};
use crate::render::{RenderError, RenderStyle, Renderer};
use crate::settings::SimConfig;
use crate::world::World;

/// Why the simulator cannot start or take an input.
#[derive(Debug, Clone, thiserror::Error)]
pub enum SimError {
    /// The deployment's `[sim]` section cannot be read.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A `[sim]` setting given to [`Simulator::with_settings`] is out of range.
    #[error("sim.{key}: {problem}")]
    Setting { key: String, problem: String },
    #[error("drone {drone}: camera is not valid ({info:?})")]
    InvalidCamera { drone: u32, info: Box<CameraInfo> },
    #[error("no drone has id {0}")]
    UnknownDrone(u32),
    #[error("drone {drone}: command is not finite ({v:?}, yaw rate {yaw_rate})")]
    NonFiniteCommand {
        drone: u32,
        v: [f64; 3],
        yaw_rate: f64,
    },
    #[error(transparent)]
    Render(#[from] RenderError),
}

/// Truth boxes of one drone, valid for one step.
#[derive(Debug, Clone, Default)]
struct TruthCache {
    seq: Option<u64>,
    boxes: Vec<TruthBox>,
}

/// The deterministic drone simulator: the same config and seed, stepped with the same
/// `dt`s and commands, gives byte-identical frames.
#[derive(Debug, Clone)]
pub struct Simulator {
    world: World,
    drones: Vec<Drone>,
    cameras: Vec<CameraInfo>,
    renderer: Renderer,
    truth: Vec<TruthCache>,
    /// Frame rendered only for truth when the caller did not render a drone this step.
    scratch: Vec<u8>,
    time: f64,
    seq: u64,
}

impl Simulator {
    /// The simulator of `cfg`: its drones and cameras, and its `[sim]` section.
    pub fn new(cfg: &DeploymentConfig) -> Result<Self, SimError> {
        Self::with_settings(cfg, &cfg.section::<SimConfig>()?)
    }

    /// The simulator of `cfg`'s drones and cameras in the world of `settings` (the `[sim]`
    /// section as read, or changed by the caller: a seed from the command line, a staged
    /// scene), range-checked as the section is.
    pub fn with_settings(cfg: &DeploymentConfig, settings: &SimConfig) -> Result<Self, SimError> {
        settings
            .validate(cfg)
            .map_err(|(key, problem)| SimError::Setting { key, problem })?;
        let mut cameras = Vec::with_capacity(cfg.drones.len());
        for d in &cfg.drones {
            let info = cfg.camera_of(d).info();
            if !info.is_valid() {
                return Err(SimError::InvalidCamera {
                    drone: d.id,
                    info: Box::new(info),
                });
            }
            cameras.push(info);
        }
        let drones = cfg
            .drones
            .iter()
            .map(|d| Drone::new(d, settings))
            .collect::<Vec<_>>();
        let light = Light::from_config(settings);
        let ground = Ground::new(settings, &light);
        Ok(Self {
            world: World::new(settings),
            truth: vec![TruthCache::default(); drones.len()],
            drones,
            cameras,
            renderer: Renderer::new(ground, light),
            scratch: Vec::new(),
            time: 0.0,
            seq: 0,
        })
    }

    /// Advances actors and drones by `dt_s` seconds (ignored unless finite and positive)
    /// and moves on to the next frame sequence number.
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        self.world.step(dt_s);
        for d in &mut self.drones {
            d.step(self.time, dt_s);
        }
        self.time += dt_s;
        self.seq += 1;
    }

    /// Simulated seconds since the start.
    pub fn sim_time(&self) -> f64 {
        self.time
    }

    /// Steps taken so far (the frame sequence number of what is rendered now).
    pub fn seq(&self) -> u64 {
        self.seq
    }

    pub fn drone_count(&self) -> usize {
        self.drones.len()
    }

    /// Drone id of drone index `i` (config order). Panics when `i >= drone_count()`.
    pub fn drone_id(&self, i: usize) -> u32 {
        self.drones[i].id
    }

    /// Index of drone `id`, if there is one.
    pub fn drone_index(&self, id: u32) -> Option<usize> {
        self.drones.iter().position(|d| d.id == id)
    }

    /// Pose of drone index `i` now. Panics when `i >= drone_count()`.
    pub fn drone_pose(&self, i: usize) -> Pose {
        self.drones[i].pose()
    }

    /// Velocity of drone index `i`, ENU m/s.
    pub fn drone_velocity(&self, i: usize) -> [f64; 3] {
        self.drones[i].vel
    }

    /// Yaw rate of drone index `i`, rad/s.
    pub fn drone_yaw_rate(&self, i: usize) -> f64 {
        self.drones[i].yaw_rate
    }

    /// Whether a guidance command steers drone index `i` now (else it flies its path).
    pub fn drone_commanded(&self, i: usize) -> bool {
        self.drones[i].commanded(self.time)
    }

    /// Camera of drone index `i`. Panics when `i >= drone_count()`.
    pub fn camera(&self, i: usize) -> CameraInfo {
        self.cameras[i]
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// The world, to stage scenes (tests, tools). Changing it invalidates cached truth.
    pub fn world_mut(&mut self) -> &mut World {
        self.truth.iter_mut().for_each(|t| t.seq = None);
        &mut self.world
    }

    /// Threads one `render_into` may use: 1 (default) or 2 (the ground pass is split
    /// between the caller and a scoped helper thread). Frames are identical either way.
    pub fn set_render_threads(&mut self, threads: usize) {
        self.renderer.set_threads(threads);
    }

    pub fn set_render_style(&mut self, style: RenderStyle) {
        self.renderer.set_style(style);
        self.truth.iter_mut().for_each(|t| t.seq = None);
    }

    /// Guidance set-point for drone `drone_id`: ENU velocity (m/s) and yaw rate (rad/s,
    /// CCW), arriving at sim time `now` (normally [`sim_time`](Self::sim_time)). Reached
    /// with the first-order response of `sim.dynamics`, clamped to its limits; after
    /// `sim.command_timeout_ms` without a command the drone flies back to its path.
    pub fn apply_command(
        &mut self,
        drone_id: u32,
        vx: f64,
        vy: f64,
        vz: f64,
        yaw_rate: f64,
        now: f64,
    ) -> Result<(), SimError> {
        let i = self
            .drone_index(drone_id)
            .ok_or(SimError::UnknownDrone(drone_id))?;
        if ![vx, vy, vz, yaw_rate, now].iter().all(|v| v.is_finite()) {
            return Err(SimError::NonFiniteCommand {
                drone: drone_id,
                v: [vx, vy, vz],
                yaw_rate,
            });
        }
        self.drones[i].command([vx, vy, vz], yaw_rate, now);
        Ok(())
    }

    /// Renders drone index `i`'s camera into `out` (RGB8, rows `stride` bytes apart, at
    /// least `stride * (height - 1) + width * 3` bytes), and keeps its truth boxes.
    pub fn render_into(&mut self, i: usize, out: &mut [u8], stride: usize) -> Result<(), SimError> {
        let (cam, pose) = match (self.cameras.get(i), self.drones.get(i)) {
            (Some(c), Some(d)) => (*c, d.pose()),
            _ => return Err(RenderError::NoSuchDrone(i).into()),
        };
        self.renderer
            .render(&self.world, &cam, &pose, out, stride)?;
        let t = &mut self.truth[i];
        t.seq = Some(self.seq);
        t.boxes.clear();
        t.boxes.extend_from_slice(self.renderer.boxes());
        Ok(())
    }

    /// Truth boxes of drone index `i` for the current step (rendering it into a scratch
    /// frame if it was not rendered this step).
    pub fn truth_boxes(&mut self, i: usize) -> Result<&[TruthBox], SimError> {
        if i >= self.drones.len() {
            return Err(RenderError::NoSuchDrone(i).into());
        }
        if self.truth[i].seq != Some(self.seq) {
            let cam = self.cameras[i];
            let stride = cam.width as usize * 3;
            let need = stride * cam.height as usize;
            let mut scratch = std::mem::take(&mut self.scratch);
            if scratch.len() < need {
                scratch.resize(need, 0);
            }
            let r = self.render_into(i, &mut scratch, stride);
            self.scratch = scratch;
            r?;
        }
        Ok(&self.truth[i].boxes)
    }

    /// Writes the ground truth of the current step into `out` in place: `seq`, `sim_time`,
    /// every actor, and per drone its pose and truth boxes (see
    /// [`Renderer::boxes`](crate::render::Renderer::boxes) for their exact meaning).
    /// `capture_ns` is left for the caller (it owns the clock). Infallible: cameras are
    /// checked in [`new`](Self::new); a drone whose truth could not be rendered (not
    /// expected) gets no boxes and a warning in the log.
    pub fn fill_truth(&mut self, out: &mut SimTruth) {
        out.seq = self.seq;
        out.sim_time = self.time;
        out.actors.clear();
        for a in &self.world.actors {
            out.actors.push(ActorTruth {
                id: a.id,
                _reserved: 0,
                x: a.pos[0],
                y: a.pos[1],
                vx: a.vel[0],
                vy: a.vel[1],
                height: a.height,
                width: a.width,
            });
        }
        out.drones.clear();
        for i in 0..self.drones.len() {
            let pose = self.drones[i].pose();
            let drone = self.drones[i].id;
            let mut dt = DroneTruth {
                drone,
                pose,
                ..DroneTruth::default()
            };
            match self.truth_boxes(i) {
                Ok(boxes) => {
                    for b in boxes {
                        dt.boxes.push(*b);
                    }
                }
                Err(e) => tracing::warn!("drone {drone}: no truth boxes: {e}"),
            }
            out.drones.push(dt);
        }
    }
}
