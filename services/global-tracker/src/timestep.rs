//! Which messages form a timestep in the service. Each drone's newest targets message
//! waits in its slot; a timestep is fused when every *live* drone has one waiting, or
//! `step_timeout` after the first one arrived, or when a drone sends again before the
//! step was fused (its second message opens the next step). A drone is live while its
//! last message is at most `drone_timeout` old: a silent drone drops out (the others are
//! no longer held up by it) and comes back with its next message. Times are the host's
//! monotonic clock at arrival; the fused step stands for the newest capture time in it.

/// The timestep state of the service's drones (indices into its list of drones).
#[derive(Debug, Clone)]
pub struct Assembler {
    slots: Vec<Slot>,
    step_timeout_ns: u64,
    drone_timeout_ns: u64,
    opened_ns: Option<u64>,
}

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    last_arrival_ns: Option<u64>,
    pending: bool,
}

/// What [`Assembler::arrive`] asks of the caller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pending {
    /// Keep the message in the drone's slot.
    Store,
    /// The drone already has a message waiting: fuse the step first, then store.
    FuseFirst,
}

impl Assembler {
    pub fn new(drones: usize, step_timeout_ns: u64, drone_timeout_ns: u64) -> Self {
        Self {
            slots: vec![Slot::default(); drones],
            step_timeout_ns,
            drone_timeout_ns,
            opened_ns: None,
        }
    }

    /// A message of drone `i` arrived at `now_ns`; call [`Assembler::store`] after fusing
    /// when told [`Pending::FuseFirst`].
    pub fn arrive(&mut self, i: usize, now_ns: u64) -> Pending {
        if self.slots[i].pending {
            return Pending::FuseFirst;
        }
        self.store(i, now_ns);
        Pending::Store
    }

    /// Puts drone `i`'s message into its slot.
    pub fn store(&mut self, i: usize, now_ns: u64) {
        let s = &mut self.slots[i];
        s.pending = true;
        s.last_arrival_ns = Some(now_ns);
        self.opened_ns.get_or_insert(now_ns);
    }

    fn live(&self, i: usize, now_ns: u64) -> bool {
        self.slots[i]
            .last_arrival_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= self.drone_timeout_ns)
    }

    /// Drones that are live at `now_ns`.
    pub fn live_count(&self, now_ns: u64) -> usize {
        (0..self.slots.len())
            .filter(|&i| self.live(i, now_ns))
            .count()
    }

    /// Whether the waiting messages should be fused now.
    pub fn due(&self, now_ns: u64) -> bool {
        let Some(opened) = self.opened_ns else {
            return false;
        };
        if now_ns.saturating_sub(opened) >= self.step_timeout_ns {
            return true;
        }
        (0..self.slots.len()).all(|i| self.slots[i].pending || !self.live(i, now_ns))
    }

    /// The drones (indices) whose messages form the step; empties the slots.
    pub fn take(&mut self) -> Vec<usize> {
        self.opened_ns = None;
        let mut out = Vec::new();
        for (i, s) in self.slots.iter_mut().enumerate() {
            if s.pending {
                out.push(i);
                s.pending = false;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_step_waits_for_every_live_drone_then_goes() {
        let mut a = Assembler::new(3, 100 * MS, 1000 * MS);
        // Start-up: nobody live yet; the first message alone makes a step.
        assert_eq!(a.arrive(0, 0), Pending::Store);
        assert!(a.due(0));
        assert_eq!(a.take(), vec![0]);
        for i in 0..3 {
            a.arrive(i, 10 * MS);
        }
        assert_eq!(a.take(), vec![0, 1, 2]);
        a.arrive(2, 40 * MS);
        a.arrive(0, 41 * MS);
        assert!(!a.due(42 * MS));
        a.arrive(1, 43 * MS);
        assert!(a.due(43 * MS));
        assert_eq!(a.take(), vec![0, 1, 2]);
    }

    #[test]
    fn a_late_drone_is_waited_for_only_up_to_the_step_timeout() {
        let mut a = Assembler::new(2, 100 * MS, 1000 * MS);
        a.arrive(0, 0);
        a.arrive(1, 0);
        a.take();
        a.arrive(0, 30 * MS);
        assert!(!a.due(129 * MS));
        assert!(a.due(130 * MS));
        assert_eq!(a.take(), vec![0]);
    }

    #[test]
    fn a_silent_drone_drops_out_and_comes_back() {
        let mut a = Assembler::new(2, 100 * MS, 500 * MS);
        a.arrive(0, 0);
        a.arrive(1, 0);
        a.take();
        // Drone 1 goes silent: after 500 ms drone 0 is no longer held up by it.
        a.arrive(0, 600 * MS);
        assert!(a.due(600 * MS));
        assert_eq!(a.take(), vec![0]);
        assert_eq!(a.live_count(600 * MS), 1);
        a.arrive(1, 700 * MS);
        assert_eq!(a.live_count(700 * MS), 2);
        assert!(!a.due(700 * MS));
    }

    #[test]
    fn a_second_message_of_a_drone_closes_the_step() {
        let mut a = Assembler::new(2, 100 * MS, 1000 * MS);
        a.arrive(0, 0);
        a.arrive(1, 0);
        a.take();
        a.arrive(0, 10 * MS);
        assert_eq!(a.arrive(0, 20 * MS), Pending::FuseFirst);
        assert_eq!(a.take(), vec![0]);
        a.store(0, 20 * MS);
        assert_eq!(a.take(), vec![0]);
    }
}
