//! Appearance in the global tracker (`[global] appearance`, off by default): each per-drone
//! track's re-identification embedding (the running mean of its detections' embeddings,
//! L2-normalised, from `drone/{d}/track_embeddings`) travels with its targets, and
//! Algorithm 1 and the world SORT use the cosine distance of two appearances as an extra
//! cost with a weight and a gate:
//! - **Algorithm 1**: a detection that the cluster's kept camera would absorb goes to the
//!   kept detection of least `distance + weight * cosine distance`; one whose appearance is
//!   beyond the gate from every kept detection of its cluster (that has one) is not a
//!   duplicate but another person near it (two people within the radius, each camera seeing
//!   one of them, as where paths cross): it is kept, and the other cameras' detections of it
//!   in that cluster are absorbed into it.
//! - **World SORT**: a track remembers the newest appearance of each drone that fed it
//!   ([`Looks`]); a pair's cost is its distance plus `weight * cosine distance`, and a pair
//!   beyond the gate is forbidden (a remembered per-drone track too). The distance of two
//!   [`Looks`] compares the same camera's views where they share one (re-id across cameras
//!   is much weaker: `models/REID.md`), else the nearest pair across cameras.
//!
//! A target without an embedding (a preset other than `deepsort`, the embedder off) has no
//! appearance: every pair it is in costs and gates as without the option.

use ipc_types::messages::EMBEDDING_DIM;
use ipc_types::{Target, TrackEmbeddings};

/// A unit embedding.
pub type Vector = [f32; EMBEDDING_DIM];

/// Cosine distance of two unit vectors, 0 (same direction) to 2.
pub fn cosine_distance(a: &Vector, b: &Vector) -> f64 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    (1.0 - dot as f64).clamp(0.0, 2.0)
}

/// The appearance of an object as each camera (drone) saw it last.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Looks {
    views: Vec<(u32, Vector)>,
}

impl Looks {
    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    pub fn clear(&mut self) {
        self.views.clear();
    }

    /// Drone `drone`'s view, replacing its older one.
    pub fn set(&mut self, drone: u32, v: &Vector) {
        match self.views.iter_mut().find(|(d, _)| *d == drone) {
            Some(slot) => slot.1 = *v,
            None => self.views.push((drone, *v)),
        }
    }

    /// Every view of `other`, replacing this one's of the same drones.
    pub fn update_from(&mut self, other: &Looks) {
        for (d, v) in &other.views {
            self.set(*d, v);
        }
    }

    /// The views, by drone.
    pub fn views(&self) -> &[(u32, Vector)] {
        &self.views
    }

    /// The cosine distance of two appearances: the least over the views of a drone both
    /// have, else the least over all pairs; `None` when either has no view.
    pub fn distance(&self, other: &Looks) -> Option<f64> {
        let mut same: Option<f64> = None;
        let mut any: Option<f64> = None;
        for (da, a) in &self.views {
            for (db, b) in &other.views {
                let c = cosine_distance(a, b);
                if da == db {
                    same = Some(same.map_or(c, |s| s.min(c)));
                }
                any = Some(any.map_or(c, |s| s.min(c)));
            }
        }
        same.or(any)
    }
}

/// Appearance as a cost: `weight` per unit of cosine distance (in the units of the gating
/// distance: metres, or squared Mahalanobis), and the largest cosine distance a pair may have.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AppearanceCost {
    pub weight: f64,
    pub gate: f64,
}

/// The appearance of each target of a drone: its per-drone track's entry in the newest
/// `track_embeddings` message of that drone, as unit vectors (`None` = none).
pub fn join(
    targets: &[Target],
    msg: Option<&TrackEmbeddings>,
    out: &mut Vec<Option<Vector>>,
) -> usize {
    out.clear();
    let mut found = 0;
    for t in targets {
        let mut v = [0.0; EMBEDDING_DIM];
        let e = msg
            .and_then(|m| m.of(t.track_id))
            .filter(|e| e.unit_into(&mut v))
            .map(|_| v);
        found += e.is_some() as usize;
        out.push(e);
    }
    found
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Unit vector `i` of the basis, mixed with `mix` of unit vector `j`.
    pub(crate) fn look(i: usize, j: usize, mix: f32) -> Vector {
        let mut v = [0.0; EMBEDDING_DIM];
        v[i] = 1.0;
        v[j] += mix;
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.map(|x| x / n)
    }

    #[test]
    fn the_same_camera_is_compared_first() {
        let mut a = Looks::default();
        a.set(0, &look(0, 1, 0.0));
        a.set(1, &look(5, 1, 0.0));
        let mut b = Looks::default();
        b.set(0, &look(0, 2, 0.3));
        // Drone 0 in both: their distance, though drone 1's view of `a` is far.
        let d = a.distance(&b).unwrap_or(f64::NAN);
        assert!((d - (1.0 - 1.0 / 1.09f64.sqrt())).abs() < 1e-4, "{d}");
        // No drone in common: the nearest pair across cameras.
        let mut c = Looks::default();
        c.set(2, &look(5, 1, 0.0));
        assert!(a.distance(&c).unwrap_or(f64::NAN) < 1e-6);
        assert_eq!(a.distance(&Looks::default()), None);
        // A newer view replaces the drone's older one.
        a.set(0, &look(7, 1, 0.0));
        assert_eq!(a.views().len(), 2);
        assert!((a.distance(&b).unwrap_or(0.0) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn targets_join_their_tracks_embeddings_by_track_id() {
        let mut m = TrackEmbeddings::default();
        let v = look(3, 4, 0.5);
        let e = ipc_types::TrackEmbedding::quantise(7, &v).unwrap_or_else(|| panic!("q"));
        assert!(m.tracks.push(e));
        let targets = [
            Target {
                track_id: 7,
                ..Default::default()
            },
            Target {
                track_id: 8,
                ..Default::default()
            },
        ];
        let mut out = Vec::new();
        assert_eq!(join(&targets, Some(&m), &mut out), 1);
        assert_eq!(out.len(), 2);
        assert!(out[1].is_none());
        let got = out[0].unwrap_or([0.0; EMBEDDING_DIM]);
        assert!(cosine_distance(&got, &v) < 1e-3);
        assert_eq!(join(&targets, None, &mut out), 0);
        assert_eq!(out, vec![None, None]);
    }
}
