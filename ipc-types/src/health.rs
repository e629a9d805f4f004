//! Health counters: named, monotonic (or gauges), published in every heartbeat; a problem is
//! counted always and logged the first time only.

use std::collections::HashSet;
use std::fmt::Display;

use crate::fixed::FixedStr;
use crate::messages::{Counter, Health, MAX_COUNTERS};

/// Handle of a registered counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CounterId(usize);

/// Named monotonic counters, published in every heartbeat.
#[derive(Debug, Default)]
pub struct Counters {
    names: Vec<&'static str>,
    values: Vec<u64>,
    /// Problem kinds already logged (each is logged once, counted always).
    logged: HashSet<&'static str>,
}

impl Counters {
    /// Registers `name` (at most [`MAX_COUNTERS`] are published; more are kept locally).
    pub fn register(&mut self, name: &'static str) -> CounterId {
        if let Some(i) = self.names.iter().position(|n| *n == name) {
            return CounterId(i);
        }
        if self.names.len() == MAX_COUNTERS {
            tracing::warn!(
                "more than {MAX_COUNTERS} health counters: {name} and later ones are counted \
                 but not published"
            );
        }
        self.names.push(name);
        self.values.push(0);
        CounterId(self.names.len() - 1)
    }

    pub fn add(&mut self, id: CounterId, n: u64) {
        self.values[id.0] = self.values[id.0].saturating_add(n);
    }

    /// Registers every name of `names`, in order (so a service's counters are published at
    /// 0 from its start).
    pub fn register_all(&mut self, names: &[&'static str]) {
        for name in names {
            self.register(name);
        }
    }

    /// Adds `n` to the counter `name`, registering it on first use.
    pub fn add_to(&mut self, name: &'static str, n: u64) {
        let id = self.register(name);
        self.add(id, n);
    }

    /// Sets the gauge `name`, registering it on first use.
    pub fn set_to(&mut self, name: &'static str, v: u64) {
        let id = self.register(name);
        self.set(id, v);
    }

    pub fn inc(&mut self, id: CounterId) {
        self.add(id, 1);
    }

    /// Sets a gauge-like counter (e.g. last inference time in µs).
    pub fn set(&mut self, id: CounterId, v: u64) {
        self.values[id.0] = v;
    }

    pub fn get(&self, id: CounterId) -> u64 {
        self.values[id.0]
    }

    pub fn value(&self, name: &str) -> Option<u64> {
        self.names
            .iter()
            .position(|n| *n == name)
            .map(|i| self.values[i])
    }

    /// Every counter, name and value, in the order registered.
    pub fn iter(&self) -> impl Iterator<Item = (&'static str, u64)> + '_ {
        self.names.iter().copied().zip(self.values.iter().copied())
    }

    /// Counts a problem of `kind` (a counter of that name) and logs it the first time only.
    pub fn problem(&mut self, kind: &'static str, detail: impl Display) {
        let id = self.register(kind);
        self.inc(id);
        if self.logged.insert(kind) {
            tracing::warn!("{kind}: {detail} (further cases are counted in health, not logged)");
        }
    }

    pub fn write_into(&self, health: &mut Health) {
        health.counters.clear();
        for (name, value) in self.names.iter().zip(&self.values).take(MAX_COUNTERS) {
            health.counters.push(Counter {
                name: FixedStr::new(name),
                value: *value,
            });
        }
    }
}

/// Messages that never arrived, from the sequence numbers of one upstream (one drone's
/// stage). A number at or below the last one seen means the upstream restarted and counts
/// nothing: the count starts again from it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqGaps {
    last: Option<u64>,
}

impl SeqGaps {
    /// Records `seq` and returns how many numbers were skipped since the last one.
    pub fn observe(&mut self, seq: u64) -> u64 {
        let missed = match self.last {
            Some(last) if seq > last => seq - last - 1,
            _ => 0,
        };
        self.last = Some(seq);
        missed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_register_once_and_problems_count() {
        let mut c = Counters::default();
        let a = c.register("frames_in");
        assert_eq!(c.register("frames_in"), a);
        c.inc(a);
        c.add(a, 2);
        c.problem("bad_frame", "size 3");
        c.problem("bad_frame", "size 4");
        assert_eq!(c.value("frames_in"), Some(3));
        assert_eq!(c.value("bad_frame"), Some(2));
        let mut h = Health::default();
        c.write_into(&mut h);
        assert_eq!(h.counter("bad_frame"), Some(2));
    }

    #[test]
    fn seq_gaps_count_skipped_numbers_and_restart_on_a_lower_one() {
        let mut g = SeqGaps::default();
        assert_eq!(g.observe(7), 0, "the first message has nothing before it");
        assert_eq!(g.observe(8), 0);
        assert_eq!(g.observe(11), 2);
        assert_eq!(g.observe(11), 0, "a repeat is not a gap");
        assert_eq!(g.observe(0), 0, "upstream restarted");
        assert_eq!(g.observe(1), 0);
        assert_eq!(g.observe(4), 2);
    }
}
