//! Rate, latency and loss statistics of one stream, as the probe reports them.

/// Latency samples and counts of one topic.
#[derive(Debug, Default, Clone)]
pub struct StreamStats {
    pub messages: u64,
    /// Objects the messages reported (boxes, tracks, ...).
    pub items: u64,
    /// Sequence gaps: messages that never arrived.
    pub missed: u64,
    /// Malformed messages (counted and skipped).
    pub invalid: u64,
    first_ns: Option<u64>,
    last_ns: Option<u64>,
    last_seq: Option<u64>,
    hop_us: Vec<f64>,
    age_us: Vec<f64>,
}

impl StreamStats {
    /// Records a message with sequence `seq` received at `now_ns`; `hop_ns` from its
    /// publisher's send stamp, `age_ns` from its capture.
    pub fn record(&mut self, seq: u64, now_ns: u64, hop_ns: Option<u64>, age_ns: Option<u64>) {
        self.messages += 1;
        self.first_ns.get_or_insert(now_ns);
        self.last_ns = Some(now_ns);
        if let Some(last) = self.last_seq
            && seq > last + 1
        {
            self.missed += seq - last - 1;
        }
        self.last_seq = Some(seq);
        if let Some(h) = hop_ns {
            push_bounded(&mut self.hop_us, h as f64 / 1e3, self.messages);
        }
        if let Some(a) = age_ns {
            push_bounded(&mut self.age_us, a as f64 / 1e3, self.messages);
        }
    }

    /// Messages per second over the span seen.
    pub fn rate_hz(&self) -> f64 {
        match (self.first_ns, self.last_ns) {
            (Some(a), Some(b)) if b > a && self.messages > 1 => {
                (self.messages - 1) as f64 / ((b - a) as f64 / 1e9)
            }
            _ => 0.0,
        }
    }

    pub fn hop_percentile_us(&self, p: f64) -> Option<f64> {
        percentile(&self.hop_us, p)
    }

    pub fn age_percentile_us(&self, p: f64) -> Option<f64> {
        percentile(&self.age_us, p)
    }

    /// Forgets the samples (not the sequence), for a new reporting window.
    pub fn reset_window(&mut self) {
        let last_seq = self.last_seq;
        *self = StreamStats {
            last_seq,
            ..Default::default()
        };
    }
}

/// Samples kept per stream: its percentiles are of the newest 4096 (2.3 min of a 30 Hz
/// topic); beyond it the newest overwrite the oldest, so a long-running probe reports its
/// recent past in at most 32 KiB per series. (At 1 << 17 the default deployment's probe grew
/// by 8.6 MiB over a ten-minute soak, still filling its buffers.)
pub const MAX_SAMPLES: usize = 1 << 12;

fn push_bounded(v: &mut Vec<f64>, x: f64, n: u64) {
    if v.len() < MAX_SAMPLES {
        v.push(x);
    } else {
        v[(n as usize) % MAX_SAMPLES] = x;
    }
}

pub use algorithms::stats::percentile;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_as_missed_and_rate_is_per_second() {
        let mut s = StreamStats::default();
        for (i, seq) in [1u64, 2, 3, 6, 7].iter().enumerate() {
            s.record(
                *seq,
                1_000_000_000 + i as u64 * 250_000_000,
                Some(1000),
                None,
            );
        }
        assert_eq!(s.missed, 2);
        assert!((s.rate_hz() - 4.0).abs() < 1e-9);
        assert_eq!(s.hop_percentile_us(50.0), Some(1.0));
    }

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        assert_eq!(percentile(&v, 50.0), Some(50.0));
        assert_eq!(percentile(&v, 99.0), Some(99.0));
        assert_eq!(percentile(&v, 100.0), Some(100.0));
        assert_eq!(percentile(&[], 50.0), None);
    }
}
