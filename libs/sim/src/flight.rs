//! Simulated drone flight: scripted paths (hover, orbit, waypoints, lawnmower) and the
//! first-order response to guidance velocity / yaw-rate commands.
//!
//! Model: the drone's velocity `v` and yaw rate `r` follow set-points with a first-order
//! lag, `dv/dt = (v_sp - v) / tau` (exact exponential step), the set-points being clamped
//! to `max_speed` (horizontal norm), `max_climb` (|vz|) and `max_yaw_rate`.
//! * While a command is fresh (younger than `command_timeout_ms` in sim time) the set-point
//!   is the command.
//! * Otherwise the set-point comes from the scripted path: the path reference (position
//!   `p_ref`, velocity `v_ref`, acceleration `a_ref`, yaw) gives
//!   `v_sp = v_ref + tau * a_ref + K (p_ref - p)` (the `tau * a_ref` term cancels the lag,
//!   so a drone on its path stays on it). The reference only moves on while the drone is
//!   within [`REJOIN_DISTANCE`] of it, so after a command the drone flies back to where it
//!   left the path (an orbit is rejoined at the nearest point of the circle).

use ipc_types::Pose;
use ipc_types::config::{DroneConfig, PathConfig};

use crate::settings::{DynamicsConfig, SimConfig};
use crate::world::wrap_pi;

/// Position gain of path following, 1/s.
const K_POS: f64 = 1.0;
/// Yaw gain of path following, 1/s.
const K_YAW: f64 = 2.0;
/// The path reference advances only while the drone is this close to it, m.
pub const REJOIN_DISTANCE: f64 = 2.0;
/// Lowest altitude a drone can be commanded to, m.
pub const MIN_ALTITUDE: f64 = 0.5;
const G: f64 = 9.81;

/// Where the path wants the drone now.
#[derive(Debug, Clone, Copy)]
struct Reference {
    p: [f64; 3],
    v: [f64; 3],
    a: [f64; 3],
    yaw: f64,
    yaw_rate: f64,
}

#[derive(Debug, Clone)]
enum Path {
    Hover {
        p: [f64; 3],
        yaw: f64,
    },
    Orbit {
        c: [f64; 2],
        r: f64,
        z: f64,
        /// signed angular rate, rad/s
        omega: f64,
        look_at_center: bool,
        theta: f64,
    },
    /// Polyline at constant speed; `s` is the arc length travelled.
    Poly {
        pts: Vec<[f64; 3]>,
        cum: Vec<f64>,
        cyclic: bool,
        speed: f64,
        s: f64,
        last_yaw: f64,
    },
}

impl Path {
    fn new(cfg: &DroneConfig) -> Self {
        let start = cfg.start;
        let yaw = cfg.yaw_deg.to_radians();
        match &cfg.path {
            PathConfig::Hover => Path::Hover { p: start, yaw },
            PathConfig::Orbit {
                center,
                radius,
                speed,
                clockwise,
                look_at_center,
            } => {
                let theta = (start[1] - center[1]).atan2(start[0] - center[0]);
                let omega = speed / radius * if *clockwise { -1.0 } else { 1.0 };
                Path::Orbit {
                    c: *center,
                    r: *radius,
                    z: start[2],
                    omega,
                    look_at_center: *look_at_center,
                    theta,
                }
            }
            PathConfig::Waypoints {
                points,
                speed,
                cyclic,
            } => Path::poly(points.clone(), *cyclic, *speed, yaw),
            PathConfig::Lawnmower {
                origin,
                size,
                spacing,
                speed,
            } => {
                // Lanes along x, stepping by `spacing` in y; back along the same lanes.
                let lanes = ((size[1] / spacing).floor() as usize).min(10_000) + 1;
                let mut pts = Vec::with_capacity(lanes * 2);
                for k in 0..lanes {
                    let y = origin[1] + (k as f64 * spacing).min(size[1]);
                    let (x0, x1) = if k % 2 == 0 {
                        (origin[0], origin[0] + size[0])
                    } else {
                        (origin[0] + size[0], origin[0])
                    };
                    pts.push([x0, y, start[2]]);
                    pts.push([x1, y, start[2]]);
                }
                let back: Vec<[f64; 3]> = pts.iter().rev().skip(1).copied().collect();
                pts.extend(back);
                pts.pop(); // the cyclic closure returns to the first point
                Path::poly(pts, true, *speed, yaw)
            }
        }
    }

    fn poly(pts: Vec<[f64; 3]>, cyclic: bool, speed: f64, yaw: f64) -> Self {
        let mut cum = vec![0.0];
        let n = pts.len();
        let segs = if cyclic && n > 1 {
            n
        } else {
            n.saturating_sub(1)
        };
        for i in 0..segs {
            let (a, b) = (pts[i], pts[(i + 1) % n]);
            let d = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
            cum.push(cum[i] + d);
        }
        Path::Poly {
            pts,
            cum,
            cyclic,
            speed,
            s: 0.0,
            last_yaw: yaw,
        }
    }

    fn reference(&self) -> Reference {
        match self {
            Path::Hover { p, yaw } => Reference {
                p: *p,
                v: [0.0; 3],
                a: [0.0; 3],
                yaw: *yaw,
                yaw_rate: 0.0,
            },
            Path::Orbit {
                c,
                r,
                z,
                omega,
                look_at_center,
                theta,
            } => {
                let (s, co) = theta.sin_cos();
                let p = [c[0] + r * co, c[1] + r * s, *z];
                let v = [-r * s * omega, r * co * omega, 0.0];
                let a = [-r * co * omega * omega, -r * s * omega * omega, 0.0];
                let yaw = if *look_at_center {
                    wrap_pi(theta + std::f64::consts::PI)
                } else {
                    v[1].atan2(v[0])
                };
                Reference {
                    p,
                    v,
                    a,
                    yaw,
                    yaw_rate: *omega,
                }
            }
            Path::Poly {
                pts,
                cum,
                cyclic,
                speed,
                s,
                last_yaw,
            } => {
                let total = *cum.last().unwrap_or(&0.0);
                if pts.len() < 2 || total <= 1e-9 {
                    return Reference {
                        p: pts[0],
                        v: [0.0; 3],
                        a: [0.0; 3],
                        yaw: *last_yaw,
                        yaw_rate: 0.0,
                    };
                }
                let s = if *cyclic {
                    s.rem_euclid(total)
                } else {
                    s.min(total)
                };
                let seg = cum
                    .partition_point(|&c| c <= s)
                    .saturating_sub(1)
                    .min(cum.len() - 2);
                let n = pts.len();
                let (a, b) = (pts[seg], pts[(seg + 1) % n]);
                let len = (cum[seg + 1] - cum[seg]).max(1e-12);
                let f = ((s - cum[seg]) / len).clamp(0.0, 1.0);
                let dir = [
                    (b[0] - a[0]) / len,
                    (b[1] - a[1]) / len,
                    (b[2] - a[2]) / len,
                ];
                let p = [
                    a[0] + (b[0] - a[0]) * f,
                    a[1] + (b[1] - a[1]) * f,
                    a[2] + (b[2] - a[2]) * f,
                ];
                let done = !*cyclic && s >= total;
                let sp = if done { 0.0 } else { *speed };
                let yaw = if dir[0].hypot(dir[1]) > 1e-6 {
                    dir[1].atan2(dir[0])
                } else {
                    *last_yaw
                };
                Reference {
                    p,
                    v: [dir[0] * sp, dir[1] * sp, dir[2] * sp],
                    a: [0.0; 3],
                    yaw,
                    yaw_rate: 0.0,
                }
            }
        }
    }

    /// Moves the reference on by `dt` (only called while the drone is near it).
    fn advance(&mut self, dt: f64) {
        match self {
            Path::Hover { .. } => {}
            Path::Orbit { omega, theta, .. } => *theta = wrap_pi(*theta + *omega * dt),
            Path::Poly { speed, s, .. } => *s += *speed * dt,
        }
    }

    /// Lets the reference catch up with a drone that is far from it, where that makes
    /// sense: an orbit is rejoined at the nearest point of its circle.
    fn rejoin_from(&mut self, p: [f64; 3]) {
        if let Path::Orbit { c, theta, .. } = self {
            *theta = (p[1] - c[1]).atan2(p[0] - c[0]);
        }
    }
}

/// A fresh guidance command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub v: [f64; 3],
    pub yaw_rate: f64,
    /// Sim time the command arrived, s.
    pub at: f64,
}

/// One simulated drone.
#[derive(Debug, Clone)]
pub struct Drone {
    pub id: u32,
    pub pos: [f64; 3],
    pub yaw: f64,
    pub vel: [f64; 3],
    pub yaw_rate: f64,
    /// Last acceleration, m/s^2 (tilts the airframe: roll / pitch of the pose).
    pub acc: [f64; 3],
    pub command: Option<Command>,
    path: Path,
    dynamics: DynamicsConfig,
    /// `sim.command_timeout_ms`, s.
    timeout_s: f64,
}

impl Drone {
    /// Drone `cfg` at its start, responding as `sim` says.
    pub fn new(cfg: &DroneConfig, sim: &SimConfig) -> Self {
        let dynamics = &sim.dynamics;
        let path = Path::new(cfg);
        let mut d = Self {
            id: cfg.id,
            pos: cfg.start,
            yaw: wrap_pi(cfg.yaw_deg.to_radians()),
            vel: [0.0; 3],
            yaw_rate: 0.0,
            acc: [0.0; 3],
            command: None,
            path,
            dynamics: dynamics.clone(),
            timeout_s: sim.command_timeout_s(),
        };
        // A drone that starts on its path starts at the path's pace.
        let r = d.path.reference();
        if dist3(r.p, d.pos) < 0.5 {
            d.vel = d.clamp_velocity(r.v);
            if matches!(
                d.path,
                Path::Orbit {
                    look_at_center: true,
                    ..
                }
            ) {
                d.yaw = r.yaw;
            }
            d.yaw_rate = r
                .yaw_rate
                .clamp(-dynamics.max_yaw_rate, dynamics.max_yaw_rate);
        }
        d
    }

    pub fn pose(&self) -> Pose {
        // Small-angle airframe tilt from the horizontal acceleration (body FLU).
        let (s, c) = self.yaw.sin_cos();
        let a_fwd = c * self.acc[0] + s * self.acc[1];
        let a_left = -s * self.acc[0] + c * self.acc[1];
        Pose {
            x: self.pos[0],
            y: self.pos[1],
            z: self.pos[2],
            roll: (-a_left / G).atan(),
            pitch: (-a_fwd / G).atan(),
            yaw: self.yaw,
        }
    }

    /// Takes a guidance set-point arriving at sim time `now`.
    pub fn command(&mut self, v: [f64; 3], yaw_rate: f64, now: f64) {
        self.command = Some(Command {
            v,
            yaw_rate,
            at: now,
        });
    }

    /// Whether a command is steering the drone at sim time `now`.
    pub fn commanded(&self, now: f64) -> bool {
        self.command.is_some_and(|c| now - c.at <= self.timeout_s)
    }

    fn clamp_velocity(&self, v: [f64; 3]) -> [f64; 3] {
        let d = &self.dynamics;
        let h = v[0].hypot(v[1]);
        let k = if h > d.max_speed && h > 0.0 {
            d.max_speed / h
        } else {
            1.0
        };
        [v[0] * k, v[1] * k, v[2].clamp(-d.max_climb, d.max_climb)]
    }

    /// Advances the drone from sim time `now` by `dt` seconds.
    pub fn step(&mut self, now: f64, dt: f64) {
        if !(dt > 0.0 && dt.is_finite()) {
            return;
        }
        let (v_sp, r_sp) = if self.commanded(now) {
            let c = self.command.expect("commanded");
            (c.v, c.yaw_rate)
        } else {
            self.command = None;
            let mut r = self.path.reference();
            if dist3(r.p, self.pos) > REJOIN_DISTANCE {
                self.path.rejoin_from(self.pos);
                r = self.path.reference();
            }
            let tau = self.dynamics.tau_s;
            let v = std::array::from_fn(|i| r.v[i] + tau * r.a[i] + K_POS * (r.p[i] - self.pos[i]));
            (v, r.yaw_rate + K_YAW * wrap_pi(r.yaw - self.yaw))
        };
        let v_sp = self.clamp_velocity(v_sp);
        let mr = self.dynamics.max_yaw_rate;
        let r_sp = r_sp.clamp(-mr, mr);
        let tau = self.dynamics.tau_s;
        let alpha = if tau <= 1e-6 {
            1.0
        } else {
            1.0 - (-dt / tau).exp()
        };
        let old = self.vel;
        for (i, v) in self.vel.iter_mut().enumerate() {
            *v += (v_sp[i] - *v) * alpha;
        }
        let old_r = self.yaw_rate;
        self.yaw_rate += (r_sp - self.yaw_rate) * alpha;
        for (i, o) in old.iter().enumerate() {
            self.pos[i] += 0.5 * (o + self.vel[i]) * dt;
            self.acc[i] = (self.vel[i] - o) / dt;
        }
        if self.pos[2] < MIN_ALTITUDE {
            self.pos[2] = MIN_ALTITUDE;
            self.vel[2] = self.vel[2].max(0.0);
        }
        self.yaw = wrap_pi(self.yaw + 0.5 * (old_r + self.yaw_rate) * dt);
        // The path moves on only while the drone follows it.
        if !self.commanded(now + dt) && dist3(self.path.reference().p, self.pos) <= REJOIN_DISTANCE
        {
            self.path.advance(dt);
        }
    }
}

fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drone(path: PathConfig, start: [f64; 3]) -> Drone {
        let cfg = DroneConfig {
            id: 3,
            start,
            yaw_deg: 0.0,
            path,
            camera: None,
            mavlink: None,
        };
        Drone::new(&cfg, &SimConfig::default())
    }

    #[test]
    fn waypoint_loop_visits_every_point() {
        let pts = vec![[0.0, 0.0, 10.0], [10.0, 0.0, 10.0], [10.0, 10.0, 12.0]];
        let mut d = drone(
            PathConfig::Waypoints {
                points: pts.clone(),
                speed: 3.0,
                cyclic: true,
            },
            [0.0, 0.0, 10.0],
        );
        let mut best = [f64::MAX; 3];
        let mut t = 0.0;
        for _ in 0..(30.0 / 0.02) as usize {
            d.step(t, 0.02);
            t += 0.02;
            for (b, p) in best.iter_mut().zip(&pts) {
                *b = b.min(dist3(*p, d.pos));
            }
        }
        assert!(best.iter().all(|b| *b < 1.0), "{best:?}");
    }

    #[test]
    fn lawnmower_sweeps_its_rectangle() {
        let mut d = drone(
            PathConfig::Lawnmower {
                origin: [0.0, 0.0],
                size: [20.0, 10.0],
                spacing: 5.0,
                speed: 4.0,
            },
            [0.0, 0.0, 15.0],
        );
        let (mut max_x, mut max_y) = (f64::MIN, f64::MIN);
        let mut t = 0.0;
        for _ in 0..1500 {
            d.step(t, 0.02);
            t += 0.02;
            max_x = max_x.max(d.pos[0]);
            max_y = max_y.max(d.pos[1]);
            // corners are cut / overshot by about speed * tau
            assert!(d.pos[0] > -2.5 && d.pos[0] < 22.5 && d.pos[1] > -2.5 && d.pos[1] < 12.5);
        }
        assert!(max_x > 19.0 && max_y > 9.0, "{max_x} {max_y}");
    }
}
