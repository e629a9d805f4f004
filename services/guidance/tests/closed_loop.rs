//! The closed loop in process, without IPC: the simulator (`configs/scenarios/
//! follow-walker.toml`), each step's truth boxes of the drone as its detections (the boxes
//! the dataset export labels: what the detector is trained to find), the tracker library
//! (SORT with the paper's settings and re-acquisition, headless: the first confirmed
//! track), the guidance library, and the command applied to the simulated drone.

use ipc_types::{
    BoxPx, DeploymentConfig, Detection, Detections, GuidanceCommand, GuidanceMode, Origin,
    TargetSelection, Tracks,
};
use nalgebra::Point3;
use sim::{RenderStyle, SimConfig, Simulator};
use tracker::{DroneTracker, FollowMode, Preset, ServiceSettings};

const SCENARIO: &str = "configs/scenarios/follow-walker.toml";
const BASE_NS: u64 = 1_000_000_000;

fn scenario() -> DeploymentConfig {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(SCENARIO);
    DeploymentConfig::load(&path).expect("scenario config")
}

/// Where one actor was in one frame.
#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    /// The centre of its figure (half its height above its feet) projects into the frame:
    /// the camera keeps it in view, whether or not a tree hides it.
    in_frame: bool,
    /// Distance of that point from the image centre, pixels.
    off_centre_px: f64,
    /// Visible enough to be a detection (the dataset's label rule): then the distance of
    /// its visible box's centre from the image centre, pixels.
    visible_box_off_centre_px: Option<f64>,
}

#[derive(Debug, Default)]
struct Stats {
    frames: usize,
    in_frame: usize,
    visible: usize,
    box_off_centre_sum: f64,
    off_centre_sum: f64,
    modes: [usize; 3],
}

impl Stats {
    fn add(&mut self, s: Seen) {
        self.frames += 1;
        if let Some(d) = s.visible_box_off_centre_px {
            self.visible += 1;
            self.box_off_centre_sum += d;
        }
        if s.in_frame {
            self.in_frame += 1;
            self.off_centre_sum += s.off_centre_px;
        }
    }

    fn fraction(&self) -> f64 {
        self.in_frame as f64 / self.frames.max(1) as f64
    }

    fn mean_off_centre(&self) -> f64 {
        self.off_centre_sum / self.in_frame.max(1) as f64
    }

    fn line(&self, what: &str) -> String {
        format!(
            "{what}: in frame {}/{} frames ({:.1} %; visible, not hidden by trees: {:.1} %), \
             mean distance from the image centre of the figure's centre {:.1} px (in frame) \
             and of its box centre {:.1} px (visible), commands hold/follow/search {:?}",
            self.in_frame,
            self.frames,
            100.0 * self.fraction(),
            100.0 * self.visible as f64 / self.frames.max(1) as f64,
            self.mean_off_centre(),
            self.box_off_centre_sum / self.visible.max(1) as f64,
            self.modes
        )
    }
}

/// What steers the drone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Steer {
    Guidance,
    /// No commands: the drone flies its configured path.
    OwnPath,
    /// A zero-velocity command every frame: the drone hovers where it started.
    Hover,
}

/// The simulator, one drone's tracker and guidance, stepped together.
struct Loop {
    sim: Simulator,
    drone: u32,
    tracker: DroneTracker,
    guidance: guidance::Guidance,
    det: Box<Detections>,
    tracks: Box<Tracks>,
    cmd: Box<GuidanceCommand>,
    dt: f64,
    steer: Steer,
}

impl Loop {
    fn new(cfg: &DeploymentConfig, world: &SimConfig, steer: Steer) -> Self {
        let mut sim = Simulator::with_settings(cfg, world).expect("simulator");
        // Flat colours render faster; the truth boxes are the same.
        sim.set_render_style(RenderStyle::Keyed);
        let drone = sim.drone_id(0);
        let cam = sim.camera(0);
        let tracker = DroneTracker::new(ServiceSettings {
            drone,
            preset: Preset::Paper,
            follow: FollowMode::First,
            nominal_dt_s: 1.0 / cfg.fabric.rate_hz,
            frame_w: cam.width,
            frame_h: cam.height,
            started_ns: 0,
        });
        Self {
            sim,
            drone,
            tracker,
            guidance: guidance::Guidance::new(drone, &cfg.section().expect("[guidance]")),
            det: Box::default(),
            tracks: Box::default(),
            cmd: Box::default(),
            dt: 1.0 / cfg.fabric.rate_hz,
            steer,
        }
    }

    fn now_ns(&self) -> u64 {
        BASE_NS + (self.sim.sim_time() * 1e9).round() as u64
    }

    /// One frame: step the world, see, track, steer. Returns where each actor was in the
    /// frame (by actor id) and the command's mode.
    fn step(&mut self) -> (Vec<Seen>, Option<GuidanceMode>) {
        self.sim.step(self.dt);
        let cam = self.sim.camera(0);
        let (cx, cy) = (cam.width as f64 / 2.0, cam.height as f64 / 2.0);
        let pose = self.sim.drone_pose(0);
        let mut seen: Vec<Seen> = self
            .sim
            .world()
            .actors
            .iter()
            .map(|a| {
                let centre = Point3::new(a.pos[0], a.pos[1], a.height / 2.0);
                match cam.project(&pose, &centre) {
                    Some((u, v, _))
                        if (0.0..cam.width as f64).contains(&u)
                            && (0.0..cam.height as f64).contains(&v) =>
                    {
                        Seen {
                            in_frame: true,
                            off_centre_px: (u - cx).hypot(v - cy),
                            visible_box_off_centre_px: None,
                        }
                    }
                    _ => Seen::default(),
                }
            })
            .collect();
        self.det.origin = Origin {
            drone: self.drone,
            seq: self.sim.seq(),
            capture_ns: self.now_ns(),
            pose,
            camera: cam,
            ..Origin::default()
        };
        self.det.detections.clear();
        for b in self.sim.truth_boxes(0).expect("truth") {
            if !sim::dataset::labelled(b) {
                continue;
            }
            if let Some(s) = seen.get_mut(b.actor_id as usize) {
                let (u, v) = b.bbox.centre();
                s.visible_box_off_centre_px = Some((u as f64 - cx).hypot(v as f64 - cy));
            }
            self.det.detections.push(Detection {
                bbox: b.bbox,
                score: 0.9,
                class_id: 0,
            });
        }
        self.tracker
            .process(&self.det, &mut self.tracks)
            .expect("tracker takes the frame");
        let now = self.sim.sim_time();
        match self.steer {
            Steer::OwnPath => (seen, None),
            Steer::Hover => {
                self.sim
                    .apply_command(self.drone, 0.0, 0.0, 0.0, 0.0, now)
                    .expect("finite command");
                (seen, None)
            }
            Steer::Guidance => {
                let step = self
                    .guidance
                    .process(&self.tracks, &mut self.cmd)
                    .expect("guidance takes the tracks");
                let c = &self.cmd;
                self.sim
                    .apply_command(self.drone, c.vx, c.vy, c.vz, c.yaw_rate, now)
                    .expect("finite command");
                (seen, Some(step.mode))
            }
        }
    }

    /// The actor whose truth box overlaps track `id`'s box most in the last frame.
    fn actor_of_track(&mut self, id: u64) -> Option<u32> {
        let t = self.tracks.tracks.iter().find(|t| t.id == id)?.bbox;
        let boxes: Vec<(u32, BoxPx)> = self
            .sim
            .truth_boxes(0)
            .ok()?
            .iter()
            .map(|b| (b.actor_id, b.bbox))
            .collect();
        boxes
            .into_iter()
            .map(|(a, b)| (a, b.iou(&t)))
            .filter(|(_, iou)| *iou > 0.3)
            .max_by(|x, y| x.1.total_cmp(&y.1))
            .map(|(a, _)| a)
    }
}

fn run_walker(steer: Steer, seconds: f64) -> Stats {
    let cfg = scenario();
    let world: SimConfig = cfg.section().expect("[sim]");
    assert_eq!(world.actors, 1, "{SCENARIO}: one walker");
    let mut lp = Loop::new(&cfg, &world, steer);
    let frames = (seconds * cfg.fabric.rate_hz).round() as usize;
    let mut stats = Stats::default();
    for k in 0..frames {
        let (seen, mode) = lp.step();
        if k == 0 {
            assert!(
                seen[0].in_frame,
                "{SCENARIO}: the walker must be in view at the start (walker at {:?}, drone at {:?})",
                lp.sim.world().actors[0].pos,
                lp.sim.drone_pose(0)
            );
        }
        if let Some(m) = mode {
            stats.modes[m as usize] += 1;
        }
        stats.add(seen[0]);
    }
    stats
}

/// The figure: in headless mode, a drone follows a walking actor for 90 simulated
/// seconds and keeps it in frame in at least 95 % of the frames. The same scenario without
/// guidance (the drone flies its path) must lose the walker, or the figure says nothing.
#[test]
fn headless_guidance_keeps_a_walker_in_frame_for_90_seconds() {
    let guided = run_walker(Steer::Guidance, 90.0);
    let own_path = run_walker(Steer::OwnPath, 90.0);
    let hover = run_walker(Steer::Hover, 90.0);
    eprintln!("{}", guided.line("with guidance"));
    eprintln!("{}", own_path.line("without guidance, own path"));
    eprintln!("{}", hover.line("without guidance, hovering"));
    assert!(
        guided.fraction() >= 0.95,
        "{}",
        guided.line("with guidance")
    );
    assert!(
        own_path.fraction() < 0.5,
        "the scenario does not test guidance: {}",
        own_path.line("without guidance")
    );
    // Guidance centres the walker, where a hovering camera merely has it somewhere.
    assert!(
        guided.mean_off_centre() < 0.5 * hover.mean_off_centre(),
        "{}\n{}",
        guided.line("with guidance"),
        hover.line("hovering")
    );
}

/// Two walkers start side by side and walk apart (east and west). Headless guidance
/// follows the first confirmed; selecting the other one's track makes the drone follow
/// that one: it stays in frame and centred, and the first leaves the frame.
#[test]
fn selecting_the_other_track_switches_the_followed_walker() {
    let cfg = scenario();
    let world = SimConfig {
        actors: 2,
        trees: 0,
        ..cfg.section().expect("[sim]")
    };
    let mut lp = Loop::new(&cfg, &world, Steer::Guidance);
    // Deterministic walks: from 1.5 m apart in front of the camera, 30 m east and west.
    let pose = lp.sim.drone_pose(0);
    let cam = lp.sim.camera(0);
    let aim = cam
        .ground_point(&pose, cam.cx, cam.cy, 0.0)
        .expect("the camera looks at the ground");
    for (a, dir) in lp.sim.world_mut().actors.iter_mut().zip([-1.0, 1.0]) {
        let start = [aim.x + 0.75 * dir, aim.y];
        let end = [aim.x + 30.0 * dir, aim.y];
        a.pos = start;
        a.heading = if dir > 0.0 { 0.0 } else { std::f64::consts::PI };
        a.speed = 1.3;
        a.motion = sim::world::Motion::Cross {
            a: start,
            b: end,
            to_b: true,
        };
    }
    let rate = cfg.fabric.rate_hz;
    // Until the first track is confirmed and followed (a little after min_hits frames).
    let mut first = None;
    for _ in 0..(2.0 * rate) as usize {
        lp.step();
        let f = lp.tracks.follow;
        if f.followed_id != 0 {
            first = Some(f.followed_id);
        }
    }
    let first = first.expect("headless mode follows a confirmed track");
    let first_actor = lp
        .actor_of_track(first)
        .expect("followed track is an actor");
    let other_actor = 1 - first_actor;
    let ids: Vec<u64> = lp.tracks.tracks.iter().map(|t| t.id).collect();
    let other = ids
        .into_iter()
        .find(|&id| id != first && lp.actor_of_track(id) == Some(other_actor))
        .expect("the other walker has a track");
    lp.tracker
        .select(&TargetSelection {
            drone: lp.drone,
            _reserved: 0,
            track_id: other,
            time_ns: lp.now_ns(),
        })
        .expect("selection taken");
    // Let the drone turn to the other walker, then watch 20 s.
    for _ in 0..(5.0 * rate) as usize {
        lp.step();
    }
    let mut followed = Stats::default();
    let mut left_behind = Stats::default();
    for _ in 0..(20.0 * rate) as usize {
        let (seen, _) = lp.step();
        followed.add(seen[other_actor as usize]);
        left_behind.add(seen[first_actor as usize]);
        assert_eq!(lp.cmd.target_id, other, "commands name the selected track");
    }
    eprintln!("{}", followed.line("selected walker"));
    eprintln!("{}", left_behind.line("first walker"));
    assert!(followed.fraction() >= 0.95, "{}", followed.line("selected"));
    assert!(
        followed.mean_off_centre() < 90.0,
        "{}",
        followed.line("selected")
    );
    assert!(
        left_behind.fraction() < 0.5,
        "{}",
        left_behind.line("first")
    );
}

/// The paper's search: the drone starts looking away from the walker, flies to random
/// waypoints until the tracker confirms a track, then follows it.
#[test]
fn search_finds_a_walker_out_of_view_and_follows_it() {
    let mut cfg = scenario();
    // Facing south, away from the walker 20 m to the north.
    cfg.drones[0].yaw_deg = -90.0;
    cfg.drones[0].path = ipc_types::config::PathConfig::Hover;
    let mut lp = Loop::new(&cfg, &cfg.section().expect("[sim]"), Steer::Guidance);
    let rate = cfg.fabric.rate_hz;
    let mut found_at = None;
    let mut modes = Vec::new();
    for k in 0..(60.0 * rate) as usize {
        let (seen, mode) = lp.step();
        if k == 0 {
            assert!(!seen[0].in_frame, "the walker must start out of view");
        }
        modes.push(mode);
        if mode == Some(GuidanceMode::Follow) {
            found_at = Some(k);
            break;
        }
    }
    let found_at = found_at.expect("the search finds the walker within 60 s");
    assert!(
        modes[..found_at].contains(&Some(GuidanceMode::Search)),
        "it searched before following"
    );
    let mut after = Stats::default();
    for _ in 0..(20.0 * rate) as usize {
        let (seen, mode) = lp.step();
        if let Some(m) = mode {
            after.modes[m as usize] += 1;
        }
        after.add(seen[0]);
    }
    eprintln!(
        "found after {:.1} s of search; then {}",
        found_at as f64 / rate,
        after.line("following")
    );
    assert!(after.fraction() >= 0.95, "{}", after.line("following"));
}
