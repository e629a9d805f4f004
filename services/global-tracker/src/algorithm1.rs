//! The paper's Algorithm 1 ("Detections Selection Algorithm"), per timestep, as stated:
//!
//! ```text
//! while detections remain:
//!   compute the distance matrix of all remaining detections
//!   take the pair with the smallest distance
//!   the cluster: that pair and the remaining detections within `radius` of it
//!   find the camera with the most detections in the cluster
//!   if another camera has as many: keep the detections of the camera closest to them
//!   else keep that camera's detections; remove the rest of the cluster
//! ```
//!
//! Where the paper is silent this reads it so:
//! - "within `radius` of the pair" is within `radius` (strictly less, as the paper's
//!   `< 2 m`) of either detection of the pair; the cluster does not grow further
//!   (no chaining through its own members);
//! - when the closest remaining pair is itself `radius` or more apart, no two remaining
//!   detections are near each other: each is its own cluster and all are kept (as is a
//!   last single detection);
//! - "the closest camera" is the one whose position is nearest the centroid of its own
//!   detections in the cluster; a remaining tie goes to the lower drone id;
//! - equal pair distances are taken in input order (lower indices first).
//!
//! The distances between detections never change, so instead of recomputing the matrix
//! each round, every pair nearer than `radius` is found once (a grid of `radius` cells)
//! and sorted; the first pair of that list whose two detections both remain is exactly the
//! closest remaining pair. This gives the same selection as the literal loop in
//! O(n k log(n k)) instead of O(n^3) (a test checks it against the literal loop).
//!
//! With appearance ([`select_into_with`], `[global] appearance`), an absorbed detection goes
//! to the kept one of least `distance + weight * cosine distance`, and one whose appearance is
//! beyond the gate from every kept one of its cluster is kept as another object (see
//! [`crate::appearance`]).

use std::collections::HashMap;

use crate::appearance::{AppearanceCost, Vector, cosine_distance};

/// One localized target of one drone in a timestep, world ENU metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldDetection {
    pub drone: u32,
    /// The per-drone track id (0 = none).
    pub track_id: u64,
    pub x: f64,
    pub y: f64,
    /// Row-major 2x2 covariance of (x, y), m^2.
    pub cov: [f64; 4],
    /// Position of the camera that saw it, ENU metres.
    pub camera: [f64; 3],
}

/// What Algorithm 1 kept and what it removed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Selection {
    /// Indices of the kept detections, ascending.
    pub kept: Vec<usize>,
    /// Per detection: `None` if kept, else the index of the kept detection of its cluster
    /// nearest to it (the object it is taken to be a duplicate of).
    pub absorbed_by: Vec<Option<usize>>,
    /// Kept because their appearance differs from every kept detection of their cluster.
    pub by_appearance: usize,
}

/// Runs Algorithm 1 on one timestep's detections with cluster radius `radius` metres.
pub fn select(dets: &[WorldDetection], radius: f64) -> Selection {
    let mut sel = Selection::default();
    select_into(dets, radius, &mut sel, &mut Scratch::default());
    sel
}

/// Reusable buffers of [`select_into`].
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    pairs: Vec<(f64, u32, u32)>,
    grid: HashMap<(i64, i64), Vec<u32>>,
    alive: Vec<bool>,
    cluster: Vec<usize>,
    counts: Vec<(u32, usize)>,
    distinct: Vec<usize>,
}

/// [`select`] into `out`, reusing `scratch`.
pub fn select_into(dets: &[WorldDetection], radius: f64, out: &mut Selection, s: &mut Scratch) {
    select_into_with(dets, radius, None, out, s);
}

/// [`select_into`] with appearance: `looks[i]` is detection `i`'s (or `None`), used with the
/// weight and gate of `cost` (see the module documentation).
pub fn select_into_with(
    dets: &[WorldDetection],
    radius: f64,
    appearance: Option<(&[Option<Vector>], AppearanceCost)>,
    out: &mut Selection,
    s: &mut Scratch,
) {
    let n = dets.len();
    out.by_appearance = 0;
    out.kept.clear();
    out.absorbed_by.clear();
    out.absorbed_by.resize(n, None);
    s.alive.clear();
    s.alive.resize(n, true);
    close_pairs(dets, radius, s);

    let dist = |i: usize, j: usize| (dets[i].x - dets[j].x).hypot(dets[i].y - dets[j].y);
    let mut next_pair = 0;
    loop {
        // The closest pair whose detections both remain.
        let pair = loop {
            match s.pairs.get(next_pair) {
                None => break None,
                Some(&(_, i, j)) => {
                    next_pair += 1;
                    if s.alive[i as usize] && s.alive[j as usize] {
                        break Some((i as usize, j as usize));
                    }
                }
            }
        };
        let Some((a, b)) = pair else {
            break;
        };
        s.cluster.clear();
        s.cluster.extend((0..n).filter(|&k| {
            s.alive[k] && (k == a || k == b || dist(k, a) < radius || dist(k, b) < radius)
        }));
        let keep_drone = choose_camera(dets, &s.cluster, &mut s.counts);
        let first_kept = out.kept.len();
        for &k in &s.cluster {
            s.alive[k] = false;
            if dets[k].drone == keep_drone {
                out.kept.push(k);
            }
        }
        let kept_here = first_kept..out.kept.len();
        s.distinct.clear();
        for &k in &s.cluster {
            if dets[k].drone == keep_drone {
                continue;
            }
            let kept = &out.kept[kept_here.clone()];
            out.absorbed_by[k] = match appearance {
                None => kept
                    .iter()
                    .copied()
                    .min_by(|&p, &q| dist(k, p).total_cmp(&dist(k, q))),
                Some((looks, c)) => {
                    let app = |p: usize| match (looks.get(k).copied().flatten(), looks.get(p)) {
                        (Some(a), Some(Some(b))) => Some(cosine_distance(&a, b)),
                        _ => None,
                    };
                    let seen: Vec<f64> = kept.iter().filter_map(|&p| app(p)).collect();
                    if !seen.is_empty() && seen.iter().all(|&d| d > c.gate) {
                        s.distinct.push(k);
                        continue;
                    }
                    let cost = |p: usize| dist(k, p) + c.weight * app(p).unwrap_or(0.0);
                    kept.iter()
                        .copied()
                        .min_by(|&p, &q| cost(p).total_cmp(&cost(q)))
                }
            };
        }
        // Detections of another object: the first of them is kept, the other cameras' views
        // of it (within the gate) absorbed into it.
        if let Some((looks, c)) = appearance {
            let first_new = out.kept.len();
            for i in 0..s.distinct.len() {
                let k = s.distinct[i];
                let Some(a) = looks.get(k).copied().flatten() else {
                    continue;
                };
                let into = out.kept[first_new..]
                    .iter()
                    .copied()
                    .filter(|&p| dets[p].drone != dets[k].drone)
                    .filter_map(|p| {
                        let d = cosine_distance(&a, looks.get(p).copied().flatten().as_ref()?);
                        (d <= c.gate).then_some((dist(k, p) + c.weight * d, p))
                    })
                    .min_by(|x, y| x.0.total_cmp(&y.0));
                match into {
                    Some((_, p)) => out.absorbed_by[k] = Some(p),
                    None => {
                        out.kept.push(k);
                        out.by_appearance += 1;
                    }
                }
            }
        }
    }
    // No two remaining detections are within `radius`: every one is its own cluster.
    out.kept.extend((0..n).filter(|&k| s.alive[k]));
    out.kept.sort_unstable();
}

/// The drone whose detections a cluster keeps: most detections, then the camera nearest
/// the centroid of its detections, then the lower id.
fn choose_camera(
    dets: &[WorldDetection],
    cluster: &[usize],
    counts: &mut Vec<(u32, usize)>,
) -> u32 {
    counts.clear();
    for &k in cluster {
        match counts.iter_mut().find(|(d, _)| *d == dets[k].drone) {
            Some(c) => c.1 += 1,
            None => counts.push((dets[k].drone, 1)),
        }
    }
    let most = counts.iter().map(|c| c.1).max().unwrap_or(0);
    let camera_distance = |drone: u32| {
        let (mut sx, mut sy, mut m) = (0.0, 0.0, 0.0);
        let mut cam = [0.0; 3];
        for &k in cluster.iter().filter(|&&k| dets[k].drone == drone) {
            sx += dets[k].x;
            sy += dets[k].y;
            m += 1.0;
            cam = dets[k].camera;
        }
        let (cx, cy) = (sx / m, sy / m);
        ((cam[0] - cx).powi(2) + (cam[1] - cy).powi(2) + cam[2].powi(2)).sqrt()
    };
    counts
        .iter()
        .filter(|c| c.1 == most)
        .map(|c| (camera_distance(c.0), c.0))
        .min_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)))
        .map(|(_, d)| d)
        .unwrap_or(0)
}

/// Every pair of detections nearer than `radius`, sorted by distance then indices.
fn close_pairs(dets: &[WorldDetection], radius: f64, s: &mut Scratch) {
    s.pairs.clear();
    for v in s.grid.values_mut() {
        v.clear();
    }
    if radius.is_nan() || radius <= 0.0 || dets.len() < 2 {
        return;
    }
    let cell = |v: f64| (v / radius).floor() as i64;
    for (i, d) in dets.iter().enumerate() {
        s.grid
            .entry((cell(d.x), cell(d.y)))
            .or_default()
            .push(i as u32);
    }
    for (i, d) in dets.iter().enumerate() {
        let (cx, cy) = (cell(d.x), cell(d.y));
        for gx in cx - 1..=cx + 1 {
            for gy in cy - 1..=cy + 1 {
                let Some(list) = s.grid.get(&(gx, gy)) else {
                    continue;
                };
                for &j in list {
                    if (j as usize) <= i {
                        continue;
                    }
                    let e = &dets[j as usize];
                    let dd = (d.x - e.x).hypot(d.y - e.y);
                    if dd < radius {
                        s.pairs.push((dd, i as u32, j));
                    }
                }
            }
        }
    }
    s.pairs
        .sort_unstable_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)).then(p.2.cmp(&q.2)));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(drone: u32, x: f64, y: f64, camera: [f64; 3]) -> WorldDetection {
        WorldDetection {
            drone,
            track_id: 0,
            x,
            y,
            cov: [0.01, 0.0, 0.0, 0.01],
            camera,
        }
    }

    const CAM: [[f64; 3]; 4] = [
        [15.0, 15.0, 15.0],
        [-15.0, 15.0, 15.0],
        [-15.0, -15.0, 15.0],
        [15.0, -15.0, 15.0],
    ];

    fn d(drone: u32, x: f64, y: f64) -> WorldDetection {
        det(drone, x, y, CAM[drone as usize])
    }

    /// Algorithm 1 exactly as printed: recompute the distance matrix every round.
    fn literal(dets: &[WorldDetection], radius: f64) -> Vec<usize> {
        let mut remaining: Vec<usize> = (0..dets.len()).collect();
        let mut kept = Vec::new();
        let dist = |i: usize, j: usize| (dets[i].x - dets[j].x).hypot(dets[i].y - dets[j].y);
        while !remaining.is_empty() {
            let mut best: Option<(f64, usize, usize)> = None;
            for (p, &i) in remaining.iter().enumerate() {
                for &j in &remaining[p + 1..] {
                    let dd = dist(i, j);
                    if best.is_none_or(|b| dd < b.0) {
                        best = Some((dd, i, j));
                    }
                }
            }
            let Some((dd, a, b)) = best.filter(|b| b.0 < radius) else {
                kept.append(&mut remaining);
                break;
            };
            let _ = dd;
            let cluster: Vec<usize> = remaining
                .iter()
                .copied()
                .filter(|&k| k == a || k == b || dist(k, a) < radius || dist(k, b) < radius)
                .collect();
            let mut counts = Vec::new();
            let drone = choose_camera(dets, &cluster, &mut counts);
            kept.extend(cluster.iter().copied().filter(|&k| dets[k].drone == drone));
            remaining.retain(|k| !cluster.contains(k));
        }
        kept.sort_unstable();
        kept
    }

    #[test]
    fn one_person_seen_by_four_cameras_is_kept_once_from_the_nearest_camera() {
        // Each camera sees the person once (a tie of one detection each); the person
        // stands nearest drone 2's corner.
        let dets = [
            d(0, -5.1, -5.0),
            d(1, -5.0, -4.9),
            d(2, -4.9, -5.1),
            d(3, -5.0, -5.0),
        ];
        let s = select(&dets, 2.0);
        assert_eq!(s.kept, vec![2]);
        assert_eq!(s.absorbed_by, vec![Some(2), Some(2), None, Some(2)]);
    }

    #[test]
    fn the_camera_with_most_detections_in_a_cluster_wins_over_a_nearer_one() {
        // Two people 1 m apart: drone 0 (far) sees both, drone 2 (near) only one.
        let dets = [d(0, -5.0, -5.0), d(0, -6.0, -5.0), d(2, -5.05, -5.0)];
        let s = select(&dets, 2.0);
        assert_eq!(s.kept, vec![0, 1]);
        assert_eq!(s.absorbed_by[2], Some(0));
    }

    #[test]
    fn a_tie_of_several_detections_goes_to_the_nearer_camera() {
        let dets = [
            d(0, 4.0, 4.0),
            d(0, 5.0, 4.0),
            d(1, 4.1, 4.0),
            d(1, 5.1, 4.0),
        ];
        // Drone 0's corner (15, 15) is nearer (4.5, 4) than drone 1's (-15, 15).
        assert_eq!(select(&dets, 2.0).kept, vec![0, 1]);
        let far = [
            d(0, -4.0, 4.0),
            d(0, -5.0, 4.0),
            d(1, -4.1, 4.0),
            d(1, -5.1, 4.0),
        ];
        assert_eq!(select(&far, 2.0).kept, vec![2, 3]);
    }

    #[test]
    fn an_exact_tie_in_camera_distance_goes_to_the_lower_drone_id() {
        // On the y axis, drones 0 and 1 are equally far.
        let dets = [d(1, 0.0, 3.0), d(0, 0.0, 3.0)];
        assert_eq!(select(&dets, 2.0).kept, vec![1]);
        let dets = [d(0, 0.0, 3.0), d(1, 0.0, 3.0)];
        assert_eq!(select(&dets, 2.0).kept, vec![0]);
    }

    #[test]
    fn clusters_do_not_chain_beyond_the_radius_of_the_closest_pair() {
        // A chain of detections 1.9 m apart along x from two cameras: the closest pair is
        // (0, 1) at 0.1 m; the one at 1.95 m from 1 is in that cluster, the one beyond is
        // not, and forms its own.
        let dets = [
            d(0, 0.0, 0.0),
            d(1, 0.1, 0.0),
            d(1, 2.05, 0.0),
            d(0, 3.95, 0.0),
        ];
        let s = select(&dets, 2.0);
        // Cluster {0, 1, 2}: drone 1 has two detections there, drone 0 one.
        assert_eq!(s.kept, vec![1, 2, 3]);
        assert_eq!(s.absorbed_by[0], Some(1));
        // At exactly the radius a detection is not near (the paper's "< 2 m").
        let dets = [d(0, 0.0, 0.0), d(1, 0.0, 2.0)];
        assert_eq!(select(&dets, 2.0).kept, vec![0, 1]);
        // Just under it, it is.
        let dets = [d(0, 0.0, 0.0), d(1, 0.0, 1.999)];
        assert_eq!(select(&dets, 2.0).kept.len(), 1);
    }

    #[test]
    fn one_camera_only_keeps_everything_it_sees() {
        // However close its own detections are, one camera's cluster keeps them all.
        let dets = [
            d(3, 0.0, 0.0),
            d(3, 0.5, 0.0),
            d(3, 0.9, 0.3),
            d(3, 10.0, 10.0),
        ];
        let s = select(&dets, 2.0);
        assert_eq!(s.kept, vec![0, 1, 2, 3]);
        assert!(s.absorbed_by.iter().all(Option::is_none));
        assert!(select(&[], 2.0).kept.is_empty());
        assert_eq!(select(&dets[..1], 2.0).kept, vec![0]);
    }

    #[test]
    fn the_cluster_radius_is_a_parameter() {
        let dets = [d(0, 0.0, 0.0), d(1, 2.5, 0.0)];
        assert_eq!(select(&dets, 2.0).kept, vec![0, 1]);
        assert_eq!(select(&dets, 3.0).kept.len(), 1);
    }

    #[test]
    fn matches_the_literal_loop_on_random_scenes() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..300 {
            let people = rng.random_range(0..12);
            let mut dets = Vec::new();
            for _ in 0..people {
                let (px, py) = (rng.random_range(-6.0..6.0), rng.random_range(-6.0..6.0));
                for drone in 0..4u32 {
                    if rng.random_bool(0.7) {
                        dets.push(d(
                            drone,
                            px + rng.random_range(-0.6..0.6),
                            py + rng.random_range(-0.6..0.6),
                        ));
                    }
                }
            }
            let r = rng.random_range(0.5..3.0);
            assert_eq!(select(&dets, r).kept, literal(&dets, r), "{dets:?} r={r}");
        }
    }

    #[test]
    fn a_detection_that_looks_like_no_kept_one_is_another_object() {
        use crate::appearance::tests::look;
        // Two people 1 m apart: drone 0 sees both (its detections are kept), drone 2 sees
        // the first, drones 1 and 3 a third person 1.2 m from the first whom drone 0 misses.
        let dets = [
            d(0, -5.0, -5.0),
            d(0, -6.0, -5.0),
            d(2, -5.05, -5.0),
            d(1, -5.0, -3.8),
            d(3, -5.1, -3.85),
        ];
        let (p1, p2, p3) = (look(0, 1, 0.1), look(1, 0, 0.1), look(2, 0, 0.1));
        let looks = [Some(p1), Some(p2), Some(p1), Some(p3), Some(p3)];
        let cost = AppearanceCost {
            weight: 2.0,
            gate: 0.5,
        };
        // Without appearance the third person is absorbed into the first.
        let plain = select(&dets, 2.0);
        assert_eq!(plain.kept, vec![0, 1]);
        assert_eq!(plain.absorbed_by[3], Some(0));
        let mut s = Selection::default();
        select_into_with(
            &dets,
            2.0,
            Some((&looks, cost)),
            &mut s,
            &mut Scratch::default(),
        );
        assert_eq!(s.kept, vec![0, 1, 3]);
        assert_eq!(s.by_appearance, 1);
        assert_eq!(s.absorbed_by, vec![None, None, Some(0), None, Some(3)]);
        // Without embeddings (a preset without appearance) nothing changes.
        let none = [None; 5];
        select_into_with(
            &dets,
            2.0,
            Some((&none, cost)),
            &mut s,
            &mut Scratch::default(),
        );
        assert_eq!(
            (s.kept.clone(), s.absorbed_by.clone()),
            (plain.kept, plain.absorbed_by)
        );
    }
}
