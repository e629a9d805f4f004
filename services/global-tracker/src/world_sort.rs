//! SORT in world coordinates (the paper's second stage, after Algorithm 1): a Kalman
//! filter with a constant-velocity model in (x, y) per object, gating on a world distance
//! and optimal assignment (the SciPy-compatible [`linear_sum_assignment`] the per-drone
//! tracker uses too), `max_age` and `min_hits` as in SORT.
//!
//! - **Model.** State `(x, y, vx, vy)`; white-noise acceleration of `accel_sigma` m/s^2
//!   over the real time between timesteps (drones' capture times), so an irregular step
//!   is predicted as far as it really lasted.
//! - **Distance.** Euclidean between the prediction and the detection, gated at `gate_m`,
//!   with a fixed measurement noise `meas_sigma_m` (SORT's fixed `R`); or Mahalanobis
//!   with the innovation covariance `P_pred + R`, `R` the target's own covariance
//!   (floored at `meas_sigma_m`), gated at `gate_chi2`.
//! - **Life.** As SORT: a track unmatched for more than `max_age` steps is deleted; its
//!   hit streak restarts at every miss; it is *reported* when matched this step with a
//!   streak of `min_hits` (or in the first `min_hits` steps of a run). It is *confirmed*
//!   from its first streak of `min_hits` on.
//! - **Beyond the paper** (each off by default): the per-drone tracks that fed a global
//!   track are remembered, and a detection carrying one of them goes back to that track
//!   first (within twice the gate), so an object keeps its global id when Algorithm 1
//!   switches to another camera; a confirmed track that no reporting camera can see is
//!   *held* (it does not age, its velocity is zeroed, it stays in the count) instead of
//!   being deleted, and its gate widens at walking speed while it is held, so that the
//!   object is taken up again where it comes back into view; the count can be of every
//!   confirmed track rather than the reported ones (coasting ones too, except one within
//!   half the gate of a matched track, taken for that object's duplicate); with
//!   `appearance`, a pair's cost adds `appearance_weight` times the cosine distance of the
//!   track's and the measurement's [`Looks`], and a pair beyond `appearance_gate` is
//!   forbidden (see [`crate::appearance`]).

use std::collections::HashMap;

use algorithms::assignment::linear_sum_assignment;
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

use crate::appearance::Looks;
use crate::settings::{GlobalConfig, GlobalCount, GlobalGating};

/// A per-drone track: (drone, track id).
pub type DroneTrack = (u32, u64);

/// One de-duplicated detection of a timestep.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    pub x: f64,
    pub y: f64,
    /// Row-major 2x2 covariance, m^2.
    pub cov: [f64; 4],
    /// The per-drone tracks it stands for (the kept one first).
    pub sources: Vec<DroneTrack>,
    /// Its appearance, by drone (empty without appearance).
    pub looks: Looks,
}

/// One world track.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldTrack {
    pub id: u64,
    /// `(x, y, vx, vy)`.
    pub state: Vector4<f64>,
    pub cov: Matrix4<f64>,
    /// Steps since birth.
    pub age: u32,
    pub hits: u32,
    pub hit_streak: u32,
    pub time_since_update: u32,
    /// Misses while some camera could see it (what deletes it when holding).
    pub misses_in_view: u32,
    pub confirmed: bool,
    /// Not seen by any reporting camera at this step (with `hold_out_of_view`).
    pub held: bool,
    /// Seconds held since the last match.
    pub held_s: f64,
    /// Counted in this step's count.
    pub counted: bool,
    /// The per-drone tracks of its last match.
    pub sources: Vec<DroneTrack>,
    /// The newest appearance each drone gave it (with `appearance`).
    pub looks: Looks,
}

impl WorldTrack {
    pub fn position(&self) -> [f64; 2] {
        [self.state[0], self.state[1]]
    }
}

/// What one update did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UpdateReport {
    pub matched: usize,
    pub born: usize,
    pub deleted: usize,
    /// Matches made through a remembered per-drone track.
    pub matched_by_link: usize,
    pub held: usize,
}

/// SORT in world coordinates; see the module documentation.
#[derive(Debug, Clone)]
pub struct WorldSort {
    s: GlobalConfig,
    tracks: Vec<WorldTrack>,
    next_id: u64,
    steps: u64,
    links: HashMap<DroneTrack, u64>,
    cost: Vec<f64>,
    count: usize,
    /// With `keep_side_by_side`: steps in which two tracks (lower id first) were both
    /// matched within the gate of each other, two objects side by side.
    side_by_side: HashMap<(u64, u64), u32>,
}

/// Cost of a forbidden pair: finite, so that the assignment always exists.
const FORBIDDEN: f64 = 1e12;

/// The measurement matrix: the position of a state.
const H: Matrix2x4<f64> = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);

/// A pair within the gate.
enum Cost {
    /// By distance (Euclidean, or squared Mahalanobis).
    Gated(f64),
    /// Through a remembered per-drone track, within twice the gate: cost 0.
    Linked,
}

impl WorldSort {
    /// A tracker with no track yet, on the `[global]` section `s` (gating, gates, life,
    /// count and links).
    pub fn new(s: GlobalConfig) -> Self {
        Self {
            s,
            tracks: Vec::new(),
            next_id: 1,
            steps: 0,
            links: HashMap::new(),
            cost: Vec::new(),
            count: 0,
            side_by_side: HashMap::new(),
        }
    }

    pub fn settings(&self) -> &GlobalConfig {
        &self.s
    }

    /// Every live track, oldest first.
    pub fn tracks(&self) -> &[WorldTrack] {
        &self.tracks
    }

    /// The count of the last update (see [`GlobalCount`]).
    pub fn count(&self) -> usize {
        self.count
    }

    /// The live global track that per-drone track `s` fed last, when links are kept.
    pub fn linked(&self, s: &DroneTrack) -> Option<u64> {
        self.links.get(s).copied()
    }

    /// Steps so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    fn r_of(&self, cov: &[f64; 4]) -> Matrix2<f64> {
        let floor = self.s.meas_sigma_m * self.s.meas_sigma_m;
        match self.s.gating {
            GlobalGating::Euclidean => Matrix2::identity() * floor,
            GlobalGating::Mahalanobis => {
                let c = Matrix2::new(cov[0], cov[1], cov[2], cov[3]);
                let c = if c.iter().all(|v| v.is_finite()) {
                    0.5 * (c + c.transpose())
                } else {
                    Matrix2::zeros()
                };
                Matrix2::new(
                    c[(0, 0)].max(floor),
                    c[(0, 1)],
                    c[(1, 0)],
                    c[(1, 1)].max(floor),
                )
            }
        }
    }

    /// One timestep `dt_s` after the previous one: predict, associate, update, birth and
    /// deletion. `sees(x, y)` says whether any camera that reported this step could see
    /// the ground point (used with `hold_out_of_view`).
    pub fn update(
        &mut self,
        dt_s: f64,
        meas: &[Measurement],
        sees: impl Fn(f64, f64) -> bool,
    ) -> UpdateReport {
        let mut rep = UpdateReport::default();
        self.steps += 1;
        self.predict(dt_s);
        let linked = self.gate(meas);
        let pairs = self.assign(meas.len());
        let meas_used = self.update_matched(&pairs, &linked, meas, &mut rep);
        rep.held = self.miss_unmatched(&sees);
        rep.born = self.birth(meas, &meas_used);
        rep.deleted = self.prune();
        self.note_side_by_side(rep.deleted);
        self.confirm_and_count();
        self.update_links(rep.deleted);
        rep
    }

    /// Predicts every track `dt_s` ahead (a non-positive or non-finite `dt_s` as 1 ms);
    /// a held track stands still.
    fn predict(&mut self, dt_s: f64) {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            1e-3
        };
        let f = Matrix4::new(
            1.0, 0.0, dt, 0.0, //
            0.0, 1.0, 0.0, dt, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        );
        let q = self.s.accel_sigma * self.s.accel_sigma;
        let (a, b, c) = (dt.powi(4) / 4.0 * q, dt.powi(3) / 2.0 * q, dt * dt * q);
        let qm = Matrix4::new(
            a, 0.0, b, 0.0, //
            0.0, a, 0.0, b, //
            b, 0.0, c, 0.0, //
            0.0, b, 0.0, c,
        );
        for t in &mut self.tracks {
            if t.held {
                t.state[2] = 0.0;
                t.state[3] = 0.0;
                t.held_s += dt;
            }
            t.state = f * t.state;
            t.cov = f * t.cov * f.transpose() + qm;
            t.age += 1;
            if t.time_since_update > 0 {
                t.hit_streak = 0;
            }
            t.time_since_update += 1;
        }
    }

    /// Fills the cost matrix, tracks x measurements ([`FORBIDDEN`] outside the gate);
    /// returns which pairs won through a remembered per-drone track.
    fn gate(&mut self, meas: &[Measurement]) -> Vec<bool> {
        let (nt, nm) = (self.tracks.len(), meas.len());
        self.cost.clear();
        self.cost.resize(nt * nm, FORBIDDEN);
        let mut linked = vec![false; nt * nm];
        for (i, t) in self.tracks.iter().enumerate() {
            let p2 = H * t.cov * H.transpose();
            for (j, m) in meas.iter().enumerate() {
                match self.pair_cost(t, &p2, m) {
                    Some(Cost::Linked) => {
                        self.cost[i * nm + j] = 0.0;
                        linked[i * nm + j] = true;
                    }
                    Some(Cost::Gated(c)) => self.cost[i * nm + j] = c,
                    None => {}
                }
            }
        }
        linked
    }

    /// The cost of pairing track `t` (position covariance `p2`) with `m`, `None` outside
    /// the gate.
    fn pair_cost(&self, t: &WorldTrack, p2: &Matrix2<f64>, m: &Measurement) -> Option<Cost> {
        let y = Vector2::new(m.x - t.state[0], m.y - t.state[1]);
        let (c, gate) = match self.s.gating {
            GlobalGating::Euclidean => (y.norm(), self.s.gate_m + self.s.held_gate_mps * t.held_s),
            GlobalGating::Mahalanobis => {
                let sm = p2 + self.r_of(&m.cov);
                match sm.try_inverse() {
                    Some(inv) => ((y.transpose() * inv * y)[0], self.s.gate_chi2),
                    None => (f64::INFINITY, 0.0),
                }
            }
        };
        if !c.is_finite() {
            return None;
        }
        // Appearance: an extra cost, and a gate (a remembered per-drone track too).
        let app = if self.s.appearance {
            t.looks.distance(&m.looks)
        } else {
            None
        };
        if app.is_some_and(|d| d > self.s.appearance_gate) {
            return None;
        }
        let c_app = c + self.s.appearance_weight * app.unwrap_or(0.0);
        let by_link = self.s.keep_ids_by_drone_tracks
            && m.sources.iter().any(|s| self.links.get(s) == Some(&t.id));
        // A remembered per-drone track wins within twice the gate (four times the squared
        // gate).
        let link_gate = match self.s.gating {
            GlobalGating::Euclidean => 2.0 * gate,
            GlobalGating::Mahalanobis => 4.0 * gate,
        };
        if by_link && c <= link_gate {
            Some(Cost::Linked)
        } else if c <= gate {
            Some(Cost::Gated(c_app))
        } else {
            None
        }
    }

    /// The optimal assignment of the cost matrix (forbidden pairs included).
    fn assign(&self, nm: usize) -> Vec<(usize, usize)> {
        let nt = self.tracks.len();
        if nt > 0 && nm > 0 {
            linear_sum_assignment(&self.cost, nt, nm).unwrap_or_default()
        } else {
            Vec::new()
        }
    }

    /// The Kalman update of each track assigned a measurement within its gate; returns
    /// which measurements were used.
    fn update_matched(
        &mut self,
        pairs: &[(usize, usize)],
        linked: &[bool],
        meas: &[Measurement],
        rep: &mut UpdateReport,
    ) -> Vec<bool> {
        let nm = meas.len();
        let mut meas_used = vec![false; nm];
        for &(i, j) in pairs {
            if self.cost[i * nm + j] >= FORBIDDEN {
                continue;
            }
            meas_used[j] = true;
            rep.matched += 1;
            if linked[i * nm + j] {
                rep.matched_by_link += 1;
            }
            let m = &meas[j];
            let r = self.r_of(&m.cov);
            let t = &mut self.tracks[i];
            let s = H * t.cov * H.transpose() + r;
            if let Some(inv) = s.try_inverse() {
                let k = t.cov * H.transpose() * inv;
                let y = Vector2::new(m.x - t.state[0], m.y - t.state[1]);
                t.state += k * y;
                t.cov = (Matrix4::identity() - k * H) * t.cov;
                t.cov = 0.5 * (t.cov + t.cov.transpose());
            }
            t.time_since_update = 0;
            t.misses_in_view = 0;
            t.held = false;
            t.held_s = 0.0;
            t.hits += 1;
            t.hit_streak += 1;
            t.sources.clone_from(&m.sources);
            t.looks.update_from(&m.looks);
        }
        meas_used
    }

    /// Unmatched tracks: held when no camera sees them, else one more miss in view.
    /// Returns how many are held.
    fn miss_unmatched(&mut self, sees: &impl Fn(f64, f64) -> bool) -> usize {
        let mut held = 0;
        for t in &mut self.tracks {
            if t.time_since_update == 0 {
                continue;
            }
            if self.s.hold_out_of_view && t.confirmed && !sees(t.state[0], t.state[1]) {
                t.held = true;
                held += 1;
            } else {
                t.held = false;
                t.held_s = 0.0;
                t.misses_in_view += 1;
            }
        }
        held
    }

    /// A new track for every measurement left over; returns how many.
    fn birth(&mut self, meas: &[Measurement], meas_used: &[bool]) -> usize {
        let mut born = 0;
        for (m, _) in meas.iter().zip(meas_used).filter(|(_, used)| !**used) {
            let r = self.r_of(&m.cov);
            let mut cov = Matrix4::zeros();
            cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
            // Walking speed is unknown at birth: about 2 m/s, 1 sigma.
            cov[(2, 2)] = 4.0;
            cov[(3, 3)] = 4.0;
            self.tracks.push(WorldTrack {
                id: self.next_id,
                state: Vector4::new(m.x, m.y, 0.0, 0.0),
                cov,
                age: 0,
                hits: 1,
                hit_streak: 1,
                time_since_update: 0,
                misses_in_view: 0,
                confirmed: false,
                held: false,
                held_s: 0.0,
                counted: false,
                sources: m.sources.clone(),
                looks: m.looks.clone(),
            });
            self.next_id += 1;
            born += 1;
        }
        born
    }

    /// Deletion (SORT: unmatched for more than `max_age` steps; held steps excepted, and
    /// held for longer than `hold_max_s`, or diverged); returns how many went.
    fn prune(&mut self) -> usize {
        let max_age = self.s.max_age;
        let hold = self.s.hold_out_of_view;
        let hold_max_s = self.s.hold_max_s;
        let before = self.tracks.len();
        self.tracks.retain(|t| {
            let misses = if hold {
                t.misses_in_view
            } else {
                t.time_since_update
            };
            misses <= max_age
                && !(t.held && t.held_s > hold_max_s)
                && t.state.iter().all(|v| v.is_finite())
        });
        before - self.tracks.len()
    }

    /// Confirmation and the count (see [`GlobalCount`]).
    fn confirm_and_count(&mut self) {
        let early = self.steps <= self.s.min_hits as u64;
        for t in &mut self.tracks {
            if t.hit_streak >= self.s.min_hits {
                t.confirmed = true;
            }
            let reported = t.time_since_update == 0 && (t.hit_streak >= self.s.min_hits || early);
            t.counted = t.held
                || match self.s.count {
                    GlobalCount::Reported => reported,
                    GlobalCount::Confirmed => t.confirmed || reported,
                };
        }
        if self.s.count == GlobalCount::Confirmed {
            self.uncount_duplicates();
        }
        self.count = self.tracks.iter().filter(|t| t.counted).count();
    }

    /// Leaves the counted tracks for which `out` holds out of the count (the count of
    /// the last update falls by as many); returns how many. Used by
    /// [`crate::evidence::Evidence`] after the update.
    pub fn leave_out_of_count(&mut self, out: impl Fn(&WorldTrack) -> bool) -> usize {
        let mut n = 0;
        for t in self.tracks.iter_mut().filter(|t| t.counted) {
            if out(t) {
                t.counted = false;
                n += 1;
            }
        }
        self.count -= n;
        n
    }

    /// A coasting track right beside a matched one is taken for its duplicate (the same
    /// object, now tracked under another id): not counted. With `keep_side_by_side`, not
    /// when the two were matched side by side in `min_hits` steps: two objects, one of
    /// which the cameras lost beside the other (hidden by it, or in one box with it).
    fn uncount_duplicates(&mut self) {
        let near = self.s.gate_m / 2.0;
        let matched: Vec<(u64, [f64; 2])> = self
            .tracks
            .iter()
            .filter(|t| t.time_since_update == 0)
            .map(|t| (t.id, t.position()))
            .collect();
        let two = |a: u64, b: u64| {
            self.s.keep_side_by_side
                && self
                    .side_by_side
                    .get(&(a.min(b), a.max(b)))
                    .copied()
                    .unwrap_or(0)
                    >= self.s.min_hits
        };
        for t in self
            .tracks
            .iter_mut()
            .filter(|t| t.counted && t.time_since_update > 0 && !t.held)
        {
            let p = t.position();
            if matched
                .iter()
                .any(|(id, q)| (p[0] - q[0]).hypot(p[1] - q[1]) < near && !two(t.id, *id))
            {
                t.counted = false;
            }
        }
    }

    /// With `keep_side_by_side`: one more step for every two tracks matched in this step
    /// within the gate of each other (forgetting deleted tracks).
    fn note_side_by_side(&mut self, deleted: usize) {
        if !self.s.keep_side_by_side {
            return;
        }
        if deleted > 0 {
            let alive: std::collections::HashSet<u64> = self.tracks.iter().map(|t| t.id).collect();
            self.side_by_side
                .retain(|(a, b), _| alive.contains(a) && alive.contains(b));
        }
        let matched: Vec<&WorldTrack> = (self.tracks.iter())
            .filter(|t| t.time_since_update == 0 && t.hits > 1)
            .collect();
        // Seen as two by one camera: the detections kept for both came from one drone.
        let one_camera =
            |a: &WorldTrack, b: &WorldTrack| match (a.sources.first(), b.sources.first()) {
                (Some(x), Some(y)) => x.0 == y.0 && x.1 != y.1,
                _ => false,
            };
        for (i, a) in matched.iter().enumerate() {
            for b in &matched[i + 1..] {
                if one_camera(a, b)
                    && (a.state[0] - b.state[0]).hypot(a.state[1] - b.state[1]) <= self.s.gate_m
                {
                    *(self.side_by_side)
                        .entry((a.id.min(b.id), a.id.max(b.id)))
                        .or_default() += 1;
                }
            }
        }
    }

    /// Remembers which per-drone tracks fed the matched tracks (forgetting deleted ones),
    /// when links are kept.
    fn update_links(&mut self, deleted: usize) {
        if !self.s.keep_links() {
            return;
        }
        if deleted > 0 {
            let alive: std::collections::HashSet<u64> = self.tracks.iter().map(|t| t.id).collect();
            self.links.retain(|_, id| alive.contains(id));
        }
        for t in self.tracks.iter().filter(|t| t.time_since_update == 0) {
            for s in &t.sources {
                self.links.insert(*s, t.id);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(x: f64, y: f64) -> Measurement {
        Measurement {
            x,
            y,
            cov: [0.01, 0.0, 0.0, 0.01],
            sources: vec![],
            looks: Looks::default(),
        }
    }

    fn settings() -> GlobalConfig {
        GlobalConfig {
            min_hits: 3,
            max_age: 5,
            ..GlobalConfig::default()
        }
    }

    #[test]
    fn a_track_is_counted_after_min_hits_and_deleted_after_max_age() {
        let mut s = WorldSort::new(settings());
        // The first min_hits steps report at once (SORT's start-up rule); later births
        // must earn their streak.
        s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
        assert_eq!(s.count(), 1);
        for _ in 0..5 {
            s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
        }
        s.update(0.1, &[m(0.0, 0.0), m(10.0, 0.0)], |_, _| true);
        assert_eq!((s.tracks().len(), s.count()), (2, 1));
        s.update(0.1, &[m(0.0, 0.0), m(10.0, 0.0)], |_, _| true);
        assert_eq!(s.count(), 1);
        s.update(0.1, &[m(0.0, 0.0), m(10.0, 0.0)], |_, _| true);
        assert_eq!(s.count(), 2);
        for k in 1..=5 {
            s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
            assert_eq!(s.tracks().len(), 2, "miss {k}");
            assert_eq!(s.count(), 1);
        }
        s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
        assert_eq!(s.tracks().len(), 1);
    }

    #[test]
    fn confirmed_count_keeps_coasting_tracks_and_hold_keeps_unseen_ones() {
        let mut st = settings();
        st.count = GlobalCount::Confirmed;
        let mut s = WorldSort::new(st);
        for _ in 0..4 {
            s.update(0.1, &[m(0.0, 0.0), m(5.0, 0.0)], |_, _| true);
        }
        assert_eq!(s.count(), 2);
        // Coasting confirmed tracks count until they are deleted.
        for k in 0..6 {
            s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
            assert_eq!(s.count(), if k < 5 { 2 } else { 1 }, "miss {k}");
        }

        // With hold (and SORT's reported count), the second person walks out of every
        // camera's view for 20 steps: held and still counted.
        st.count = GlobalCount::Reported;
        st.hold_out_of_view = true;
        let mut s = WorldSort::new(st);
        for _ in 0..4 {
            s.update(0.1, &[m(0.0, 0.0), m(5.0, 0.0)], |_, _| true);
        }
        for _ in 0..20 {
            s.update(0.1, &[m(0.0, 0.0)], |x, _| x < 3.0);
            assert_eq!(s.count(), 2);
        }
        // It comes back 2 m from where it left: beyond the 2 m gate of a track in view,
        // within the one widened over 2 s of holding.
        let id = s.tracks()[1].id;
        s.update(0.1, &[m(0.0, 0.0), m(7.0, 0.0)], |_, _| true);
        assert_eq!(s.tracks().len(), 2);
        assert_eq!(s.tracks()[1].id, id);
        assert_eq!(s.tracks()[1].time_since_update, 0);
        // In view but not seen: it ages and goes after max_age.
        for _ in 0..6 {
            s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
        }
        assert_eq!(s.tracks().len(), 1);

        // Held for longer than hold_max_s, it goes too.
        st.hold_max_s = 1.0;
        let mut s = WorldSort::new(st);
        for _ in 0..4 {
            s.update(0.1, &[m(0.0, 0.0), m(5.0, 0.0)], |_, _| true);
        }
        for k in 0..13 {
            s.update(0.1, &[m(0.0, 0.0)], |x, _| x < 3.0);
            assert_eq!(
                s.tracks().len(),
                if k < 11 { 2 } else { 1 },
                "held step {k}"
            );
        }
    }

    #[test]
    fn a_coasting_track_beside_a_matched_one_is_not_counted_as_another_object() {
        let mut st = settings();
        st.count = GlobalCount::Confirmed;
        st.gate_m = 2.0;
        let mut s = WorldSort::new(st);
        for _ in 0..4 {
            s.update(0.1, &[m(0.0, 0.0), m(0.6, 0.0), m(5.0, 0.0)], |_, _| true);
        }
        assert_eq!(s.count(), 3);
        // The one at 0.6 m is no longer measured: it coasts next to the one at 0 (within
        // half the gate) and is taken for its duplicate; the far one is still counted
        // while it coasts.
        s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
        assert_eq!(s.tracks().len(), 3);
        assert_eq!(s.count(), 2);
        let counted: Vec<bool> = s.tracks().iter().map(|t| t.counted).collect();
        assert_eq!(counted, vec![true, false, true]);
    }

    #[test]
    fn two_seen_side_by_side_by_one_camera_stay_two_when_one_is_lost() {
        // Measurement `x` kept from drone `d`'s per-drone track `id`.
        let from = |x: f64, d: u32, id: u64| Measurement {
            sources: vec![(d, id)],
            ..m(x, 0.0)
        };
        let run = |side: bool, one_camera: bool| {
            let st = GlobalConfig {
                count: GlobalCount::Confirmed,
                keep_side_by_side: side,
                ..settings()
            };
            let mut s = WorldSort::new(st);
            // Two people 0.6 m apart for 5 steps: drone 0 sees both (two of its tracks),
            // or two drones see one each.
            let second = if one_camera { (0, 2) } else { (1, 7) };
            for _ in 0..5 {
                s.update(
                    0.1,
                    &[from(0.0, 0, 1), from(0.6, second.0, second.1)],
                    |_, _| true,
                );
            }
            assert_eq!(s.count(), 2);
            // Then the cameras lose the second beside the first (hidden, or one box).
            for _ in 0..3 {
                s.update(0.1, &[from(0.0, 0, 1)], |_, _| true);
            }
            assert_eq!(s.tracks().len(), 2);
            s.count()
        };
        // Without the option the lost one is taken for the other's duplicate.
        assert_eq!(run(false, true), 1);
        // With it, one camera saw them as two: still two.
        assert_eq!(run(true, true), 2);
        // Two cameras' detections side by side may be one person's twice: a duplicate.
        assert_eq!(run(true, false), 1);
        // After max_age steps unseen the lost one goes all the same, and what the pair
        // was is forgotten with it.
        let st = GlobalConfig {
            count: GlobalCount::Confirmed,
            keep_side_by_side: true,
            ..settings()
        };
        let mut s = WorldSort::new(st);
        for _ in 0..5 {
            s.update(0.1, &[from(0.0, 0, 1), from(0.6, 0, 2)], |_, _| true);
        }
        assert_eq!(s.side_by_side.len(), 1);
        for _ in 0..7 {
            s.update(0.1, &[from(0.0, 0, 1)], |_, _| true);
        }
        assert_eq!((s.tracks().len(), s.count()), (1, 1));
        assert!(s.side_by_side.is_empty());
    }

    #[test]
    fn crossing_paths_keep_their_ids_with_exact_positions() {
        // Six people from a ring of 8 m straight through (near) the centre and on, at
        // different speeds, sampled at 10 Hz: every pair crosses.
        let mut s = WorldSort::new(settings());
        let walkers: Vec<([f64; 2], [f64; 2])> = (0..6)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / 6.0 + 0.05 * i as f64;
                let speed = 0.9 + 0.1 * i as f64;
                (
                    [8.0 * a.cos(), 8.0 * a.sin()],
                    [-speed * a.cos(), -speed * a.sin()],
                )
            })
            .collect();
        let mut ids: Option<Vec<u64>> = None;
        for k in 0..160 {
            let t = k as f64 * 0.1;
            let meas: Vec<Measurement> = walkers
                .iter()
                .map(|(p, v)| m(p[0] + v[0] * t, p[1] + v[1] * t))
                .collect();
            s.update(0.1, &meas, |_, _| true);
            assert_eq!(s.tracks().len(), 6, "step {k}");
            // Which track is nearest each walker now.
            let now: Vec<u64> = meas
                .iter()
                .map(|mm| {
                    s.tracks()
                        .iter()
                        .min_by(|a, b| {
                            let da = (a.state[0] - mm.x).hypot(a.state[1] - mm.y);
                            let db = (b.state[0] - mm.x).hypot(b.state[1] - mm.y);
                            da.total_cmp(&db)
                        })
                        .map(|t| t.id)
                        .unwrap_or(0)
                })
                .collect();
            match &ids {
                None => ids = Some(now),
                Some(first) => {
                    // Near the centre walkers nearly coincide; the ids must be the same
                    // as soon as they are apart again.
                    let apart = meas.iter().enumerate().all(|(i, a)| {
                        meas.iter()
                            .skip(i + 1)
                            .all(|b| (a.x - b.x).hypot(a.y - b.y) > 0.3)
                    });
                    if apart {
                        assert_eq!(&now, first, "step {k}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_remembered_drone_track_keeps_the_global_id() {
        // Two people 1.5 m apart; then only the first is seen, its position 1.4 m off
        // (a localization jump at camera hand-over). Without links the nearest track
        // takes it; with them the track its per-drone track fed keeps it.
        let mut st = settings();
        st.gate_m = 3.0;
        for keep in [false, true] {
            st.keep_ids_by_drone_tracks = keep;
            let mut s = WorldSort::new(st);
            let src = |x: f64, y: f64, d: u32, t: u64| Measurement {
                sources: vec![(d, t)],
                ..m(x, y)
            };
            for _ in 0..5 {
                s.update(0.1, &[src(0.0, 0.0, 0, 1), src(1.5, 0.0, 0, 2)], |_, _| {
                    true
                });
            }
            let ids: Vec<u64> = s.tracks().iter().map(|t| t.id).collect();
            let r = s.update(0.1, &[src(1.4, 0.0, 0, 1)], |_, _| true);
            let matched: Vec<u64> = s
                .tracks()
                .iter()
                .filter(|t| t.time_since_update == 0)
                .map(|t| t.id)
                .collect();
            if keep {
                assert_eq!(matched, vec![ids[0]]);
                assert_eq!(r.matched_by_link, 1);
            } else {
                assert_eq!(matched, vec![ids[1]]);
                assert_eq!(r.matched_by_link, 0);
            }
        }
    }

    #[test]
    fn mahalanobis_gating_uses_the_covariances() {
        let mut st = settings();
        st.gating = GlobalGating::Mahalanobis;
        let mut s = WorldSort::new(st);
        for _ in 0..5 {
            s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
        }
        // 1.5 m off with 0.1 m sigma: far outside the gate; a new track is born.
        s.update(0.1, &[m(1.5, 0.0)], |_, _| true);
        assert_eq!(s.tracks().len(), 2);
        let mut s = WorldSort::new(st);
        for _ in 0..5 {
            s.update(0.1, &[m(0.0, 0.0)], |_, _| true);
        }
        // The same offset from a target whose covariance says 1 m along x: matched.
        let loose = Measurement {
            cov: [1.0, 0.0, 0.0, 0.01],
            ..m(1.5, 0.0)
        };
        s.update(0.1, &[loose], |_, _| true);
        assert_eq!(s.tracks().len(), 1);
    }

    #[test]
    fn crossing_objects_swap_ids_without_appearance_and_keep_them_with_it() {
        // A walks east along y = 0, B north along x = 0, both at 1 m/s; they meet at the
        // origin, and there A turns north and B east. The motion model expects each to go
        // on straight, so without appearance the tracks swap; with it (A and B look
        // different to every camera) each keeps its own.
        use crate::appearance::tests::look;
        let (la, lb) = (look(0, 1, 0.2), look(1, 0, 0.2));
        let at = |x: f64, y: f64, drone: u32, id: u64, v: &crate::appearance::Vector| {
            let mut looks = Looks::default();
            looks.set(drone, v);
            Measurement {
                sources: vec![(drone, id)],
                looks,
                ..m(x, y)
            }
        };
        let steps = |appearance: bool| {
            let mut st = settings();
            st.appearance = appearance;
            let mut s = WorldSort::new(st);
            let mut ids = Vec::new();
            for k in -30i32..=30 {
                let t = k as f64 * 0.1;
                let (a, b) = if k <= 0 {
                    ((t, 0.0), (0.0, t))
                } else {
                    ((0.0, t), (t, 0.0))
                };
                // Drone 0 sees A, drone 1 sees B (their own per-drone tracks).
                s.update(
                    0.1,
                    &[at(a.0, a.1, 0, 1, &la), at(b.0, b.1, 1, 2, &lb)],
                    |_, _| true,
                );
                let id_at = |p: (f64, f64)| {
                    s.tracks()
                        .iter()
                        .find(|t| (t.state[0] - p.0).hypot(t.state[1] - p.1) < 0.5)
                        .map(|t| t.id)
                };
                ids.push((id_at(a), id_at(b)));
            }
            ids
        };
        let without = steps(false);
        let with = steps(true);
        let (first, last) = (with[5], with[with.len() - 1]);
        assert!(first.0.is_some() && first.1.is_some() && first.0 != first.1);
        assert_eq!(last, first, "with appearance each keeps its id: {with:?}");
        assert_eq!(without[5], first);
        let end = without[without.len() - 1];
        assert_eq!(
            (end.0, end.1),
            (first.1, first.0),
            "without, they swap: {without:?}"
        );
    }
}
