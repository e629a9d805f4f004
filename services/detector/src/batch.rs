//! When a batch goes out, like DeepStream's nvstreammux: as soon as every drone has a new
//! frame, or `batch_timeout` after the first frame of the batch arrived. A drone that missed
//! [`ABSENT_AFTER`] batches in a row is not waited for any more (its quadrant stays empty and
//! the batch is partial), so a gone drone does not hold every batch up to the timeout; its next
//! frame makes it awaited again.

/// Batches a drone may miss in a row before it is no longer waited for.
pub const ABSENT_AFTER: u32 = 3;

/// A frame (or anything) waiting for its batch, with the time it was received.
#[derive(Debug)]
pub struct Pending<T> {
    pub item: T,
    pub recv_ns: u64,
}

/// Why a batch is ready.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ready {
    /// Every drone has a frame.
    Full,
    /// Every drone still awaited has a frame, others are absent.
    WithoutAbsent,
    /// The timeout passed.
    Timeout,
}

#[derive(Debug)]
pub struct Batcher<T> {
    slots: Vec<Option<Pending<T>>>,
    missed: Vec<u32>,
    first_ns: Option<u64>,
    timeout_ns: u64,
}

impl<T> Batcher<T> {
    pub fn new(slots: usize, timeout_ns: u64) -> Self {
        Self {
            slots: (0..slots).map(|_| None).collect(),
            missed: vec![0; slots],
            first_ns: None,
            timeout_ns,
        }
    }

    /// Puts `item` in `slot`; returns the frame it replaces (stale: never inferred).
    pub fn offer(&mut self, slot: usize, item: T, now_ns: u64) -> Option<T> {
        self.first_ns.get_or_insert(now_ns);
        self.missed[slot] = 0;
        self.slots[slot]
            .replace(Pending {
                item,
                recv_ns: now_ns,
            })
            .map(|p| p.item)
    }

    /// Removes and returns what `slot` holds.
    pub fn remove(&mut self, slot: usize) -> Option<T> {
        let p = self.slots[slot].take().map(|p| p.item);
        if self.slots.iter().all(Option::is_none) {
            self.first_ns = None;
        }
        p
    }

    pub fn has(&self, slot: usize) -> bool {
        self.slots[slot].is_some()
    }

    /// Whether the batch should go out at `now_ns`.
    pub fn ready(&self, now_ns: u64) -> Option<Ready> {
        let first = self.first_ns?;
        if self.slots.iter().all(Option::is_some) {
            return Some(Ready::Full);
        }
        let awaited_all = self
            .slots
            .iter()
            .zip(&self.missed)
            .all(|(s, &m)| s.is_some() || m >= ABSENT_AFTER);
        if awaited_all {
            return Some(Ready::WithoutAbsent);
        }
        (now_ns.saturating_sub(first) >= self.timeout_ns).then_some(Ready::Timeout)
    }

    /// Takes the batch: one entry per slot, `None` for a drone without a frame (whose miss
    /// is counted).
    pub fn take(&mut self) -> Vec<Option<Pending<T>>> {
        self.first_ns = None;
        let out: Vec<_> = self.slots.iter_mut().map(Option::take).collect();
        for (m, s) in self.missed.iter_mut().zip(&out) {
            if s.is_none() {
                *m = m.saturating_add(1);
            }
        }
        out
    }

    /// Drones not waited for now.
    pub fn absent(&self) -> usize {
        self.missed.iter().filter(|&&m| m >= ABSENT_AFTER).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_batch_is_full_when_every_drone_has_a_frame() {
        let mut b = Batcher::new(3, 50 * MS);
        assert_eq!(b.ready(0), None);
        b.offer(0, "a", 0);
        b.offer(2, "c", MS);
        assert_eq!(b.ready(2 * MS), None);
        b.offer(1, "b", 3 * MS);
        assert_eq!(b.ready(3 * MS), Some(Ready::Full));
        let got: Vec<_> = b.take().into_iter().map(|p| p.map(|p| p.item)).collect();
        assert_eq!(got, vec![Some("a"), Some("b"), Some("c")]);
        assert_eq!(b.ready(100 * MS), None);
    }

    #[test]
    fn the_timeout_counts_from_the_first_frame_and_a_newer_frame_replaces_an_older() {
        let mut b = Batcher::new(2, 50 * MS);
        b.offer(0, 1, 10 * MS);
        assert_eq!(b.offer(0, 2, 40 * MS), Some(1));
        assert_eq!(b.ready(59 * MS), None);
        assert_eq!(b.ready(60 * MS), Some(Ready::Timeout));
        let got = b.take();
        assert_eq!(
            got[0].as_ref().map(|p| (p.item, p.recv_ns)),
            Some((2, 40 * MS))
        );
        assert!(got[1].is_none());
    }

    #[test]
    fn a_gone_drone_is_no_longer_waited_for_and_comes_back_with_its_next_frame() {
        let mut b = Batcher::new(2, 50 * MS);
        let mut t = 0;
        for _ in 0..ABSENT_AFTER {
            b.offer(0, 0, t);
            assert_eq!(b.ready(t + MS), None);
            assert_eq!(b.ready(t + 50 * MS), Some(Ready::Timeout));
            b.take();
            t += 100 * MS;
        }
        assert_eq!(b.absent(), 1);
        b.offer(0, 0, t);
        assert_eq!(b.ready(t), Some(Ready::WithoutAbsent));
        b.take();
        // Back: awaited again.
        b.offer(1, 1, t + MS);
        assert_eq!(b.absent(), 0);
        assert_eq!(b.ready(t + 2 * MS), None);
        b.offer(0, 0, t + 3 * MS);
        assert_eq!(b.ready(t + 3 * MS), Some(Ready::Full));
    }

    #[test]
    fn removing_the_only_frame_resets_the_timeout() {
        let mut b = Batcher::new(2, 50 * MS);
        b.offer(0, 0, 0);
        assert_eq!(b.remove(0), Some(0));
        assert_eq!(b.ready(100 * MS), None);
    }
}
