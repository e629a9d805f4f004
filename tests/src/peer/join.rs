//! The join of the recorders (`det-recorder`, `loc-recorder`): each drone's frames (what a
//! service made of them) with the simulator's truth of their step, by (drone, seq).

use std::collections::HashMap;

/// Frames waiting for their truth, and truth waiting for its frames.
#[derive(Debug)]
pub struct Join<T, F> {
    truth: HashMap<u64, T>,
    frames: HashMap<(u32, u64), F>,
    newest: u64,
}

impl<T, F> Default for Join<T, F> {
    fn default() -> Self {
        Self {
            truth: HashMap::new(),
            frames: HashMap::new(),
            newest: 0,
        }
    }
}

impl<T, F> Join<T, F> {
    /// Frames and truth more than this many steps behind the newest are given up unjoined.
    pub const KEEP_STEPS: u64 = 256;

    /// Notes that step `seq` was heard of (the newest step decides what is given up).
    pub fn seen(&mut self, seq: u64) {
        self.newest = self.newest.max(seq);
    }

    /// The truth of step `seq`.
    pub fn truth(&mut self, seq: u64, t: T) {
        self.seen(seq);
        self.truth.insert(seq, t);
    }

    /// Drone `drone`'s frame of step `seq`.
    pub fn frame(&mut self, drone: u32, seq: u64, f: F) {
        self.seen(seq);
        self.frames.insert((drone, seq), f);
    }

    /// Takes out the frames whose truth came and covers their drone (`covers(truth, drone)`),
    /// in capture order: `((drone, seq), frame)`; [`Self::truth_of`] gives their truth.
    pub fn joined(&mut self, covers: impl Fn(&T, u32) -> bool) -> Vec<((u32, u64), F)> {
        let mut keys: Vec<(u32, u64)> = self
            .frames
            .keys()
            .filter(|(d, seq)| self.truth.get(seq).is_some_and(|t| covers(t, *d)))
            .copied()
            .collect();
        keys.sort_by_key(|&(d, seq)| (seq, d));
        keys.into_iter()
            .filter_map(|k| Some((k, self.frames.remove(&k)?)))
            .collect()
    }

    pub fn truth_of(&self, seq: u64) -> Option<&T> {
        self.truth.get(&seq)
    }

    /// Gives up what is more than [`Self::KEEP_STEPS`] behind the newest step.
    pub fn forget_old(&mut self) {
        let horizon = self.newest.saturating_sub(Self::KEEP_STEPS);
        self.truth.retain(|seq, _| *seq >= horizon);
        self.frames.retain(|(_, seq), _| *seq >= horizon);
    }

    pub fn newest(&self) -> u64 {
        self.newest
    }

    /// Frames still without truth.
    pub fn waiting(&self) -> usize {
        self.frames.len()
    }

    /// Steps of truth kept.
    pub fn truth_steps(&self) -> usize {
        self.truth.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_join_their_step_s_truth_in_capture_order_and_old_ones_are_given_up() {
        // Truth of a step: the drones it covers.
        let mut j: Join<Vec<u32>, &str> = Join::default();
        j.frame(1, 5, "d1s5");
        j.frame(0, 5, "d0s5");
        j.frame(0, 4, "d0s4");
        j.frame(2, 5, "d2s5");
        assert!(j.joined(|t, d| t.contains(&d)).is_empty(), "no truth yet");
        j.truth(5, vec![0, 1]);
        j.truth(4, vec![0]);
        let got = j.joined(|t, d| t.contains(&d));
        assert_eq!(got, [((0, 4), "d0s4"), ((0, 5), "d0s5"), ((1, 5), "d1s5")]);
        assert_eq!(j.truth_of(5), Some(&vec![0, 1]));
        assert_eq!(j.waiting(), 1, "drone 2 is not in step 5's truth");
        let keep = Join::<Vec<u32>, &str>::KEEP_STEPS;
        j.seen(5 + keep);
        j.forget_old();
        assert_eq!((j.waiting(), j.truth_steps()), (1, 1), "step 5 is kept");
        j.seen(6 + keep);
        j.forget_old();
        assert_eq!((j.waiting(), j.truth_steps()), (0, 0));
    }
}
