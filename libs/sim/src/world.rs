//! The simulated world: walking actors and trees, and how the actors move.
//!
//! Everything is in ENU metres on the ground plane `z = 0`, origin at the scenario centre.
//! Motion is driven only by `step(dt)` and the world's own seeded RNG, so the same config,
//! seed and sequence of steps give the same world.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::settings::{ActorPattern, SimConfig};

/// Linear RGB albedo in `[0, 1]`.
pub type Rgb = [f32; 3];

const SHIRTS: [Rgb; 10] = [
    [0.80, 0.12, 0.10],
    [0.12, 0.25, 0.70],
    [0.90, 0.85, 0.20],
    [0.92, 0.92, 0.90],
    [0.10, 0.10, 0.12],
    [0.15, 0.55, 0.25],
    [0.95, 0.45, 0.10],
    [0.55, 0.20, 0.60],
    [0.40, 0.70, 0.85],
    [0.85, 0.40, 0.55],
];
const TROUSERS: [Rgb; 6] = [
    [0.12, 0.15, 0.30],
    [0.08, 0.08, 0.08],
    [0.45, 0.38, 0.25],
    [0.30, 0.30, 0.32],
    [0.55, 0.50, 0.40],
    [0.20, 0.25, 0.18],
];
const SKINS: [Rgb; 5] = [
    [0.95, 0.78, 0.65],
    [0.85, 0.64, 0.48],
    [0.70, 0.50, 0.35],
    [0.50, 0.34, 0.22],
    [0.33, 0.22, 0.15],
];

/// How one actor moves (the pattern with its per-actor state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Smooth random heading changes, steering back inside the area near its edge.
    RandomWalk {
        turn_rate: f64,
    },
    /// Walks along `heading`; the whole line turns around together at the edge.
    Line,
    /// Walks between `a` and `b` (through the centre), toward `b` when `to_b`.
    Cross {
        a: [f64; 2],
        b: [f64; 2],
        to_b: bool,
    },
    Static,
    /// Walks with group `group` of [`World::groups`], at `offset` (metres, along and
    /// across the group's heading) from its centre.
    Group {
        group: usize,
        offset: [f64; 2],
    },
    /// A random walk that stops: walking while `walking`, for `left_s` more seconds.
    StopAndGo {
        turn_rate: f64,
        walking: bool,
        left_s: f64,
    },
}

/// The centre of a group of walkers ([`ActorPattern::Groups`]): a random walk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Group {
    pub pos: [f64; 2],
    pub heading: f64,
    pub speed: f64,
    pub turn_rate: f64,
}

/// A simulated person.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actor {
    pub id: u32,
    /// Feet position, ENU metres.
    pub pos: [f64; 2],
    /// Walking direction, radians counter-clockwise from +x.
    pub heading: f64,
    /// Walking speed, m/s.
    pub speed: f64,
    /// Velocity of the last step, m/s.
    pub vel: [f64; 2],
    /// Standing height, m.
    pub height: f64,
    /// Shoulder width (arms included), m.
    pub width: f64,
    pub shirt: Rgb,
    pub trousers: Rgb,
    pub skin: Rgb,
    pub motion: Motion,
}

/// A tree: a vertical trunk and a round (spheroidal) canopy; an occluder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tree {
    pub pos: [f64; 2],
    pub trunk_radius: f64,
    /// The trunk runs from the ground to this height (into the canopy).
    pub trunk_height: f64,
    /// Horizontal radius of the canopy.
    pub canopy_radius: f64,
    /// Vertical half-height of the canopy.
    pub canopy_half_height: f64,
    /// Height of the canopy centre.
    pub canopy_z: f64,
    pub leaves: Rgb,
}

/// Actors and trees, with the RNG that moves them.
#[derive(Debug, Clone)]
pub struct World {
    pub actors: Vec<Actor>,
    pub trees: Vec<Tree>,
    /// The groups of [`ActorPattern::Groups`] (empty for the other patterns).
    pub groups: Vec<Group>,
    pub half_extent: [f64; 2],
    rng: ChaCha8Rng,
}

/// Margin kept between walkers and the area edge, m.
const EDGE_MARGIN: f64 = 0.5;

impl World {
    /// Places `cfg.actors` actors and `cfg.trees` trees, all from `cfg.seed`.
    pub fn new(cfg: &SimConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5157_0001);
        let [hx, hy] = cfg.half_extent;
        let trees = place_trees(cfg.trees, [hx, hy], &mut rng);
        let n = cfg.actors;
        let (lo, hi) = (cfg.actor_speed[0], cfg.actor_speed[1]);
        let line_heading = rng.random_range(0.0..std::f64::consts::TAU);
        let line_speed = rng.random_range(lo..=hi);
        let mut actors = Vec::with_capacity(n);
        let mut groups: Vec<Group> = Vec::new();
        // Members left to place in the current group, and their slot in it.
        let (mut group_left, mut slot) = (0usize, 0usize);
        for i in 0..n {
            let height = rng.random_range(1.5..=1.95);
            let width = rng.random_range(0.40..=0.55) * height / 1.75;
            let shirt = SHIRTS[rng.random_range(0..SHIRTS.len())];
            let trousers = TROUSERS[rng.random_range(0..TROUSERS.len())];
            let skin = SKINS[rng.random_range(0..SKINS.len())];
            let speed = rng.random_range(lo..=hi);
            let (pos, heading, speed, motion) = match cfg.pattern {
                ActorPattern::RandomWalk => {
                    let x = rng.random_range(-0.8 * hx..0.8 * hx);
                    let y = rng.random_range(-0.8 * hy..0.8 * hy);
                    let h = rng.random_range(0.0..std::f64::consts::TAU);
                    ([x, y], h, speed, Motion::RandomWalk { turn_rate: 0.0 })
                }
                ActorPattern::StraightLine => {
                    let spacing = 1.2;
                    let off = (i as f64 - (n as f64 - 1.0) / 2.0) * spacing;
                    // side by side: offset perpendicular to the walking direction
                    let (s, c) = line_heading.sin_cos();
                    let p = clamp_inside([-s * off, c * off], [hx, hy]);
                    (p, line_heading, line_speed, Motion::Line)
                }
                ActorPattern::CrossPath => {
                    let r = 0.8 * hx.min(hy);
                    let ang = std::f64::consts::TAU * i as f64 / n.max(1) as f64
                        + rng.random_range(-0.15..0.15);
                    let a = [r * ang.cos(), r * ang.sin()];
                    let b = [-a[0], -a[1]];
                    let heading = (b[1] - a[1]).atan2(b[0] - a[0]);
                    (a, heading, speed, Motion::Cross { a, b, to_b: true })
                }
                ActorPattern::Static => {
                    let x = rng.random_range(-0.8 * hx..0.8 * hx);
                    let y = rng.random_range(-0.8 * hy..0.8 * hy);
                    let h = rng.random_range(0.0..std::f64::consts::TAU);
                    ([x, y], h, 0.0, Motion::Static)
                }
                ActorPattern::Groups => {
                    if group_left == 0 {
                        let x = rng.random_range(-0.7 * hx..0.7 * hx);
                        let y = rng.random_range(-0.7 * hy..0.7 * hy);
                        groups.push(Group {
                            pos: [x, y],
                            heading: rng.random_range(0.0..std::f64::consts::TAU),
                            speed,
                            turn_rate: 0.0,
                        });
                        group_left = rng.random_range(2..=4usize).min(n - i);
                        slot = 0;
                    }
                    group_left -= 1;
                    let g = groups.len() - 1;
                    // Side by side (slots across the heading), now and then one behind.
                    let across = (slot as f64 - 1.5) * 0.9 + rng.random_range(-0.1..0.1);
                    let along = if slot % 2 == 1 {
                        rng.random_range(-0.6..0.6)
                    } else {
                        0.0
                    };
                    slot += 1;
                    let c = groups[g];
                    let offset = [along, across];
                    let p = clamp_inside(group_point(&c, offset), [hx, hy]);
                    (p, c.heading, c.speed, Motion::Group { group: g, offset })
                }
                ActorPattern::StopAndGo => {
                    let x = rng.random_range(-0.8 * hx..0.8 * hx);
                    let y = rng.random_range(-0.8 * hy..0.8 * hy);
                    let h = rng.random_range(0.0..std::f64::consts::TAU);
                    let walking = rng.random_bool(0.6);
                    let left_s = match walking {
                        true => rng.random_range(2.0..8.0),
                        false => rng.random_range(1.0..5.0),
                    };
                    let m = Motion::StopAndGo {
                        turn_rate: 0.0,
                        walking,
                        left_s,
                    };
                    ([x, y], h, speed, m)
                }
            };
            actors.push(Actor {
                id: i as u32,
                pos,
                heading,
                speed,
                vel: [0.0, 0.0],
                height,
                width,
                shirt,
                trousers,
                skin,
                motion,
            });
        }
        Self {
            actors,
            trees,
            groups,
            half_extent: [hx, hy],
            rng,
        }
    }

    /// Advances every actor by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        if !(dt > 0.0 && dt.is_finite()) {
            return;
        }
        let [hx, hy] = self.half_extent;
        let (ix, iy) = (hx - EDGE_MARGIN, hy - EDGE_MARGIN);
        // The line turns around as a whole when any of its walkers would leave the area.
        let line_turn = self.actors.iter().any(|a| {
            a.motion == Motion::Line && {
                let nx = a.pos[0] + a.heading.cos() * a.speed * dt;
                let ny = a.pos[1] + a.heading.sin() * a.speed * dt;
                nx.abs() > ix || ny.abs() > iy
            }
        });
        for g in &mut self.groups {
            // The centre keeps a margin for its members (up to 1.5 m from it).
            let inner = [(hx - 1.5).max(1.0), (hy - 1.5).max(1.0)];
            let (mut pos, mut heading) = (g.pos, g.heading);
            random_walk_step(
                &mut pos,
                &mut heading,
                &mut g.turn_rate,
                g.speed,
                dt,
                inner,
                &mut self.rng,
            );
            (g.pos, g.heading) = (pos, heading);
        }
        for a in &mut self.actors {
            let before = a.pos;
            // A stop-and-go walker stands or walks for a drawn while, and walks as a
            // random walker.
            if let Motion::StopAndGo {
                walking, left_s, ..
            } = &mut a.motion
            {
                *left_s -= dt;
                if *left_s <= 0.0 {
                    *walking = !*walking;
                    *left_s = match *walking {
                        true => self.rng.random_range(2.0..8.0),
                        false => self.rng.random_range(1.0..5.0),
                    };
                }
            }
            match &mut a.motion {
                Motion::Static | Motion::StopAndGo { walking: false, .. } => {}
                Motion::RandomWalk { turn_rate }
                | Motion::StopAndGo {
                    turn_rate,
                    walking: true,
                    ..
                } => {
                    random_walk_step(
                        &mut a.pos,
                        &mut a.heading,
                        turn_rate,
                        a.speed,
                        dt,
                        [hx, hy],
                        &mut self.rng,
                    );
                }
                Motion::Group { group, offset } => {
                    if let Some(g) = self.groups.get(*group) {
                        a.heading = g.heading;
                        a.pos = clamp_inside(group_point(g, *offset), [hx, hy]);
                    }
                }
                Motion::Line => {
                    if line_turn {
                        a.heading = wrap_pi(a.heading + std::f64::consts::PI);
                    }
                    let p = [
                        a.pos[0] + a.heading.cos() * a.speed * dt,
                        a.pos[1] + a.heading.sin() * a.speed * dt,
                    ];
                    a.pos = clamp_inside(p, [hx, hy]);
                }
                Motion::Cross { a: pa, b: pb, to_b } => {
                    let goal = if *to_b { *pb } else { *pa };
                    let (dx, dy) = (goal[0] - a.pos[0], goal[1] - a.pos[1]);
                    let dist = dx.hypot(dy);
                    let stepd = a.speed * dt;
                    if dist <= stepd {
                        a.pos = goal;
                        *to_b = !*to_b;
                        let other = if *to_b { *pb } else { *pa };
                        a.heading = (other[1] - goal[1]).atan2(other[0] - goal[0]);
                    } else {
                        a.heading = dy.atan2(dx);
                        a.pos = [a.pos[0] + dx / dist * stepd, a.pos[1] + dy / dist * stepd];
                    }
                }
            }
            a.vel = [(a.pos[0] - before[0]) / dt, (a.pos[1] - before[1]) / dt];
        }
    }
}

/// One step of a random walk: an Ornstein-Uhlenbeck turn rate (smooth heading changes),
/// steering toward the centre near the edge of `half`.
fn random_walk_step(
    pos: &mut [f64; 2],
    heading: &mut f64,
    turn_rate: &mut f64,
    speed: f64,
    dt: f64,
    half: [f64; 2],
    rng: &mut ChaCha8Rng,
) {
    let (ix, iy) = (half[0] - EDGE_MARGIN, half[1] - EDGE_MARGIN);
    let noise: f64 = rng.random_range(-1.0..1.0);
    *turn_rate += (-*turn_rate / 1.5) * dt + noise * 1.2 * dt.sqrt();
    *turn_rate = turn_rate.clamp(-1.0, 1.0);
    let mut h = *heading + *turn_rate * dt;
    let near = pos[0].abs() > ix - 3.0 || pos[1].abs() > iy - 3.0;
    if near {
        let home = (-pos[1]).atan2(-pos[0]);
        let err = wrap_pi(home - h);
        h += err.clamp(-1.5 * dt, 1.5 * dt);
    }
    *heading = wrap_pi(h);
    let p = [
        pos[0] + heading.cos() * speed * dt,
        pos[1] + heading.sin() * speed * dt,
    ];
    *pos = clamp_inside(p, half);
}

/// Where a member at `offset` (along, across the heading) of group `g` stands.
fn group_point(g: &Group, offset: [f64; 2]) -> [f64; 2] {
    let (s, c) = g.heading.sin_cos();
    [
        g.pos[0] + c * offset[0] - s * offset[1],
        g.pos[1] + s * offset[0] + c * offset[1],
    ]
}

fn clamp_inside(p: [f64; 2], half: [f64; 2]) -> [f64; 2] {
    let ix = (half[0] - EDGE_MARGIN).max(0.0);
    let iy = (half[1] - EDGE_MARGIN).max(0.0);
    [p[0].clamp(-ix, ix), p[1].clamp(-iy, iy)]
}

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut r = a.rem_euclid(t);
    if r > std::f64::consts::PI {
        r -= t;
    }
    r
}

/// Trees at random places inside the area, each canopy at least 1.5 m from any other.
fn place_trees(n: usize, half: [f64; 2], rng: &mut ChaCha8Rng) -> Vec<Tree> {
    let mut trees: Vec<Tree> = Vec::with_capacity(n);
    let mut attempts = 0;
    while trees.len() < n && attempts < n * 200 {
        attempts += 1;
        let canopy_radius = rng.random_range(1.4..2.6);
        let x = rng.random_range(-half[0]..half[0]) * 0.9;
        let y = rng.random_range(-half[1]..half[1]) * 0.9;
        let far = trees
            .iter()
            .all(|t| (t.pos[0] - x).hypot(t.pos[1] - y) > t.canopy_radius + canopy_radius + 1.5);
        if !far {
            continue;
        }
        let canopy_half_height = canopy_radius * rng.random_range(0.8..1.1);
        let trunk_height = rng.random_range(2.0..3.2);
        let g = rng.random_range(0.0f32..1.0);
        trees.push(Tree {
            pos: [x, y],
            trunk_radius: rng.random_range(0.12..0.22),
            trunk_height: trunk_height + canopy_half_height * 0.5,
            canopy_radius,
            canopy_half_height,
            canopy_z: trunk_height + canopy_half_height,
            leaves: [0.12 + 0.10 * g, 0.30 + 0.15 * g, 0.08 + 0.05 * g],
        });
    }
    trees
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(pattern: ActorPattern) -> SimConfig {
        SimConfig {
            pattern,
            half_extent: [10.0, 8.0],
            ..SimConfig::default()
        }
    }

    #[test]
    fn random_walkers_stay_inside_the_area_and_move_at_their_speed() {
        let mut w = World::new(&cfg(ActorPattern::RandomWalk));
        for _ in 0..3000 {
            w.step(0.05);
            for a in &w.actors {
                assert!(a.pos[0].abs() <= 10.0 && a.pos[1].abs() <= 8.0, "{a:?}");
            }
        }
        for a in &w.actors {
            let v = a.vel[0].hypot(a.vel[1]);
            assert!(v <= a.speed + 1e-9, "{v} > {}", a.speed);
        }
    }

    #[test]
    fn actors_differ_in_height_and_clothes() {
        let w = World::new(&SimConfig::default());
        assert_eq!(w.actors.len(), 6);
        for a in &w.actors {
            assert!((1.5..=1.95).contains(&a.height));
        }
        let h0 = w.actors[0].height;
        assert!(w.actors.iter().any(|a| a.height != h0));
    }

    #[test]
    fn straight_line_walkers_keep_their_formation_and_turn_at_the_edge() {
        let mut w = World::new(&cfg(ActorPattern::StraightLine));
        let gap = |w: &World| {
            let (a, b) = (&w.actors[0], &w.actors[1]);
            (a.pos[0] - b.pos[0]).hypot(a.pos[1] - b.pos[1])
        };
        let g0 = gap(&w);
        let h0 = w.actors[0].heading;
        let mut turned = false;
        for _ in 0..2000 {
            w.step(0.05);
            turned |= wrap_pi(w.actors[0].heading - h0).abs() > 3.0;
            let hs: Vec<f64> = w.actors.iter().map(|a| a.heading).collect();
            assert!(hs.iter().all(|h| wrap_pi(h - hs[0]).abs() < 1e-9));
        }
        assert!(turned);
        assert!((gap(&w) - g0).abs() < 0.5);
    }

    #[test]
    fn cross_path_walkers_pass_near_the_centre() {
        let mut w = World::new(&cfg(ActorPattern::CrossPath));
        let mut closest = f64::MAX;
        for _ in 0..400 {
            w.step(0.05);
            let a = &w.actors[0];
            closest = closest.min(a.pos[0].hypot(a.pos[1]));
        }
        assert!(closest < 0.5, "{closest}");
    }

    #[test]
    fn group_walkers_stay_together_and_inside() {
        let mut w = World::new(&SimConfig {
            actors: 9,
            ..cfg(ActorPattern::Groups)
        });
        assert!((3..=5).contains(&w.groups.len()), "{}", w.groups.len());
        let start: Vec<[f64; 2]> = w.actors.iter().map(|a| a.pos).collect();
        for _ in 0..2000 {
            w.step(0.05);
            for a in &w.actors {
                assert!(a.pos[0].abs() <= 10.0 && a.pos[1].abs() <= 8.0, "{a:?}");
                let Motion::Group { group, .. } = a.motion else {
                    panic!("{a:?}")
                };
                let g = w.groups[group];
                let d = (a.pos[0] - g.pos[0]).hypot(a.pos[1] - g.pos[1]);
                assert!(d < 2.0, "{d} m from its group's centre");
            }
        }
        let moved = (w.actors.iter().zip(&start))
            .all(|(a, s)| (a.pos[0] - s[0]).hypot(a.pos[1] - s[1]) > 0.5);
        assert!(moved);
    }

    #[test]
    fn stop_and_go_walkers_both_stop_and_walk() {
        let mut w = World::new(&cfg(ActorPattern::StopAndGo));
        let (mut stood, mut walked) = (vec![0u32; 6], vec![0u32; 6]);
        for _ in 0..1000 {
            w.step(0.05);
            for (k, a) in w.actors.iter().enumerate() {
                assert!(a.pos[0].abs() <= 10.0 && a.pos[1].abs() <= 8.0, "{a:?}");
                match a.vel[0].hypot(a.vel[1]) {
                    0.0 => stood[k] += 1,
                    _ => walked[k] += 1,
                }
            }
        }
        // 50 s: every walker stood for at least a second and walked for at least two.
        assert!(stood.iter().all(|&n| n >= 20), "{stood:?}");
        assert!(walked.iter().all(|&n| n >= 40), "{walked:?}");
    }

    #[test]
    fn trees_are_apart() {
        let w = World::new(&SimConfig::default());
        assert_eq!(w.trees.len(), 8);
        for (i, a) in w.trees.iter().enumerate() {
            for b in &w.trees[..i] {
                let d = (a.pos[0] - b.pos[0]).hypot(a.pos[1] - b.pos[1]);
                assert!(d > a.canopy_radius + b.canopy_radius);
            }
        }
    }
}
