//! What makes up a global count's error, step by step (`skyweave-eval global --breakdown`).
//!
//! Each step the counted world tracks and the actors are paired greedily, nearest first,
//! within `near_m`. Then (estimated = paired + false + duplicates, truth = paired + missed):
//! - **false object**: a counted track with no actor within `near_m` (a detector's false
//!   positive that became an object, e.g. a tree trunk seen as a person);
//! - **duplicate**: a counted track left over beside an actor that another track took (one
//!   person counted twice: several drones' views not merged, or a new id beside a coasting
//!   old one);
//! - a **missed** actor, by the first reason that holds:
//!   - *unseen*: no camera saw it (truth box at least the run's `min_visible` visible);
//!   - *undetected*: seen, but no drone's target lies within `near_m` (the detector, the
//!     per-drone tracker or the localization lost it);
//!   - *held back*: an uncounted world track within `near_m` is held back by multi-view
//!     evidence;
//!   - *streak*: an uncounted confirmed world track within `near_m`, matched in this step
//!     (SORT reports it again only after `min_hits` steps in a row: a step without
//!     targets broke its streak);
//!   - *coasting*: an uncounted confirmed world track within `near_m`, unmatched in this
//!     step (no target near, or one taken for a neighbour's duplicate);
//!   - *tentative*: only an unconfirmed world track within `near_m` (a new track: the old
//!     one died in a gap, or the targets jumped beyond its gate: id churn);
//!   - *merged*: targets near it but no world track of its own (Algorithm 1 took it for a
//!     neighbour's duplicate, or the targets were filtered).
//!
//! The error adds up: estimated - truth = false + duplicates - missed. So the share of
//! steps whose count would be right with one kind of error removed says what fixing that
//! kind pays while the others stay ([`CountErrors::right_without`]).

use std::collections::HashMap;

/// Why an actor went uncounted, in the order of the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Miss {
    Unseen = 0,
    Undetected = 1,
    HeldBack = 2,
    Streak = 3,
    Coasting = 4,
    Tentative = 5,
    Merged = 6,
}

impl Miss {
    pub const ALL: [Miss; 7] = [
        Miss::Unseen,
        Miss::Undetected,
        Miss::HeldBack,
        Miss::Streak,
        Miss::Coasting,
        Miss::Tentative,
        Miss::Merged,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Miss::Unseen => "unseen",
            Miss::Undetected => "undetected",
            Miss::HeldBack => "held back",
            Miss::Streak => "streak",
            Miss::Coasting => "coasting",
            Miss::Tentative => "tentative",
            Miss::Merged => "merged",
        }
    }
}

/// One actor of a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActorView {
    pub x: f64,
    pub y: f64,
    /// Some camera saw it.
    pub seen: bool,
}

/// One world track of a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackView {
    pub x: f64,
    pub y: f64,
    pub counted: bool,
    pub confirmed: bool,
    /// Matched in this step.
    pub matched: bool,
    /// Held back from the count by multi-view evidence.
    pub held_back: bool,
    /// Bit `d` set: drone `d` fed its last match.
    pub drones: u32,
}

/// The errors of one step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepErrors {
    pub paired: u32,
    /// The false objects: position and the drones that fed them.
    pub false_objects: Vec<([f64; 2], u32)>,
    pub duplicates: u32,
    /// The duplicates (their index in the step's tracks).
    pub duplicate_tracks: Vec<usize>,
    /// Missed actors by [`Miss`] (index = `Miss as usize`).
    pub missed: [u32; 7],
    /// Each missed actor (its index in the step's actors) and why.
    pub missed_actors: Vec<(usize, Miss)>,
}

impl StepErrors {
    pub fn missed_total(&self) -> u32 {
        self.missed.iter().sum()
    }
}

/// Classifies one step: `actors`, every live world track, and every drone's target
/// positions (before Algorithm 1).
pub fn classify(
    actors: &[ActorView],
    tracks: &[TrackView],
    targets: &[[f64; 2]],
    near_m: f64,
) -> StepErrors {
    let d = |ax: f64, ay: f64, bx: f64, by: f64| (ax - bx).hypot(ay - by);
    let counted: Vec<(usize, &TrackView)> = (tracks.iter().enumerate())
        .filter(|(_, t)| t.counted)
        .collect();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, a) in actors.iter().enumerate() {
        for (j, (_, t)) in counted.iter().enumerate() {
            let dd = d(a.x, a.y, t.x, t.y);
            if dd <= near_m {
                pairs.push((dd, i, j));
            }
        }
    }
    pairs.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)).then(p.2.cmp(&q.2)));
    let mut actor_paired = vec![false; actors.len()];
    let mut track_paired = vec![false; counted.len()];
    let mut e = StepErrors::default();
    for (_, i, j) in pairs {
        if !actor_paired[i] && !track_paired[j] {
            actor_paired[i] = true;
            track_paired[j] = true;
            e.paired += 1;
        }
    }
    for ((k, t), _) in counted.iter().zip(&track_paired).filter(|(_, p)| !**p) {
        if actors.iter().any(|a| d(a.x, a.y, t.x, t.y) <= near_m) {
            e.duplicates += 1;
            e.duplicate_tracks.push(*k);
        } else {
            e.false_objects.push(([t.x, t.y], t.drones));
        }
    }
    for (k, (a, _)) in (actors.iter().zip(&actor_paired).enumerate()).filter(|(_, (_, p))| !**p) {
        let near_uncounted = || {
            tracks
                .iter()
                .filter(|t| !t.counted && d(a.x, a.y, t.x, t.y) <= near_m)
        };
        let why = if !a.seen {
            Miss::Unseen
        } else if !targets.iter().any(|p| d(a.x, a.y, p[0], p[1]) <= near_m) {
            Miss::Undetected
        } else if near_uncounted().any(|t| t.held_back) {
            Miss::HeldBack
        } else if near_uncounted().any(|t| t.confirmed && t.matched) {
            Miss::Streak
        } else if near_uncounted().any(|t| t.confirmed) {
            Miss::Coasting
        } else if near_uncounted().next().is_some() {
            Miss::Tentative
        } else {
            Miss::Merged
        };
        e.missed[why as usize] += 1;
        e.missed_actors.push((k, why));
    }
    e
}

/// A kind of error, for [`CountErrors::right_without`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    FalseObjects,
    Duplicates,
    Missed(Miss),
}

/// The errors of a whole run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CountErrors {
    pub steps: u32,
    /// Steps whose count is right.
    pub right: u32,
    pub false_objects: u32,
    pub duplicates: u32,
    pub missed: [u32; 7],
    /// Steps that would be right with false objects, duplicates, or each kind of miss
    /// removed (the rest left as it was).
    right_without_false: u32,
    right_without_duplicates: u32,
    right_without_missed: [u32; 7],
    /// Steps that would be right with false objects and duplicates both removed.
    right_without_over: u32,
    /// False-object steps by 1 m ground cell: (steps, drones that fed them).
    false_cells: HashMap<(i64, i64), (u32, u32)>,
}

impl CountErrors {
    /// Adds a step whose count was `estimated` of `truth` actors. (The step's own
    /// estimate is `paired + false + duplicates`; `estimated` is passed so that a count the
    /// tracker made otherwise shows.)
    pub fn add(&mut self, estimated: u32, truth: u32, e: &StepErrors) {
        let (est, truth) = (estimated as i64, truth as i64);
        let f = e.false_objects.len() as i64;
        let dup = e.duplicates as i64;
        self.steps += 1;
        self.right += (est == truth) as u32;
        self.false_objects += f as u32;
        self.duplicates += e.duplicates;
        self.right_without_false += (est - f == truth) as u32;
        self.right_without_duplicates += (est - dup == truth) as u32;
        self.right_without_over += (est - f - dup == truth) as u32;
        for m in Miss::ALL {
            let k = m as usize;
            self.missed[k] += e.missed[k];
            self.right_without_missed[k] += (est + e.missed[k] as i64 == truth) as u32;
        }
        for &(p, drones) in &e.false_objects {
            let c = self
                .false_cells
                .entry((p[0].floor() as i64, p[1].floor() as i64))
                .or_default();
            c.0 += 1;
            c.1 |= drones;
        }
    }

    /// Share of steps whose count would be right with `kind` removed.
    pub fn right_without(&self, kind: ErrorKind) -> f64 {
        let n = match kind {
            ErrorKind::FalseObjects => self.right_without_false,
            ErrorKind::Duplicates => self.right_without_duplicates,
            ErrorKind::Missed(m) => self.right_without_missed[m as usize],
        };
        n as f64 / self.steps.max(1) as f64
    }

    /// Share of steps whose count would be right with false objects and duplicates removed.
    pub fn right_without_over(&self) -> f64 {
        self.right_without_over as f64 / self.steps.max(1) as f64
    }

    /// Per step, on average.
    pub fn per_step(&self, n: u32) -> f64 {
        n as f64 / self.steps.max(1) as f64
    }

    /// The `n` ground places (2 m squares, merged from 1 m cells) with the most
    /// false-object steps: (centre x, centre y, steps, drones mask), most first.
    pub fn false_places(&self, n: usize) -> Vec<(f64, f64, u32, u32)> {
        let mut cells: Vec<((i64, i64), (u32, u32))> =
            self.false_cells.iter().map(|(k, v)| (*k, *v)).collect();
        cells.sort_by(|a, b| b.1.0.cmp(&a.1.0).then(a.0.cmp(&b.0)));
        let mut used: Vec<(i64, i64)> = Vec::new();
        let mut out = Vec::new();
        for (c, _) in &cells {
            if used.contains(c) {
                continue;
            }
            // The cell and its unused neighbours.
            let (mut steps, mut drones, mut sx, mut sy) = (0u32, 0u32, 0.0, 0.0);
            for (k, v) in &cells {
                if (k.0 - c.0).abs() <= 1 && (k.1 - c.1).abs() <= 1 && !used.contains(k) {
                    used.push(*k);
                    steps += v.0;
                    drones |= v.1;
                    sx += (k.0 as f64 + 0.5) * v.0 as f64;
                    sy += (k.1 as f64 + 0.5) * v.0 as f64;
                }
            }
            let w = steps.max(1) as f64;
            out.push((sx / w, sy / w, steps, drones));
            if out.len() == n {
                break;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn actor(x: f64, y: f64, seen: bool) -> ActorView {
        ActorView { x, y, seen }
    }

    fn track(x: f64, y: f64, counted: bool, held_back: bool, drones: u32) -> TrackView {
        TrackView {
            x,
            y,
            counted,
            confirmed: counted,
            matched: true,
            held_back,
            drones,
        }
    }

    #[test]
    fn every_kind_of_error_is_told_apart() {
        let actors = [
            actor(0.0, 0.0, true),   // paired, and a duplicate beside it
            actor(10.0, 0.0, false), // nobody saw it
            actor(0.0, 10.0, true),  // seen, no target near
            actor(5.0, 5.0, true),   // a held-back track
            actor(-5.0, 5.0, true),  // a tentative track
            actor(5.0, -5.0, true),  // a confirmed track out of the count
            actor(8.0, -8.0, true),  // a confirmed track coasting
            actor(-5.0, -5.0, true), // a target, no track of its own
        ];
        let streak_broken = TrackView {
            confirmed: true,
            ..track(5.0, -5.2, false, false, 0b1)
        };
        let coasting = TrackView {
            matched: false,
            ..streak_broken
        };
        let tracks = [
            TrackView {
                x: 8.0,
                y: -8.1,
                ..coasting
            },
            streak_broken,
            track(0.2, 0.0, true, false, 0b1),
            track(-0.6, 0.3, true, false, 0b10),
            track(-0.8, -4.4, true, false, 0b1000), // a tree trunk of drone 3's
            track(5.1, 5.0, false, true, 0b1),
            track(-5.0, 5.2, false, false, 0b1),
        ];
        let targets = [
            [0.1, 0.0],
            [5.0, 5.1],
            [-5.0, 5.0],
            [5.0, -5.0],
            [8.0, -7.0],
            [-5.1, -5.0],
            [-0.8, -4.4],
        ];
        let e = classify(&actors, &tracks, &targets, 2.0);
        assert_eq!(e.paired, 1);
        assert_eq!((e.duplicates, &e.duplicate_tracks[..]), (1, &[3][..]));
        assert_eq!(e.false_objects, vec![([-0.8, -4.4], 0b1000)]);
        assert_eq!(e.missed, [1; 7]);
        // The error adds up: 3 counted, 8 actors.
        let est = tracks.iter().filter(|t| t.counted).count() as i64;
        assert_eq!(
            est - actors.len() as i64,
            e.false_objects.len() as i64 + e.duplicates as i64 - e.missed_total() as i64
        );
    }

    #[test]
    fn the_nearest_pairs_win_and_a_far_track_is_false() {
        // Two actors 1.5 m apart and two tracks: each track takes its own actor, not the
        // first actor listed.
        let actors = [actor(0.0, 0.0, true), actor(1.5, 0.0, true)];
        let tracks = [
            track(1.4, 0.0, true, false, 1),
            track(0.1, 0.0, true, false, 1),
            track(4.0, 0.0, true, false, 4),
        ];
        let e = classify(&actors, &tracks, &[], 2.0);
        assert_eq!((e.paired, e.duplicates, e.missed_total()), (2, 0, 0));
        assert_eq!(e.false_objects.len(), 1);
        // At a wider radius the far track is a duplicate instead.
        let e = classify(&actors, &tracks, &[], 3.0);
        assert_eq!((e.duplicates, e.false_objects.len()), (1, 0));
    }

    #[test]
    fn what_removing_each_kind_would_pay() {
        let mut c = CountErrors::default();
        let over = StepErrors {
            paired: 6,
            false_objects: vec![([-0.8, -4.4], 8)],
            ..StepErrors::default()
        };
        let under = StepErrors {
            paired: 5,
            missed: [0, 1, 0, 0, 0, 0, 0],
            ..StepErrors::default()
        };
        let both = StepErrors {
            paired: 5,
            false_objects: vec![([-0.6, -4.2], 8)],
            duplicates: 1,
            missed: [1, 0, 0, 0, 0, 0, 0],
            ..StepErrors::default()
        };
        c.add(7, 6, &over);
        c.add(5, 6, &under);
        c.add(7, 6, &both);
        c.add(6, 6, &StepErrors::default());
        assert_eq!((c.steps, c.right), (4, 1));
        // Removing the false objects rights the first and the third step.
        assert_eq!(c.right_without(ErrorKind::FalseObjects), 0.75);
        assert_eq!(c.right_without(ErrorKind::Duplicates), 0.5);
        assert_eq!(c.right_without_over(), 0.5);
        assert_eq!(c.right_without(ErrorKind::Missed(Miss::Undetected)), 0.5);
        assert_eq!(c.right_without(ErrorKind::Missed(Miss::Unseen)), 0.25);
        assert_eq!(c.per_step(c.false_objects), 0.5);
        // Both false steps lie in one place, fed by drone 3.
        let places = c.false_places(3);
        assert_eq!(places.len(), 1);
        let (x, y, steps, drones) = places[0];
        assert_eq!((steps, drones), (2, 8));
        assert!((x + 0.5).abs() < 1e-9 && (y + 4.5).abs() < 1e-9, "{x} {y}");
    }
}
