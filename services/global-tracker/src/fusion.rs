//! One global-tracker step: every drone's targets of a timestep -> Algorithm 1 -> the
//! measurements (the kept detections, or with covariance fusion the kept ones fused with
//! what they absorbed) -> [`WorldSort`] -> a `global/tracks` message.

use ipc_types::{
    CameraInfo, Contributor, GlobalTrack, GlobalTracks, MAX_CONTRIBUTORS, Pose, Target,
    TrackEmbeddings, TrackState,
};
use nalgebra::{Matrix2, Vector2};

use crate::algorithm1::{self, Scratch, Selection, WorldDetection};
use crate::appearance::{self, AppearanceCost, Looks, Vector};
use crate::evidence::{self, Evidence, EvidenceReport};
use crate::settings::{GlobalConfig, GlobalFusion};
use crate::world_sort::{Measurement, UpdateReport, WorldSort};

/// One drone's targets in a timestep, with the pose and camera they were seen with.
#[derive(Debug, Clone, Copy)]
pub struct DroneInput<'a> {
    pub drone: u32,
    pub pose: Pose,
    pub camera: CameraInfo,
    pub targets: &'a [Target],
}

/// What one step did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepReport {
    /// Targets of all drones that entered the step.
    pub detections: usize,
    /// Left by Algorithm 1.
    pub kept: usize,
    /// Targets skipped: non-finite, or not confirmed with `confirmed_only`.
    pub skipped: usize,
    /// Removed by Algorithm 1 but restored as objects of their own (their per-drone
    /// tracks feed other global tracks).
    pub restored: usize,
    /// Absorbed by Algorithm 1 but split off as other people (`split_chi2`).
    pub split: usize,
    /// Objects Algorithm 1 left apart, joined into another as views of one person
    /// (`join_chi2`).
    pub joined: usize,
    pub sort: UpdateReport,
    /// What multi-view evidence held back (with `multi_view_evidence`).
    pub evidence: EvidenceReport,
    /// Targets that came with an appearance (with `appearance`).
    pub with_appearance: usize,
    /// Kept by Algorithm 1 as objects of their own for their appearance.
    pub kept_by_appearance: usize,
    /// Confirmed objects (the count).
    pub count: usize,
}

/// Why a target cannot be used.
fn usable(t: &Target) -> bool {
    t.x.is_finite() && t.y.is_finite() && t.cov.iter().all(|v| v.is_finite())
}

/// The global tracker's state across timesteps.
#[derive(Debug, Clone)]
pub struct Fusion {
    s: GlobalConfig,
    /// Ground plane height, for what a camera can see (`[localizer] ground_z`).
    ground_z: f64,
    sort: WorldSort,
    dets: Vec<WorldDetection>,
    selection: Selection,
    scratch: Scratch,
    meas: Vec<Measurement>,
    last_time_s: Option<f64>,
    /// Cameras of the last step, for what they see.
    views: Vec<(Pose, CameraInfo)>,
    drones_mask: u32,
    step: u64,
    time_ns: u64,
    /// Absorbed detections restored as objects of their own in the last step.
    restored: usize,
    /// `join_chi2`'s candidate pairs (squared distance, i, j) and joined-away measurements,
    /// kept between steps so that a step allocates nothing.
    join_pairs: Vec<(f64, usize, usize)>,
    join_gone: Vec<bool>,
    /// Absorbed detections split off as other people in the last step.
    split: usize,
    /// Multi-view evidence, with `multi_view_evidence`.
    evidence: Option<Evidence>,
    /// Cameras of the last step with their drones, for the evidence.
    drone_views: Vec<evidence::View>,
    /// Per detection of `dets`, its appearance (with `appearance`).
    looks: Vec<Option<Vector>>,
    /// One drone's targets' appearances, joined.
    joined: Vec<Option<Vector>>,
}

impl Fusion {
    /// A fusion with no track yet, on the `[global]` section `s`, for targets standing on
    /// the ground plane at `ground_z` (the `[localizer]`'s).
    pub fn new(s: GlobalConfig, ground_z: f64) -> Self {
        Self {
            s,
            ground_z,
            sort: WorldSort::new(s),
            dets: Vec::new(),
            selection: Selection::default(),
            scratch: Scratch::default(),
            meas: Vec::new(),
            last_time_s: None,
            views: Vec::new(),
            drones_mask: 0,
            step: 0,
            time_ns: 0,
            restored: 0,
            join_pairs: Vec::new(),
            join_gone: Vec::new(),
            split: 0,
            evidence: s.multi_view_evidence.then(|| Evidence::new(s, ground_z)),
            drone_views: Vec::new(),
            looks: Vec::new(),
            joined: Vec::new(),
        }
    }

    /// The multi-view evidence, when `multi_view_evidence` is on.
    pub fn evidence(&self) -> Option<&Evidence> {
        self.evidence.as_ref()
    }

    pub fn settings(&self) -> &GlobalConfig {
        &self.s
    }

    pub fn sort(&self) -> &WorldSort {
        &self.sort
    }

    /// The detections of the last step and what Algorithm 1 made of them.
    pub fn last_selection(&self) -> (&[WorldDetection], &Selection) {
        (&self.dets, &self.selection)
    }

    /// One timestep at capture time `time_ns` (monotonic ns) from the drones that reported
    /// in it. The first step is taken to follow a step of `first_dt_s`.
    pub fn step(&mut self, time_ns: u64, first_dt_s: f64, inputs: &[DroneInput]) -> StepReport {
        self.step_with(time_ns, first_dt_s, inputs, &[])
    }

    /// [`Fusion::step`] with the appearance of each drone's tracks: `appearance[i]` is the
    /// newest `track_embeddings` message of `inputs[i]`'s drone (`None`, or past the end:
    /// none). Used with `appearance` only.
    pub fn step_with(
        &mut self,
        time_ns: u64,
        first_dt_s: f64,
        inputs: &[DroneInput],
        appearance: &[Option<&TrackEmbeddings>],
    ) -> StepReport {
        let mut rep = StepReport::default();
        let time_s = time_ns as f64 * 1e-9;
        let dt = match self.last_time_s {
            Some(t) => time_s - t,
            None => first_dt_s,
        };
        self.last_time_s = Some(match self.last_time_s {
            Some(t) => t.max(time_s),
            None => time_s,
        });
        self.step += 1;
        self.time_ns = time_ns;
        self.dets.clear();
        self.views.clear();
        self.drone_views.clear();
        self.looks.clear();
        self.drones_mask = 0;
        for (i, inp) in inputs.iter().enumerate() {
            self.joined.clear();
            if self.s.appearance {
                let msg = appearance.get(i).copied().flatten();
                rep.with_appearance += appearance::join(inp.targets, msg, &mut self.joined);
            }
            if inp.drone < 32 {
                self.drones_mask |= 1 << inp.drone;
            }
            self.views.push((inp.pose, inp.camera));
            self.drone_views.push((inp.drone, inp.pose, inp.camera));
            let camera = [inp.pose.x, inp.pose.y, inp.pose.z];
            for (k, t) in inp.targets.iter().enumerate() {
                rep.detections += 1;
                let state_ok = !self.s.confirmed_only
                    || match TrackState::from_wire(t.track_state) {
                        Some(TrackState::Confirmed) => true,
                        Some(TrackState::Lost) => {
                            (1..=self.s.coast_frames).contains(&t.frames_since_update)
                        }
                        _ => false,
                    };
                if !usable(t) || !state_ok {
                    rep.skipped += 1;
                    continue;
                }
                self.dets.push(WorldDetection {
                    drone: inp.drone,
                    track_id: t.track_id,
                    x: t.x,
                    y: t.y,
                    cov: t.cov,
                    camera,
                });
                self.looks.push(self.joined.get(k).copied().flatten());
            }
        }
        let cost = AppearanceCost {
            weight: self.s.appearance_weight,
            gate: self.s.appearance_gate,
        };
        algorithm1::select_into_with(
            &self.dets,
            self.s.cluster_radius_m,
            self.s.appearance.then_some((&self.looks[..], cost)),
            &mut self.selection,
            &mut self.scratch,
        );
        rep.kept = self.selection.kept.len();
        rep.kept_by_appearance = self.selection.by_appearance;
        self.restored = 0;
        self.split = 0;
        self.build_measurements();
        rep.restored = self.restored;
        rep.split = self.split;
        rep.joined = self.join_views();
        let (views, margin, gz) = (&self.views, self.s.view_margin_px, self.ground_z);
        let sees = |x: f64, y: f64| sees_any(views, margin, gz, x, y);
        rep.sort = self.sort.update(dt, &self.meas, sees);
        if let Some(e) = &mut self.evidence {
            rep.evidence = e.apply(&mut self.sort, dt, &self.drone_views);
        }
        rep.count = self.sort.count();
        rep
    }

    fn build_measurements(&mut self) {
        let sel = &self.selection;
        // Reuse the measurement buffers.
        self.meas.truncate(sel.kept.len());
        while self.meas.len() < sel.kept.len() {
            self.meas.push(Measurement {
                x: 0.0,
                y: 0.0,
                cov: [0.0; 4],
                sources: Vec::new(),
                looks: Looks::default(),
            });
        }
        let looks = &self.looks;
        let look_of = |j: usize, into: &mut Looks| {
            if let Some(Some(v)) = looks.get(j) {
                into.set(self.dets[j].drone, v);
            }
        };
        for (m, &k) in self.meas.iter_mut().zip(&sel.kept) {
            let d = &self.dets[k];
            m.x = d.x;
            m.y = d.y;
            m.cov = d.cov;
            m.sources.clear();
            m.sources.push((d.drone, d.track_id));
            m.looks.clear();
            look_of(k, &mut m.looks);
        }
        // Absorbed detections: their per-drone tracks, and with covariance fusion their
        // information. With `restore_by_drone_tracks`, one whose per-drone track feeds
        // another global track than the kept detection's is that other object, not a
        // duplicate: it becomes a measurement of its own (one per such global track).
        let fuse = self.s.fusion == GlobalFusion::Covariance;
        let mut info: Vec<(Matrix2<f64>, Vector2<f64>)> = Vec::new();
        if fuse {
            info.extend(sel.kept.iter().map(|&k| information(&self.dets[k])));
        }
        let mut restored: Vec<(u64, usize)> = Vec::new();
        // Split off this step: (drones of the measurement, its index).
        let mut split: Vec<(Vec<u32>, usize)> = Vec::new();
        let floor = 2.0 * self.s.meas_sigma_m.powi(2);
        let far = |a: &[f64; 2], ca: &[f64; 4], b: &WorldDetection| {
            split_apart(a, ca, b, floor, self.s.split_chi2)
        };
        for (j, a) in sel.absorbed_by.iter().enumerate() {
            let Some(k) = a else {
                continue;
            };
            let Ok(mut slot) = sel.kept.binary_search(k) else {
                continue;
            };
            let d = self.dets[j];
            let kd = &self.dets[*k];
            // Another object than the kept detection's: a measurement of its own.
            let mut own = None;
            if self.s.split_chi2 > 0.0 && far(&[kd.x, kd.y], &kd.cov, &d) {
                // With `split_chi2`: farther from the kept detection than its localization
                // error allows, it is another person Algorithm 1's radius took in; joined to
                // another camera's split-off view of that person when near enough.
                let near = split.iter_mut().find(|(drones, m)| {
                    let m = &self.meas[*m];
                    !drones.contains(&d.drone) && !far(&[m.x, m.y], &m.cov, &d)
                });
                match near {
                    Some((drones, m)) => {
                        drones.push(d.drone);
                        slot = *m;
                    }
                    None => own = Some(Own::Split),
                }
            } else if self.s.restore_by_drone_tracks {
                let mine = self.sort.linked(&(d.drone, d.track_id));
                let theirs = self.sort.linked(&(kd.drone, kd.track_id));
                // Only two confirmed tracks further apart than a localization error: a
                // duplicate of one object must not sustain itself through its link.
                let apart = |a: u64, b: u64| {
                    let pa = self.sort.tracks().iter().find(|t| t.id == a && t.confirmed);
                    let pb = self.sort.tracks().iter().find(|t| t.id == b && t.confirmed);
                    matches!((pa, pb), (Some(pa), Some(pb))
                        if (pa.state[0] - pb.state[0]).hypot(pa.state[1] - pb.state[1]) > 1.0)
                };
                if let (Some(g), Some(o)) = (mine, theirs)
                    && g != o
                    && apart(g, o)
                {
                    match restored.iter().find(|r| r.0 == g) {
                        Some(r) => slot = r.1,
                        None => own = Some(Own::Restored(g)),
                    }
                }
            }
            if let Some(kind) = own {
                let mut looks = Looks::default();
                look_of(j, &mut looks);
                self.meas.push(Measurement {
                    x: d.x,
                    y: d.y,
                    cov: d.cov,
                    sources: vec![(d.drone, d.track_id)],
                    looks,
                });
                if fuse {
                    info.push(information(&d));
                }
                let at = self.meas.len() - 1;
                match kind {
                    Own::Split => {
                        split.push((vec![d.drone], at));
                        self.split += 1;
                    }
                    Own::Restored(g) => {
                        restored.push((g, at));
                        self.restored += 1;
                    }
                }
                continue;
            }
            self.meas[slot].sources.push((d.drone, d.track_id));
            look_of(j, &mut self.meas[slot].looks);
            if fuse {
                let (w, wx) = information(&d);
                info[slot].0 += w;
                info[slot].1 += wx;
            }
        }
        if fuse {
            for (m, (w, wx)) in self.meas.iter_mut().zip(&info) {
                if m.sources.len() < 2 {
                    continue;
                }
                if let Some(c) = w.try_inverse() {
                    let x = c * wx;
                    m.x = x[0];
                    m.y = x[1];
                    m.cov = [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]];
                }
            }
        }
    }

    /// With `join_chi2`: joins measurements that no drone saw both of and that lie within
    /// `join_chi2` of each other, nearest pairs first (see [`GlobalConfig::join_chi2`]);
    /// returns how many were joined into another.
    fn join_views(&mut self) -> usize {
        let chi2 = self.s.join_chi2;
        let n = self.meas.len();
        if chi2 <= 0.0 || n < 2 {
            return 0;
        }
        let floor = 2.0 * self.s.meas_sigma_m.powi(2);
        let disjoint = |a: &Measurement, b: &Measurement| {
            !(a.sources.iter()).any(|s| b.sources.iter().any(|t| t.0 == s.0))
        };
        let mut pairs = std::mem::take(&mut self.join_pairs);
        pairs.clear();
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (&self.meas[i], &self.meas[j]);
                if !disjoint(a, b) {
                    continue;
                }
                let d2 = mahalanobis2(&[a.x, a.y], &a.cov, &[b.x, b.y], &b.cov, floor);
                if d2 <= chi2 {
                    pairs.push((d2, i, j));
                }
            }
        }
        if pairs.is_empty() {
            self.join_pairs = pairs;
            return 0;
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let fuse = self.s.fusion == GlobalFusion::Covariance;
        let mut gone = std::mem::take(&mut self.join_gone);
        gone.clear();
        gone.resize(n, false);
        let mut joined = 0;
        for &(_, i, j) in &pairs {
            if gone[i] || gone[j] || !disjoint(&self.meas[i], &self.meas[j]) {
                continue;
            }
            // The one with more views keeps its place in the list (and its id's sources first).
            let (keep, drop) = if self.meas[j].sources.len() > self.meas[i].sources.len() {
                (j, i)
            } else {
                (i, j)
            };
            let other = std::mem::take(&mut self.meas[drop].sources);
            let looks = std::mem::take(&mut self.meas[drop].looks);
            let (ox, oy, ocov) = (self.meas[drop].x, self.meas[drop].y, self.meas[drop].cov);
            let m = &mut self.meas[keep];
            if fuse {
                let c = |v: &[f64; 4]| Matrix2::new(v[0], v[1], v[2], v[3]);
                let w = |v: &[f64; 4]| {
                    (c(v) + Matrix2::identity() * 1e-6)
                        .try_inverse()
                        .unwrap_or_else(|| Matrix2::identity() * 1e6)
                };
                let (wa, wb) = (w(&m.cov), w(&ocov));
                if let Some(cov) = (wa + wb).try_inverse() {
                    let x = cov * (wa * Vector2::new(m.x, m.y) + wb * Vector2::new(ox, oy));
                    m.x = x[0];
                    m.y = x[1];
                    m.cov = [cov[(0, 0)], cov[(0, 1)], cov[(1, 0)], cov[(1, 1)]];
                }
            }
            m.sources.extend(other);
            m.looks.update_from(&looks);
            gone[drop] = true;
            joined += 1;
        }
        let mut k = 0;
        self.meas.retain(|_| {
            k += 1;
            !gone[k - 1]
        });
        (self.join_pairs, self.join_gone) = (pairs, gone);
        joined
    }

    /// Writes the last step into a `global/tracks` message (trace left to the caller):
    /// every live track (confirmed first when they do not all fit), the count, and the
    /// drones that took part. Returns how many tracks did not fit.
    pub fn write(&self, out: &mut GlobalTracks) -> usize {
        out.step = self.step;
        out.time_ns = self.time_ns;
        out.count = self.sort.count() as u32;
        out.drones_mask = self.drones_mask;
        out.tracks.clear();
        let mut dropped = 0;
        for pass in [true, false] {
            for t in self.sort.tracks().iter().filter(|t| t.confirmed == pass) {
                let mut g = GlobalTrack {
                    global_id: t.id,
                    x: t.state[0],
                    y: t.state[1],
                    vx: t.state[2],
                    vy: t.state[3],
                    cov: [t.cov[(0, 0)], t.cov[(0, 1)], t.cov[(1, 0)], t.cov[(1, 1)]],
                    state: if !t.confirmed {
                        TrackState::Tentative
                    } else if t.time_since_update == 0 {
                        TrackState::Confirmed
                    } else {
                        TrackState::Lost
                    } as u32,
                    age: t.age,
                    hits: t.hits,
                    frames_since_update: t.time_since_update,
                    ..Default::default()
                };
                for &(drone, track_id) in t.sources.iter().take(MAX_CONTRIBUTORS) {
                    g.contributors.push(Contributor {
                        drone,
                        _reserved: 0,
                        track_id,
                    });
                }
                if !out.tracks.push(g) {
                    dropped += 1;
                }
            }
        }
        dropped
    }
}

/// Why an absorbed detection became a measurement of its own.
enum Own {
    /// Too far from the kept detection (`split_chi2`).
    Split,
    /// Its per-drone track feeds this other global track (`restore_by_drone_tracks`).
    Restored(u64),
}

/// Whether detection `b` is farther from the point `a` (covariance `ca`) than their
/// localization errors allow: squared Mahalanobis distance above `chi2`, their covariances
/// summed with `floor` added to each variance.
fn split_apart(a: &[f64; 2], ca: &[f64; 4], b: &WorldDetection, floor: f64, chi2: f64) -> bool {
    mahalanobis2(a, ca, &[b.x, b.y], &b.cov, floor) > chi2
}

/// Squared Mahalanobis distance of the points `a` and `b` (covariances `ca`, `cb`) under
/// their summed covariances with `floor` added to each variance; 0 when that is singular.
fn mahalanobis2(a: &[f64; 2], ca: &[f64; 4], b: &[f64; 2], cb: &[f64; 4], floor: f64) -> f64 {
    let s = Matrix2::new(
        ca[0] + cb[0] + floor,
        ca[1] + cb[1],
        ca[2] + cb[2],
        ca[3] + cb[3] + floor,
    );
    let r = Vector2::new(b[0] - a[0], b[1] - a[1]);
    match s.try_inverse() {
        Some(inv) => (r.transpose() * inv * r)[(0, 0)],
        None => 0.0,
    }
}

/// Inverse covariance and information vector of a detection (regularised: a zero
/// covariance, as exact truth has, is taken as a millimetre).
fn information(d: &WorldDetection) -> (Matrix2<f64>, Vector2<f64>) {
    let c = Matrix2::new(d.cov[0], d.cov[1], d.cov[2], d.cov[3]) + Matrix2::identity() * 1e-6;
    let w = c.try_inverse().unwrap_or_else(|| Matrix2::identity() * 1e6);
    (w, w * Vector2::new(d.x, d.y))
}

/// Whether any of the cameras sees the ground point `(x, y)` at least `margin` pixels
/// inside its image.
pub fn sees_any(views: &[(Pose, CameraInfo)], margin: f64, ground_z: f64, x: f64, y: f64) -> bool {
    views
        .iter()
        .any(|(pose, cam)| evidence::sees(pose, cam, margin, ground_z, x, y))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraInfo {
        CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 57f64.to_radians())
    }

    /// Four drones at the corners of a 30 m square, 15 m up, facing the centre.
    fn poses() -> Vec<(u32, Pose)> {
        [(15.0, 15.0), (-15.0, 15.0), (-15.0, -15.0), (15.0, -15.0)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y)): (usize, &(f64, f64))| {
                (
                    i as u32,
                    Pose {
                        x,
                        y,
                        z: 15.0,
                        yaw: (-y).atan2(-x),
                        ..Default::default()
                    },
                )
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

    /// Drone `k` of [`poses`] reporting `targets`.
    fn input(k: usize, targets: &[Target]) -> DroneInput<'_> {
        DroneInput {
            drone: k as u32,
            pose: poses()[k].1,
            camera: camera(),
            targets,
        }
    }

    #[test]
    fn four_views_of_three_people_make_three_tracks_with_all_contributors() {
        let people = [(0.0, 0.0), (5.0, 1.0), (-4.0, -3.0)];
        let mut f = Fusion::new(GlobalConfig::default(), 0.0);
        let per_drone: Vec<Vec<Target>> = (0..4)
            .map(|d| {
                people
                    .iter()
                    .enumerate()
                    .map(|(i, &(x, y))| {
                        target(10 * d as u64 + i as u64 + 1, x + 0.05 * d as f64, y)
                    })
                    .collect()
            })
            .collect();
        let cam = camera();
        let mut out = Box::<GlobalTracks>::default();
        for k in 0..5u64 {
            let inputs: Vec<DroneInput> = poses()
                .iter()
                .map(|&(d, pose)| DroneInput {
                    drone: d,
                    pose,
                    camera: cam,
                    targets: &per_drone[d as usize],
                })
                .collect();
            let r = f.step(1_000_000_000 + k * 100_000_000, 0.1, &inputs);
            assert_eq!((r.detections, r.kept), (12, 3));
        }
        assert_eq!(f.write(&mut out), 0);
        assert_eq!(
            (out.count, out.drones_mask, out.tracks.len()),
            (3, 0b1111, 3)
        );
        for t in out.tracks.iter() {
            assert_eq!(t.contributors.len(), 4);
            let mut drones: Vec<u32> = t.contributors.iter().map(|c| c.drone).collect();
            drones.sort();
            assert_eq!(drones, vec![0, 1, 2, 3]);
        }
    }

    #[test]
    fn split_keeps_two_people_inside_one_cluster_apart_and_one_person_whole() {
        // Drone 0 sees a person at (0, 0), drone 1 one at (1.8, 0) (and not the first),
        // drone 2 the first again, 0.2 m off: one cluster of Algorithm 1 (radius 2 m).
        // Their covariances with the floor: 0.26 m^2, so 1.8 m is 12.5 (> 9.21), 0.2 m 0.15.
        let t0 = [target(1, 0.0, 0.0)];
        let t1 = [target(1, 1.8, 0.0)];
        let t2 = [target(1, 0.2, 0.0)];
        let t3 = [target(1, 1.8, 0.1)];
        let objects = |split_chi2: f64, with_fourth: bool| {
            let cfg = GlobalConfig {
                split_chi2,
                meas_sigma_m: 0.3,
                ..GlobalConfig::default()
            };
            let mut f = Fusion::new(cfg, 0.0);
            let seen: [&[Target]; 4] = [&t0, &t1, &t2, &t3];
            let n = if with_fourth { 4 } else { 3 };
            let inputs: Vec<DroneInput> = (0..n).map(|k| input(k, seen[k])).collect();
            let r = f.step(1, 0.1, &inputs);
            (f.meas.len(), r.split)
        };
        // The paper: one object. Split: the far one is another person, the near view of
        // the first joins it; a fourth camera's view of the second joins the split one.
        assert_eq!(objects(0.0, false), (1, 0));
        assert_eq!(objects(9.21, false), (2, 1));
        assert_eq!(objects(9.21, true), (2, 1));
    }

    #[test]
    fn join_makes_one_object_of_two_far_views_no_drone_saw_both() {
        // A far camera's view with a large localization error (1 m^2 a variance) lies
        // 2.4 m from a near camera's view of the same person: two clusters of Algorithm 1
        // (radius 2 m). Its distance under their summed covariances (1.04 + 0.18 m^2):
        // 4.7 < 9.21. A second person 2.4 m away that drone 0 sees beside the first is
        // not joined with it: one drone saw both.
        let wide = |id: u64, x: f64, y: f64| Target {
            cov: [1.0, 0.0, 0.0, 1.0],
            ..target(id, x, y)
        };
        let near = [target(1, 0.0, 0.0)];
        let far = [wide(1, 2.4, 0.0)];
        let both = [target(1, 0.0, 0.0), target(2, 2.4, 0.0)];
        let run = |join_chi2: f64, fusion: GlobalFusion, seen: &[&[Target]]| {
            let cfg = GlobalConfig {
                join_chi2,
                fusion,
                meas_sigma_m: 0.3,
                ..GlobalConfig::default()
            };
            let mut f = Fusion::new(cfg, 0.0);
            let inputs: Vec<DroneInput> = (0..seen.len()).map(|k| input(k, seen[k])).collect();
            let r = f.step(1, 0.1, &inputs);
            (r.joined, f.meas.clone())
        };
        let (joined, m) = run(0.0, GlobalFusion::Select, &[&near, &far]);
        assert_eq!((joined, m.len()), (0, 2));
        let (joined, m) = run(9.21, GlobalFusion::Select, &[&near, &far]);
        assert_eq!((joined, m.len()), (1, 1));
        assert_eq!(m[0].sources, vec![(0, 1), (1, 1)]);
        assert_eq!(
            (m[0].x, m[0].y),
            (0.0, 0.0),
            "select keeps a view's position"
        );
        // Fused by information: (2.4 / 1.0) / (1 / 0.04 + 1 / 1.0) = 0.092 m.
        let (_, m) = run(9.21, GlobalFusion::Covariance, &[&near, &far]);
        assert!((m[0].x - 2.4 / 26.0).abs() < 1e-4, "{}", m[0].x);
        assert!(m[0].cov[0] < 0.04, "{:?}", m[0].cov);
        // Too far: 6 m apart is 29.5 under the same covariances.
        let far6 = [wide(1, 6.0, 0.0)];
        assert_eq!(run(9.21, GlobalFusion::Select, &[&near, &far6]).0, 0);
        // Drone 0 sees two people 2.4 m apart; drone 1's wide view of the second is taken
        // in by Algorithm 1's cluster of the second, so both objects have drone 0's views:
        // never joined, two objects remain.
        let far2 = [wide(1, 2.5, 0.0)];
        let (joined, m) = run(9.21, GlobalFusion::Select, &[&both, &far2]);
        assert_eq!((joined, m.len()), (0, 2), "{m:?}");
    }

    #[test]
    fn coasting_targets_are_used_for_coast_frames_with_confirmed_only() {
        let coasting = |frames: u32| Target {
            track_state: TrackState::Lost as u32,
            frames_since_update: frames,
            ..target(1, 0.0, 0.0)
        };
        let tentative = Target {
            track_state: TrackState::Tentative as u32,
            ..target(2, 3.0, 0.0)
        };
        let kept = |coast_frames: u32, frames: u32| {
            let cfg = GlobalConfig {
                confirmed_only: true,
                coast_frames,
                ..GlobalConfig::default()
            };
            let mut f = Fusion::new(cfg, 0.0);
            let targets = [coasting(frames), tentative];
            let r = f.step(1, 0.1, &[input(0, &targets)]);
            (r.kept, r.skipped)
        };
        // Off: only confirmed targets. On: a coasting one within the frames, never a
        // tentative one.
        assert_eq!(kept(0, 1), (0, 2));
        assert_eq!(kept(3, 1), (1, 1));
        assert_eq!(kept(3, 3), (1, 1));
        assert_eq!(kept(3, 4), (0, 2));
    }

    #[test]
    fn covariance_fusion_averages_the_views_by_their_information() {
        let cfg = GlobalConfig {
            fusion: GlobalFusion::Covariance,
            ..GlobalConfig::default()
        };
        let mut f = Fusion::new(cfg, 0.0);
        let a = Target {
            cov: [0.01, 0.0, 0.0, 0.01],
            ..target(1, 0.0, 0.0)
        };
        let b = Target {
            cov: [0.03, 0.0, 0.0, 0.03],
            ..target(2, 0.4, 0.0)
        };
        let (ta, tb) = ([a], [b]);
        let p = poses();
        let inputs = [
            DroneInput {
                drone: 0,
                pose: p[0].1,
                camera: camera(),
                targets: &ta,
            },
            DroneInput {
                drone: 1,
                pose: p[1].1,
                camera: camera(),
                targets: &tb,
            },
        ];
        f.step(1, 0.1, &inputs);
        let t = &f.sort().tracks()[0];
        // Weights 100 and 33.3: x = 0.4 * 33.3 / 133.3 = 0.1 (a new track starts at its
        // first measurement).
        assert!((t.state[0] - 0.1).abs() < 1e-3, "{}", t.state[0]);
    }

    #[test]
    fn restore_keeps_two_people_each_seen_by_another_camera() {
        let p = poses();
        let step = |f: &mut Fusion, k: u64, t0: &[Target], t1: &[Target]| {
            let inputs = [
                DroneInput {
                    drone: 0,
                    pose: p[0].1,
                    camera: camera(),
                    targets: t0,
                },
                DroneInput {
                    drone: 1,
                    pose: p[1].1,
                    camera: camera(),
                    targets: t1,
                },
            ];
            f.step(k * 100_000_000, 0.1, &inputs)
        };
        for restore in [false, true] {
            let cfg = GlobalConfig {
                restore_by_drone_tracks: restore,
                ..GlobalConfig::default()
            };
            let mut f = Fusion::new(cfg, 0.0);
            // Both cameras see both people (1.5 m apart) for a while.
            let both0 = [target(1, 0.0, 0.0), target(2, 1.5, 0.0)];
            let both1 = [target(11, 0.05, 0.0), target(12, 1.55, 0.0)];
            for k in 0..6 {
                assert_eq!(step(&mut f, k, &both0, &both1).count, 2);
            }
            // Then camera 0 sees only the first, camera 1 only the second: Algorithm 1
            // keeps one of them (one detection each, the nearer camera wins).
            let r = step(&mut f, 6, &both0[..1], &both1[1..]);
            assert_eq!(r.kept, 1);
            assert_eq!(r.restored, restore as usize);
            assert_eq!(r.count, 1 + restore as usize);
        }
    }

    #[test]
    fn what_the_cameras_see() {
        let p = poses();
        let views: Vec<(Pose, CameraInfo)> = p.iter().map(|&(_, pose)| (pose, camera())).collect();
        assert!(sees_any(&views, 10.0, 0.0, 0.0, 0.0));
        // Far outside the square, behind or beside every camera.
        assert!(!sees_any(&views, 10.0, 0.0, 200.0, 0.0));
        assert!(!sees_any(&[], 10.0, 0.0, 0.0, 0.0));
    }
}
