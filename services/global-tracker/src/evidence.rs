//! Multi-view evidence (`[global] multi_view_evidence`, off by default): a world object
//! that lies inside the ground footprints of several drones' cameras but is reported by
//! only one of them for a long time is held back from the count until another camera
//! confirms it or it moves like a person.
//!
//! A detector's false positive on a fixed thing (a tree trunk seen as a person from one
//! side) is one camera's object that stays in one place while the other cameras, looking
//! at the same ground, see nothing there. A real person hidden from all cameras but one
//! (by trees) walks: it leaves its first place. So, per world track:
//! - **Confirmed by another camera**: at least two drones have each fed it in `min_hits`
//!   steps of its life (not necessarily at once: a hand-over counts).
//! - **Moved like a person**: its filtered position went at least `evidence_move_m` from
//!   where it was first seen, no faster than `evidence_max_speed_mps` on average (a track
//!   pulled across by a passing detection's jump is not a walk).
//! - **Lonely time**: the seconds it was matched with the targets of one drone only while
//!   some other reporting camera's footprint (its image, `view_margin_px` inside the border,
//!   projected on the ground plane) held it. An object outside every other camera's
//!   footprint gains none: one camera is all that can see it there.
//! - **Held back**: neither confirmed nor moved, and lonely for `evidence_after_s`; or born
//!   at a place where a held-back track stood in the last `evidence_memory_s` (so a false
//!   object that dies and is born again in the same place is not counted afresh). Once
//!   confirmed or moved, a track is never held back again.
//!
//! Nothing here touches the tracking itself: held-back tracks live, match and keep their
//! ids as before; only the count (and [`WorldTrack::counted`]) leaves them out.

use std::collections::HashMap;

use ipc_types::{CameraInfo, Pose};
use nalgebra::Point3;

use crate::settings::GlobalConfig;
use crate::world_sort::{WorldSort, WorldTrack};

/// One camera of a step: its drone, pose and camera model.
pub type View = (u32, Pose, CameraInfo);

/// What the rule knows of one world track.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackEvidence {
    /// Where it was first seen (its filtered position then).
    pub anchor: [f64; 2],
    /// Seconds since it was first seen.
    pub age_s: f64,
    /// Steps in which each drone fed it: (drone, steps).
    pub drone_hits: Vec<(u32, u32)>,
    /// Seconds matched with one drone only while inside another camera's footprint.
    pub lonely_s: f64,
    /// Farthest it went from its anchor, metres.
    pub moved_m: f64,
    /// Confirmed by a second camera or moved like a person: counted as SORT counts it.
    pub vouched: bool,
    /// Born at a place where a held-back track stood.
    pub from_spot: bool,
    /// Left out of the count at the last step.
    pub held_back: bool,
}

impl TrackEvidence {
    /// Drones that fed it in at least `min_hits` steps.
    pub fn confirming_drones(&self, min_hits: u32) -> usize {
        self.drone_hits
            .iter()
            .filter(|(_, n)| *n >= min_hits)
            .count()
    }
}

/// A place where a held-back track stood, and when last.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Spot {
    x: f64,
    y: f64,
    last_s: f64,
}

/// What one step of the rule did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EvidenceReport {
    /// Tracks SORT counted that the rule left out.
    pub held_back: usize,
    /// Tracks that became vouched this step.
    pub vouched: usize,
}

/// The rule's state across steps; see the module documentation.
#[derive(Debug, Clone)]
pub struct Evidence {
    s: GlobalConfig,
    ground_z: f64,
    tracks: HashMap<u64, TrackEvidence>,
    spots: Vec<Spot>,
    time_s: f64,
}

impl Evidence {
    /// The rule with the `[global]` settings `s`, over the ground plane at `ground_z`.
    pub fn new(s: GlobalConfig, ground_z: f64) -> Self {
        Self {
            s,
            ground_z,
            tracks: HashMap::new(),
            spots: Vec::new(),
            time_s: 0.0,
        }
    }

    /// The evidence of world track `id`, if it is live.
    pub fn track(&self, id: u64) -> Option<&TrackEvidence> {
        self.tracks.get(&id)
    }

    /// One step `dt_s` after the last, after `sort`'s update, with the cameras that
    /// reported in it: updates each track's evidence and leaves the held-back ones out of
    /// `sort`'s count.
    pub fn apply(&mut self, sort: &mut WorldSort, dt_s: f64, views: &[View]) -> EvidenceReport {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        self.time_s += dt;
        let mut rep = EvidenceReport::default();
        let live: std::collections::HashSet<u64> = sort.tracks().iter().map(|t| t.id).collect();
        self.tracks.retain(|id, _| live.contains(id));
        let memory = self.s.evidence_memory_s;
        let now = self.time_s;
        self.spots.retain(|p| now - p.last_s <= memory);
        let mut hold: Vec<u64> = Vec::new();
        for t in sort.tracks() {
            let held = self.track_step(t, dt, views, &mut rep);
            if held {
                hold.push(t.id);
            }
        }
        rep.held_back = sort.leave_out_of_count(|t| hold.contains(&t.id));
        rep
    }

    /// One track's step; returns whether it is held back.
    fn track_step(
        &mut self,
        t: &WorldTrack,
        dt: f64,
        views: &[View],
        rep: &mut EvidenceReport,
    ) -> bool {
        let p = t.position();
        let radius = self.s.cluster_radius_m.max(self.s.gate_m);
        let near_spot = |spots: &[Spot]| {
            spots
                .iter()
                .any(|s| (s.x - p[0]).hypot(s.y - p[1]) <= radius)
        };
        let e = match self.tracks.entry(t.id) {
            std::collections::hash_map::Entry::Occupied(o) => o.into_mut(),
            std::collections::hash_map::Entry::Vacant(v) => v.insert(TrackEvidence {
                anchor: p,
                from_spot: near_spot(&self.spots),
                ..TrackEvidence::default()
            }),
        };
        e.age_s += dt;
        let matched = t.time_since_update == 0;
        let mut fed: Vec<u32> = Vec::new();
        if matched {
            for (d, _) in &t.sources {
                if !fed.contains(d) {
                    fed.push(*d);
                }
            }
            for d in &fed {
                match e.drone_hits.iter_mut().find(|(x, _)| x == d) {
                    Some(h) => h.1 += 1,
                    None => e.drone_hits.push((*d, 1)),
                }
            }
        }
        e.moved_m = e
            .moved_m
            .max((p[0] - e.anchor[0]).hypot(p[1] - e.anchor[1]));
        if !e.vouched {
            let confirmed = e.confirming_drones(self.s.min_hits) >= 2;
            let walked = e.moved_m >= self.s.evidence_move_m
                && e.moved_m <= self.s.evidence_max_speed_mps * e.age_s.max(dt);
            if confirmed || walked {
                e.vouched = true;
                rep.vouched += 1;
            }
        }
        if e.vouched {
            e.held_back = false;
            return false;
        }
        if matched && fed.len() == 1 {
            let (margin, gz) = (self.s.view_margin_px, self.ground_z);
            let watched_by_another = views
                .iter()
                .any(|(d, pose, cam)| !fed.contains(d) && sees(pose, cam, margin, gz, p[0], p[1]));
            if watched_by_another {
                e.lonely_s += dt;
            }
        }
        let held = e.from_spot || e.lonely_s >= self.s.evidence_after_s;
        if held && !e.held_back {
            tracing::debug!(
                id = t.id,
                x = p[0],
                y = p[1],
                lonely_s = e.lonely_s,
                moved_m = e.moved_m,
                from_spot = e.from_spot,
                "multi-view evidence: one camera's still object held back from the count"
            );
        }
        e.held_back = held;
        if held {
            match self
                .spots
                .iter_mut()
                .find(|s| (s.x - p[0]).hypot(s.y - p[1]) <= radius)
            {
                Some(s) => {
                    s.last_s = self.time_s;
                }
                None => self.spots.push(Spot {
                    x: p[0],
                    y: p[1],
                    last_s: self.time_s,
                }),
            }
        }
        held
    }
}

/// Whether the camera `cam` at `pose` sees the ground point `(x, y)` (on the plane
/// `z = ground_z`) at least `margin` pixels inside its image: its ground footprint.
pub fn sees(pose: &Pose, cam: &CameraInfo, margin: f64, ground_z: f64, x: f64, y: f64) -> bool {
    match cam.project(pose, &Point3::new(x, y, ground_z)) {
        Some((u, v, _)) => {
            u >= margin
                && v >= margin
                && u <= cam.width as f64 - margin
                && v <= cam.height as f64 - margin
        }
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use ipc_types::{Target, TrackState};

    use super::*;
    use crate::fusion::{DroneInput, Fusion};

    fn camera() -> CameraInfo {
        CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 57f64.to_radians())
    }

    /// Four drones at the corners of a 30 m square, 15 m up, facing the centre.
    fn views() -> Vec<View> {
        [(15.0, 15.0), (-15.0, 15.0), (-15.0, -15.0), (15.0, -15.0)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y)): (usize, &(f64, f64))| {
                let pose = Pose {
                    x,
                    y,
                    z: 15.0,
                    yaw: (-y).atan2(-x),
                    ..Default::default()
                };
                (i as u32, pose, camera())
            })
            .collect()
    }

    fn target(id: u64, x: f64, y: f64) -> Target {
        Target {
            track_id: id,
            x,
            y,
            cov: [0.04, 0.0, 0.0, 0.04],
            track_state: TrackState::Confirmed as u32,
            ..Default::default()
        }
    }

    fn config(on: bool) -> GlobalConfig {
        GlobalConfig {
            multi_view_evidence: on,
            ..GlobalConfig::default()
        }
    }

    /// Runs `steps` steps of 0.1 s from step `k0`: drone `d` reports the targets
    /// `seen(k, d)`. Returns the count of every step.
    fn run(
        f: &mut Fusion,
        k0: u64,
        steps: u64,
        seen: impl Fn(u64, u32) -> Vec<Target>,
    ) -> Vec<usize> {
        let v = views();
        (k0..k0 + steps)
            .map(|k| {
                let per: Vec<Vec<Target>> = v.iter().map(|(d, _, _)| seen(k, *d)).collect();
                let inputs: Vec<DroneInput> = v
                    .iter()
                    .zip(&per)
                    .map(|((d, pose, cam), t)| DroneInput {
                        drone: *d,
                        pose: *pose,
                        camera: *cam,
                        targets: t,
                    })
                    .collect();
                f.step((k + 1) * 100_000_000, 0.1, &inputs).count
            })
            .collect()
    }

    #[test]
    fn a_still_object_of_one_camera_in_every_footprint_is_held_back() {
        // (1, 2) lies in all four cameras' footprints.
        for (_, pose, cam) in views() {
            assert!(sees(&pose, &cam, 10.0, 0.0, 1.0, 2.0));
        }
        let only_drone_0 = |_: u64, d: u32| {
            if d == 0 {
                vec![target(7, 1.0, 2.0)]
            } else {
                vec![]
            }
        };
        // Without the option it is counted all along.
        let mut plain = Fusion::new(config(false), 0.0);
        assert!(run(&mut plain, 0, 50, only_drone_0).iter().all(|&c| c == 1));
        let mut f = Fusion::new(config(true), 0.0);
        let counts = run(&mut f, 0, 50, only_drone_0);
        // Counted at first (one camera may be first to see someone), then held back once
        // it was alone for evidence_after_s (2 s, 20 steps).
        assert!(counts[..19].iter().all(|&c| c == 1), "{counts:?}");
        assert!(counts[20..].iter().all(|&c| c == 0), "{counts:?}");
        let id = f.sort().tracks()[0].id;
        let e = f.evidence().unwrap().track(id).unwrap();
        assert!(e.held_back && !e.vouched, "{e:?}");
        assert!(e.moved_m < 0.01, "{e:?}");
        assert!(!f.sort().tracks()[0].counted);
    }

    #[test]
    fn a_second_camera_confirms_a_held_back_object() {
        let mut f = Fusion::new(config(true), 0.0);
        let alone = run(&mut f, 0, 30, |_, d| {
            if d == 0 {
                vec![target(7, 1.0, 2.0)]
            } else {
                vec![]
            }
        });
        assert_eq!(alone.last(), Some(&0));
        // Drone 2 sees it too (its own localization, 0.3 m off): counted again after
        // min_hits (3) steps of drone 2's, and for good: drone 2 may lose it again.
        let both = run(&mut f, 30, 10, |_, d| match d {
            0 => vec![target(7, 1.0, 2.0)],
            2 => vec![target(31, 1.3, 2.0)],
            _ => vec![],
        });
        assert_eq!(both[..2], [0, 0], "{both:?}");
        assert!(both[2..].iter().all(|&c| c == 1), "{both:?}");
        let again = run(&mut f, 40, 40, |_, d| {
            if d == 0 {
                vec![target(7, 1.0, 2.0)]
            } else {
                vec![]
            }
        });
        assert!(again.iter().all(|&c| c == 1), "{again:?}");
        let id = f.sort().tracks()[0].id;
        let e = f.evidence().unwrap().track(id).unwrap();
        assert!(e.vouched && e.confirming_drones(3) == 2, "{e:?}");
    }

    #[test]
    fn a_walking_object_of_one_camera_counts() {
        let mut f = Fusion::new(config(true), 0.0);
        // 1.2 m/s across the middle, seen by drone 1 only (the others' view blocked).
        let counts = run(&mut f, 0, 100, |k, d| {
            if d == 1 {
                vec![target(5, -6.0 + 0.12 * k as f64, 0.5)]
            } else {
                vec![]
            }
        });
        assert!(counts.iter().all(|&c| c == 1), "{counts:?}");
        let id = f.sort().tracks()[0].id;
        let e = f.evidence().unwrap().track(id).unwrap();
        assert!(e.vouched && e.moved_m > 10.0, "{e:?}");
    }

    #[test]
    fn an_object_outside_the_other_footprints_counts() {
        // A ground point that drone 0's camera sees and no other camera does.
        let v = views();
        let (m, gz) = (10.0, 0.0);
        let p = (-40..=40)
            .flat_map(|i| (-40..=40).map(move |j| (i as f64 * 0.5, j as f64 * 0.5)))
            .find(|&(x, y)| {
                sees(&v[0].1, &v[0].2, m, gz, x, y)
                    && v[1..]
                        .iter()
                        .all(|(_, pose, cam)| !sees(pose, cam, m, gz, x, y))
            })
            .expect("a point only drone 0 sees");
        let mut f = Fusion::new(config(true), 0.0);
        let counts = run(&mut f, 0, 100, |_, d| {
            if d == 0 {
                vec![target(7, p.0, p.1)]
            } else {
                vec![]
            }
        });
        assert!(counts.iter().all(|&c| c == 1), "{p:?} {counts:?}");
        let e = f
            .evidence()
            .unwrap()
            .track(f.sort().tracks()[0].id)
            .unwrap();
        assert_eq!((e.lonely_s, e.vouched), (0.0, false), "{e:?}");
    }

    #[test]
    fn a_false_object_born_again_in_its_place_is_held_back_at_once() {
        let mut f = Fusion::new(config(true), 0.0);
        let trunk = |_: u64, d: u32| {
            if d == 3 {
                vec![target(9, -2.0, 3.0)]
            } else {
                vec![]
            }
        };
        assert_eq!(run(&mut f, 0, 30, trunk).last(), Some(&0));
        // Unseen for longer than max_age (10 steps): the track goes.
        run(&mut f, 30, 15, |_, _| vec![]);
        assert!(f.sort().tracks().is_empty());
        // Back in the same place under a new per-drone id: never counted.
        let back = run(&mut f, 45, 30, |_, d| {
            if d == 3 {
                vec![target(12, -2.2, 3.1)]
            } else {
                vec![]
            }
        });
        assert!(back.iter().all(|&c| c == 0), "{back:?}");
        // After evidence_memory_s (here 0.2 s) without it, the place is forgotten.
        let cfg = GlobalConfig {
            evidence_memory_s: 0.2,
            ..config(true)
        };
        let mut f = Fusion::new(cfg, 0.0);
        run(&mut f, 0, 30, trunk);
        run(&mut f, 30, 15, |_, _| vec![]);
        let back = run(&mut f, 45, 5, trunk);
        assert_eq!(back.last(), Some(&1), "{back:?}");
    }

    #[test]
    fn the_options_keys_and_ranges() {
        let text = "[global]\nmulti_view_evidence = true\nevidence_after_s = 3.5\n\
                    evidence_move_m = 2.0\n[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";
        let c: GlobalConfig = ipc_types::DeploymentConfig::parse(text, "t.toml")
            .unwrap()
            .section()
            .unwrap();
        assert!(c.multi_view_evidence);
        assert_eq!((c.evidence_after_s, c.evidence_move_m), (3.5, 2.0));
        let bad =
            "[global]\nevidence_max_speed_mps = 0.0\n[[drone]]\nid = 0\nstart = [0.0, 0.0, 20.0]\n";
        let e = ipc_types::DeploymentConfig::parse(bad, "t.toml")
            .unwrap()
            .section::<GlobalConfig>()
            .unwrap_err();
        assert_eq!(e.key, "global.evidence_max_speed_mps");
    }
}
