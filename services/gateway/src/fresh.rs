//! Freshness of what comes in, without synchronised clocks: every message carries its
//! sender's send time (on the sender's clock); per sending site the receiver keeps the
//! smallest `arrival - send` seen lately, which is the clocks' offset plus the link's base
//! latency. A message that took more than `max_delay` longer than that is stale: what was
//! held back by a cut link and arrives in a burst when it returns is dropped (and becomes
//! the receiver's sequence gaps), not delivered seconds late.
//!
//! A sender whose clock moved (its host rebooted) looks stale for good; once messages have
//! been stale for [`REBASE_NS`] of arrival time in a row, the current delay is the new base.

use std::collections::HashMap;

/// The smallest delay is taken over two windows of this length (the newer and the one
/// before), so a lasting change of the base is followed within two windows.
pub const WINDOW_NS: u64 = 10_000_000_000;
/// Stale for this long in a row: the sender's clock moved, start again from now.
pub const REBASE_NS: u64 = 2_000_000_000;

#[derive(Debug, Clone, Copy)]
struct Site {
    cur_min: i128,
    prev_min: i128,
    cur_start: u64,
    /// Arrival time of the first message of the current stale streak.
    stale_since: Option<u64>,
}

/// Per sending site, the base delay and the staleness rule.
#[derive(Debug, Clone)]
pub struct Freshness {
    max_delay_ns: i128,
    sites: HashMap<String, Site>,
}

impl Freshness {
    pub fn new(max_delay_ms: u64) -> Self {
        Self {
            max_delay_ns: max_delay_ms as i128 * 1_000_000,
            sites: HashMap::new(),
        }
    }

    /// A message of `site` sent at `sent_ns` (its clock) arrives at `now_ns` (ours): whether
    /// it is fresh.
    pub fn fresh(&mut self, site: &str, sent_ns: u64, now_ns: u64) -> bool {
        let d = now_ns as i128 - sent_ns as i128;
        let s = self.sites.entry(site.to_string()).or_insert(Site {
            cur_min: d,
            prev_min: d,
            cur_start: now_ns,
            stale_since: None,
        });
        if now_ns.saturating_sub(s.cur_start) > WINDOW_NS {
            s.prev_min = s.cur_min;
            s.cur_min = d;
            s.cur_start = now_ns;
        } else {
            s.cur_min = s.cur_min.min(d);
        }
        let base = s.cur_min.min(s.prev_min);
        if d - base <= self.max_delay_ns {
            s.stale_since = None;
            return true;
        }
        let since = *s.stale_since.get_or_insert(now_ns);
        if now_ns.saturating_sub(since) >= REBASE_NS {
            (s.cur_min, s.prev_min, s.cur_start, s.stale_since) = (d, d, now_ns, None);
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_burst_held_back_by_a_cut_link_is_stale_and_the_flow_after_it_fresh() {
        let mut f = Freshness::new(500);
        // Sender's clock 7 s behind ours, 2 ms latency, a message every 100 ms.
        let offset = 7_000 * MS;
        let mut fresh = 0;
        for k in 0..50u64 {
            let sent = 1_000 * MS + k * 100 * MS;
            fresh += f.fresh("a", sent, sent + offset + 2 * MS) as u32;
        }
        assert_eq!(fresh, 50);
        // The link is cut for 3 s: 30 messages wait, then arrive together.
        let back = 1_000 * MS + 50 * 100 * MS + 3_000 * MS + offset;
        let stale = (50..80u64)
            .filter(|k| !f.fresh("a", 1_000 * MS + k * 100 * MS, back))
            .count();
        assert!(stale >= 25, "{stale} of the held-back messages refused");
        // What is sent after the link came back is fresh again.
        let sent = 1_000 * MS + 80 * 100 * MS + 3_000 * MS;
        assert!(f.fresh("a", sent, sent + offset + 3 * MS));
        assert!(f.fresh("b", 5, 5_000 * MS), "another site has its own base");
    }

    #[test]
    fn a_sender_whose_clock_moved_is_taken_again_after_a_while() {
        let mut f = Freshness::new(500);
        assert!(f.fresh("a", 10_000 * MS, 10_001 * MS));
        // The sender rebooted: its clock restarted near 0, so every delay looks huge.
        let mut now = 10_100 * MS;
        let mut sent = 5 * MS;
        assert!(!f.fresh("a", sent, now));
        while now < 10_100 * MS + REBASE_NS - 100 * MS {
            now += 100 * MS;
            sent += 100 * MS;
            assert!(!f.fresh("a", sent, now));
        }
        now += 200 * MS;
        sent += 200 * MS;
        assert!(
            f.fresh("a", sent, now),
            "rebased after {REBASE_NS} ns of staleness"
        );
        assert!(f.fresh("a", sent + 100 * MS, now + 100 * MS));
    }
}
