//! Per-drone guidance, free of IPC: from each `tracks` message (the tracker's follow state
//! and tracks) to one velocity and yaw-rate command in ENU.
//!
//! **The paper's equations 13-14** (Daramouskas et al. 2023, sec. 3.5): with `(u_c, v_c)`
//! the image centre and `(bu_c, bv_c)` the followed box's centre,
//! `vel_x = (bu_c - u_c) / u_c`, `vel_y = (bv_c - v_c) / v_c` and
//! `yaw = -vel_y / 10 + yaw`, smoothed over the previous values, at constant altitude. The
//! paper leaves the axes to its ROS set-up (its `vel_y`, which steers the yaw, is the
//! vertical image offset; with a camera looking forward, only the horizontal offset can
//! turn it toward a target on the left or right). Here the axes are tied to the shared
//! camera model (`ipc_types::camera`: the camera looks forward along the drone's yaw,
//! `off_nadir` below the horizon, image x to the drone's right, image y down and
//! *backwards*), and the unit test `command_signs_in_each_image_quadrant_...` checks each
//! sign by projecting the target again after the drone flew the command:
//! - [`box_offset`] is eq. 13: `ex = (bu - u_c) / u_c` (right positive) and
//!   `ey = (bv - v_c) / v_c` (down positive), each in `[-1, 1]` inside the frame;
//! - a box right of the centre (`ex > 0`) turns the drone clockwise, `yaw_rate =
//!   -gain_yaw * ex` (eq. 14 as a rate: a set-point step of `-ex / 10` per command at `f`
//!   commands per second is a rate of `-f * ex / 10`; the gain says it in rad/s so it does
//!   not change with the frame rate), and moves it right, `left = -gain_lateral * ex`;
//! - a box below the centre (`ey > 0`) is nearer than the point the optical axis meets on
//!   the ground, so the drone backs off, `forward = -gain_forward * ey`; above, it closes in;
//! - (forward, left) is rotated by the drone's yaw at capture into ENU (x east, y north).
//!
//! Then: smoothing of (forward, left, yaw rate) over the previous commands
//! ([`GuidanceSmoothing`]: exponential with a time constant, a moving average, or none),
//! the limits (horizontal speed norm, climb, yaw rate), and altitude hold, `vz =
//! altitude_gain * (altitude - z)` (not smoothed: it is its own loop).
//!
//! **Which box** comes from the tracker's follow state (`Tracks::follow`, the paper's
//! re-acquisition, `tracker::Follower`), so this crate does not decide whom to follow:
//! - `Following`: the followed track's box (`follow.last_box`, saved the frame it was seen).
//! - `Reacquiring`, the followed track missing: the candidate's box when `closest()` is
//!   counting one (it is seen now and most likely the target; keeping it in frame is what
//!   lets the tracker confirm the switch); otherwise the followed track's coasting box (the
//!   tracker's constant-velocity prediction) while the tracker still reports it, else the
//!   last box. Why not stop: while guidance centres the target its image velocity is
//!   about zero, so the prediction stays near the centre and the command is about the one
//!   before the occlusion: the drone keeps moving with the target, which keeps walking
//!   behind the tree, and the target re-emerges near the saved box, where both SORT's IoU
//!   match and `closest()`'s image-coordinate tolerance look for it. Stopping would let it
//!   walk away from that window.
//! - `Lost` (neither the track nor a candidate for `max_age` frames): hold position for
//!   `hold_s`, then search.
//! - `Idle` (nothing followed): search (the paper: "visiting randomly generated waypoints
//!   until it detects a person"), except while any track is seen: then hold. A tentative
//!   track is a detection the tracker has not confirmed yet (`min_hits` frames): flying and
//!   turning on would move its box more than SORT's IoU match tolerates for a small
//!   far-away person and restart its count; and a confirmed one that nobody follows
//!   is waiting for an operator (tracker `--follow none`) to choose it.
//! - Search: fly at `search_speed` toward random waypoints inside `search_area` (seeded
//!   by `seed` and the drone id), yawing toward the flight direction so the camera looks
//!   where the drone goes; a new waypoint when one is reached.

use std::collections::VecDeque;

pub use ipc_types::Rejected;
use ipc_types::camera::{CameraInfo, Pose};
use ipc_types::checks;
use ipc_types::geometry::BoxPx;
use ipc_types::health::Counters;
use ipc_types::messages::{
    FollowStatus, GuidanceCommand, GuidanceMode, Origin, Track, TrackState, Tracks,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub mod settings;
pub use settings::{GuidanceConfig, GuidanceSmoothing};

/// Yaw rate per radian of heading error toward a search waypoint, 1/s.
const SEARCH_YAW_GAIN: f64 = 1.0;
/// Within this distance of a waypoint the search slows down (speed proportional to the
/// distance), m, so it does not overshoot.
const SEARCH_SLOW_M: f64 = 4.0;

/// The paper's eq. 13: the offset of the box centre from the image centre, normalised by
/// the half width and half height: `(ex, ey)`, right and down positive.
pub fn box_offset(b: &BoxPx, width: u32, height: u32) -> (f64, f64) {
    let (bu, bv) = b.centre();
    let uc = width as f64 / 2.0;
    let vc = height as f64 / 2.0;
    ((bu as f64 - uc) / uc, (bv as f64 - vc) / vc)
}

/// A command in the drone's body frame (FLU): forward and left speed, m/s, yaw rate
/// counter-clockwise, rad/s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyCommand {
    pub forward: f64,
    pub left: f64,
    pub yaw_rate: f64,
}

impl BodyCommand {
    fn as_array(self) -> [f64; 3] {
        [self.forward, self.left, self.yaw_rate]
    }

    fn from_array(a: [f64; 3]) -> Self {
        Self {
            forward: a[0],
            left: a[1],
            yaw_rate: a[2],
        }
    }
}

/// Eqs. 13-14 with the gains (see the crate doc for the signs).
pub fn follow_command(offset: (f64, f64), cfg: &GuidanceConfig) -> BodyCommand {
    let (ex, ey) = offset;
    BodyCommand {
        forward: -cfg.gain_forward * ey,
        left: -cfg.gain_lateral * ex,
        yaw_rate: -cfg.gain_yaw * ex,
    }
}

/// Body (forward, left) at `yaw` (CCW from east) to ENU (east, north).
pub fn body_to_enu(forward: f64, left: f64, yaw: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * forward - s * left, s * forward + c * left]
}

/// ENU (east, north) to body (forward, left) at `yaw`.
pub fn enu_to_body(east: f64, north: f64, yaw: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * east + s * north, -s * east + c * north]
}

fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if r.is_finite() { r } else { 0.0 }
}

/// Smoothing over the previous commands.
#[derive(Debug, Clone)]
enum Smoother {
    None,
    Exponential {
        tau_s: f64,
        state: [f64; 3],
        last_s: Option<f64>,
    },
    MovingAverage {
        window: usize,
        history: VecDeque<[f64; 3]>,
    },
}

impl Smoother {
    fn new(cfg: &GuidanceConfig) -> Self {
        match cfg.smoothing {
            GuidanceSmoothing::None => Smoother::None,
            GuidanceSmoothing::Exponential => Smoother::Exponential {
                tau_s: cfg.smoothing_tau_s,
                state: [0.0; 3],
                last_s: None,
            },
            GuidanceSmoothing::MovingAverage => Smoother::MovingAverage {
                window: cfg.smoothing_window.max(1),
                history: VecDeque::with_capacity(cfg.smoothing_window.max(1)),
            },
        }
    }

    /// The smoothed command at time `now_s`. The exponential one starts from standing
    /// still (no previous command) and weighs the previous value by `exp(-dt / tau)`, so
    /// its response does not depend on the frame rate.
    fn apply(&mut self, raw: [f64; 3], now_s: f64) -> [f64; 3] {
        match self {
            Smoother::None => raw,
            Smoother::Exponential {
                tau_s,
                state,
                last_s,
            } => {
                let dt = last_s.map_or(0.0, |l| (now_s - l).clamp(0.0, 10.0));
                *last_s = Some(now_s);
                let keep = if *tau_s <= 1e-9 {
                    0.0
                } else if dt == 0.0 {
                    // The first command: one nominal 30 Hz frame of response.
                    (-(1.0 / 30.0) / *tau_s).exp()
                } else {
                    (-dt / *tau_s).exp()
                };
                for (s, r) in state.iter_mut().zip(raw) {
                    *s = keep * *s + (1.0 - keep) * r;
                }
                *state
            }
            Smoother::MovingAverage { window, history } => {
                if history.len() == *window {
                    history.pop_front();
                }
                history.push_back(raw);
                let n = history.len() as f64;
                let mut m = [0.0; 3];
                for h in history.iter() {
                    for (a, b) in m.iter_mut().zip(h) {
                        *a += b / n;
                    }
                }
                m
            }
        }
    }

    /// Forgets the previous commands (the drone is known to be stopping).
    fn reset(&mut self) {
        match self {
            Smoother::None => {}
            Smoother::Exponential { state, last_s, .. } => {
                *state = [0.0; 3];
                *last_s = None;
            }
            Smoother::MovingAverage { history, .. } => history.clear(),
        }
    }
}

/// What guidance steered on for one command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Aim {
    /// The followed track, seen this frame.
    Followed,
    /// `closest()`'s candidate while the followed track is missing.
    Candidate,
    /// The followed track's coasting (predicted) box.
    Coasting,
    /// The followed track's last seen box (not reported any more).
    LastBox,
    /// Nothing: hold position.
    Hold,
    /// Toward this search waypoint, ENU m.
    Waypoint([f64; 2]),
    /// No input for too long: hold without trusting the last pose.
    NoInput,
}

/// What one command amounted to (tests, health counters).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub mode: GuidanceMode,
    pub aim: Aim,
    /// Track steered on (0 = none).
    pub target_id: u64,
    /// Eq. 13's offset of the box steered on.
    pub offset: Option<(f64, f64)>,
    /// The command before the limits exceeded one of them.
    pub limited: bool,
}

impl Step {
    /// Registers the service's own counters, so that they are published (at 0) from the
    /// start.
    pub fn register(c: &mut Counters) {
        c.register_all(&[
            "mode_follow",
            "mode_hold",
            "mode_search",
            "holds_no_input",
            "limited",
            "commands_out",
        ]);
    }

    /// Adds the command sent for this step to the health counters (its mode, whether a
    /// limit cut it, and a hold for want of input).
    pub fn count(&self, c: &mut Counters) {
        c.add_to(
            match self.mode {
                GuidanceMode::Follow => "mode_follow",
                GuidanceMode::Hold => "mode_hold",
                GuidanceMode::Search => "mode_search",
            },
            1,
        );
        if self.limited {
            c.add_to("limited", 1);
        }
        if self.aim == Aim::NoInput {
            c.add_to("holds_no_input", 1);
        }
    }
}

/// The watch on the input, on the caller's (wall) clock: no `tracks` for
/// `guidance.input_timeout_ms` and the service holds the drone
/// ([`Guidance::hold_without_input`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputWatch {
    timeout_ns: u64,
    last_ns: u64,
}

impl InputWatch {
    /// A watch started at `now_ns`: the pipeline gets one timeout from the start before
    /// guidance holds the drone.
    pub fn new(cfg: &GuidanceConfig, now_ns: u64) -> Self {
        Self {
            timeout_ns: cfg.input_timeout_ms * 1_000_000,
            last_ns: now_ns,
        }
    }

    /// Input arrived at `now_ns`.
    pub fn seen(&mut self, now_ns: u64) {
        self.last_ns = now_ns;
    }

    /// No input for longer than the timeout at `now_ns`.
    pub fn timed_out(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_ns) > self.timeout_ns
    }
}

/// What to steer on and how, before smoothing and limits.
struct Decision {
    mode: GuidanceMode,
    aim: Aim,
    target_id: u64,
    offset: Option<(f64, f64)>,
    raw: BodyCommand,
}

/// The box to steer on from the tracker's follow state (see the crate doc), with what it is
/// and its track id; `None` when there is none.
fn aimed_box(status: FollowStatus, tracks: &Tracks) -> Option<(Aim, u64, BoxPx)> {
    let list = tracks.tracks.as_slice();
    let f = &tracks.follow;
    let find = |id: u64| {
        (id != 0)
            .then(|| list.iter().find(|t| t.id == id))
            .flatten()
    };
    let seen = |t: &&Track| t.frames_since_update == 0 && t.bbox.is_valid();
    match status {
        FollowStatus::Following if f.last_box.is_valid() => {
            Some((Aim::Followed, f.followed_id, f.last_box))
        }
        // Following without a usable box: the tracker saves it the frame the track is
        // seen, so this is a track selected but not yet matched: treat as reacquiring.
        FollowStatus::Following | FollowStatus::Reacquiring => {
            if let Some(c) = find(f.candidate_id).filter(seen) {
                Some((Aim::Candidate, c.id, c.bbox))
            } else if let Some(t) = find(f.followed_id).filter(|t| t.bbox.is_valid()) {
                Some((Aim::Coasting, t.id, t.bbox))
            } else if f.last_box.is_valid() {
                Some((Aim::LastBox, f.followed_id, f.last_box))
            } else {
                None
            }
        }
        FollowStatus::Lost | FollowStatus::Idle => None,
    }
}

/// One drone's guidance.
#[derive(Debug, Clone)]
pub struct Guidance {
    drone: u32,
    cfg: GuidanceConfig,
    smoother: Smoother,
    rng: ChaCha8Rng,
    waypoint: Option<[f64; 2]>,
    /// Capture time the followed target was found lost, s.
    lost_since: Option<f64>,
    /// Altitude held (the config's, or the first pose's).
    altitude: Option<f64>,
    last_capture_ns: Option<u64>,
    last_origin: Origin,
}

impl Guidance {
    /// `cfg` is taken as validated (`DeploymentConfig::section` does).
    pub fn new(drone: u32, cfg: &GuidanceConfig) -> Self {
        let seed = cfg.seed ^ (drone as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        Self {
            drone,
            cfg: cfg.clone(),
            smoother: Smoother::new(cfg),
            rng: ChaCha8Rng::seed_from_u64(seed),
            waypoint: None,
            lost_since: None,
            altitude: cfg.altitude_m,
            last_capture_ns: None,
            last_origin: Origin {
                drone,
                ..Origin::default()
            },
        }
    }

    pub fn config(&self) -> &GuidanceConfig {
        &self.cfg
    }

    /// The search waypoint being flown to, if searching.
    pub fn waypoint(&self) -> Option<[f64; 2]> {
        self.waypoint
    }

    /// The altitude held, once known.
    pub fn altitude(&self) -> Option<f64> {
        self.altitude
    }

    /// Checks `tracks`, decides, and writes the command reacting to it into `out` (origin
    /// and trace copied from `tracks`; the caller stamps its stages). Time is the frame's
    /// capture time. On `Err` nothing changed and `out` must not be sent.
    pub fn process(
        &mut self,
        tracks: &Tracks,
        out: &mut GuidanceCommand,
    ) -> Result<Step, Rejected> {
        let status = self.check(tracks)?;
        let o = &tracks.origin;
        self.last_capture_ns = Some(o.capture_ns);
        self.last_origin = *o;
        let now_s = o.capture_ns as f64 * 1e-9;
        let pose = o.pose;
        let altitude = *self.altitude.get_or_insert(pose.z);
        let d = match aimed_box(status, tracks) {
            Some(aimed) => self.follow(aimed, &o.camera),
            None => self.hold_or_search(status, tracks.tracks.as_slice(), now_s, &pose),
        };
        let smooth = BodyCommand::from_array(self.smoother.apply(d.raw.as_array(), now_s));
        let vz = self.cfg.altitude_gain * (altitude - pose.z);
        let (v, yaw_rate, limited) = self.limit(smooth, vz, pose.yaw);
        *out = GuidanceCommand {
            origin: *o,
            trace: tracks.trace,
            vx: v[0],
            vy: v[1],
            vz: v[2],
            yaw_rate,
            mode: d.mode as u32,
            _reserved: 0,
            target_id: d.target_id,
        };
        Ok(Step {
            mode: d.mode,
            aim: d.aim,
            target_id: d.target_id,
            offset: d.offset,
            limited,
        })
    }

    /// The checks of a `tracks` message: its origin, list, pose, camera size, follow status,
    /// and a capture time after the last one's. Returns the follow status.
    fn check(&self, tracks: &Tracks) -> Result<FollowStatus, Rejected> {
        let o = &tracks.origin;
        checks::drone("tracks", o, self.drone)?;
        checks::list("tracks", tracks.tracks.is_corrupt())?;
        checks::pose("tracks", &o.pose)?;
        if o.camera.width == 0 || o.camera.height == 0 {
            return Err(Rejected::InvalidCamera {
                what: "tracks",
                width: o.camera.width,
                height: o.camera.height,
            });
        }
        let status =
            FollowStatus::from_wire(tracks.follow.status).ok_or(Rejected::InvalidFollowStatus {
                what: "tracks",
                status: tracks.follow.status,
            })?;
        if let Some(last) = self.last_capture_ns
            && o.capture_ns <= last
        {
            return Err(Rejected::NotNewer {
                what: "tracks",
                capture_ns: o.capture_ns,
                last_ns: last,
            });
        }
        Ok(status)
    }

    /// Eqs. 13-14 on the box aimed at (the offset clamped to the frame).
    fn follow(&mut self, (aim, id, b): (Aim, u64, BoxPx), camera: &CameraInfo) -> Decision {
        self.lost_since = None;
        self.waypoint = None;
        let off = box_offset(&b, camera.width, camera.height);
        let off = (off.0.clamp(-1.0, 1.0), off.1.clamp(-1.0, 1.0));
        Decision {
            mode: GuidanceMode::Follow,
            aim,
            target_id: id,
            offset: Some(off),
            raw: follow_command(off, &self.cfg),
        }
    }

    /// No box to steer on: hold (the target lost for less than `hold_s`, a followed box
    /// unusable, or a track in view), else search.
    fn hold_or_search(
        &mut self,
        status: FollowStatus,
        list: &[Track],
        now_s: f64,
        pose: &Pose,
    ) -> Decision {
        let holding = match status {
            FollowStatus::Lost => {
                let since = *self.lost_since.get_or_insert(now_s);
                now_s - since < self.cfg.hold_s
            }
            // Following something whose box is unusable: wait where we are.
            FollowStatus::Following | FollowStatus::Reacquiring => true,
            FollowStatus::Idle => {
                self.lost_since = None;
                false
            }
        };
        let track_in_view = list.iter().any(|t| {
            matches!(
                TrackState::from_wire(t.state),
                Some(TrackState::Confirmed | TrackState::Tentative)
            ) && t.frames_since_update == 0
        });
        let (mode, aim, raw) = if holding || track_in_view {
            self.waypoint = None;
            (GuidanceMode::Hold, Aim::Hold, BodyCommand::default())
        } else {
            let (wp, cmd) = self.search([pose.x, pose.y], pose.yaw);
            (GuidanceMode::Search, Aim::Waypoint(wp), cmd)
        };
        Decision {
            mode,
            aim,
            target_id: 0,
            offset: None,
            raw,
        }
    }

    /// No `tracks` came for too long (the caller's clock): writes a hold that does not
    /// trust the last pose (no altitude correction) and forgets the previous commands.
    /// `origin.seq` 0 says it reacts to no frame; the last pose is kept for the record.
    pub fn hold_without_input(&mut self, out: &mut GuidanceCommand) -> Step {
        self.smoother.reset();
        self.waypoint = None;
        *out = GuidanceCommand {
            origin: Origin {
                drone: self.drone,
                seq: 0,
                capture_ns: 0,
                ..self.last_origin
            },
            mode: GuidanceMode::Hold as u32,
            ..GuidanceCommand::default()
        };
        Step {
            mode: GuidanceMode::Hold,
            aim: Aim::NoInput,
            target_id: 0,
            offset: None,
            limited: false,
        }
    }

    /// The next search command from `pos` at `yaw`, body frame.
    fn search(&mut self, pos: [f64; 2], yaw: f64) -> ([f64; 2], BodyCommand) {
        let r = self.cfg.waypoint_radius_m;
        let reached = |w: [f64; 2]| (w[0] - pos[0]).hypot(w[1] - pos[1]) <= r;
        let mut wp = match self.waypoint {
            Some(w) if !reached(w) => w,
            _ => self.draw_waypoint(),
        };
        // A waypoint drawn within reach (a small area) is taken as reached at once.
        for _ in 0..16 {
            if !reached(wp) {
                break;
            }
            wp = self.draw_waypoint();
        }
        self.waypoint = Some(wp);
        let (dx, dy) = (wp[0] - pos[0], wp[1] - pos[1]);
        let d = dx.hypot(dy);
        if d <= 1e-9 {
            return (wp, BodyCommand::default());
        }
        let speed = self.cfg.search_speed * (d / SEARCH_SLOW_M).min(1.0);
        let [forward, left] = enu_to_body(dx / d * speed, dy / d * speed, yaw);
        let yaw_rate = SEARCH_YAW_GAIN * wrap_pi(dy.atan2(dx) - yaw);
        (
            wp,
            BodyCommand {
                forward,
                left,
                yaw_rate,
            },
        )
    }

    fn draw_waypoint(&mut self) -> [f64; 2] {
        let [x0, y0, x1, y1] = self.cfg.search_area;
        [self.rng.random_range(x0..x1), self.rng.random_range(y0..y1)]
    }

    /// Rotates into ENU and applies the limits: returns (vx, vy, vz), yaw rate, and
    /// whether a limit cut the command.
    fn limit(&self, c: BodyCommand, vz: f64, yaw: f64) -> ([f64; 3], f64, bool) {
        let [mut vx, mut vy] = body_to_enu(c.forward, c.left, yaw);
        let mut limited = false;
        let h = vx.hypot(vy);
        if h > self.cfg.max_speed {
            let k = if h > 0.0 { self.cfg.max_speed / h } else { 0.0 };
            vx *= k;
            vy *= k;
            limited = true;
        }
        let vz_l = vz.clamp(-self.cfg.max_climb, self.cfg.max_climb);
        let r_l = c
            .yaw_rate
            .clamp(-self.cfg.max_yaw_rate, self.cfg.max_yaw_rate);
        limited |= vz_l != vz || r_l != c.yaw_rate;
        ([vx, vy, vz_l], r_l, limited)
    }
}

#[cfg(test)]
mod tests;
