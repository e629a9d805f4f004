//! The restart policy of `skyweave up`, mirroring systemd's `Restart=`, `RestartSec=` and
//! `StartLimitBurst=`/`StartLimitIntervalSec=` so development behaves like deployment.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use ipc_types::config::{RestartPolicy, ServiceConfig};

/// Longest back-off between restarts.
pub const MAX_BACKOFF: Duration = Duration::from_secs(5);
/// A child that ran at least this long resets its back-off.
pub const STABLE_AFTER: Duration = Duration::from_secs(10);

/// How a child ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    Code(i32),
    Signal(i32),
}

impl Exit {
    pub fn is_success(&self) -> bool {
        *self == Exit::Code(0)
    }
}

/// What to do after a child ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    RestartAfter(Duration),
    /// Ended for good (policy says no, or it succeeded under `on-failure`).
    Done,
    /// Started too often within the interval: the unit is failed.
    StartLimitHit,
}

/// Restart bookkeeping of one unit.
#[derive(Debug)]
pub struct RestartState {
    policy: RestartPolicy,
    base: Duration,
    burst: u32,
    interval: Duration,
    starts: VecDeque<Instant>,
    backoff: Duration,
    pub restarts: u32,
}

impl RestartState {
    pub fn new(cfg: &ServiceConfig) -> Self {
        let base = Duration::from_secs_f64(cfg.restart_sec);
        Self {
            policy: cfg.restart,
            base,
            burst: cfg.start_limit_burst,
            interval: Duration::from_secs_f64(cfg.start_limit_interval_sec),
            starts: VecDeque::new(),
            backoff: base,
            restarts: 0,
        }
    }

    /// Records a start at `now`.
    pub fn started(&mut self, now: Instant) {
        self.starts.push_back(now);
    }

    /// Decides after the child, started at `started`, ended with `exit` at `now`.
    pub fn ended(&mut self, exit: Exit, started: Instant, now: Instant) -> Decision {
        let wants_restart = match self.policy {
            RestartPolicy::No => false,
            RestartPolicy::OnFailure => !exit.is_success(),
            RestartPolicy::Always => true,
        };
        if !wants_restart {
            return Decision::Done;
        }
        while let Some(&t) = self.starts.front() {
            if now.duration_since(t) > self.interval {
                self.starts.pop_front();
            } else {
                break;
            }
        }
        if self.starts.len() as u32 >= self.burst {
            return Decision::StartLimitHit;
        }
        let delay = if now.duration_since(started) >= STABLE_AFTER {
            self.base
        } else {
            self.backoff
        };
        self.backoff = (delay * 2).min(MAX_BACKOFF).max(self.base);
        self.restarts += 1;
        Decision::RestartAfter(delay)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(restart: RestartPolicy) -> ServiceConfig {
        ServiceConfig {
            name: "x".into(),
            program: "x".into(),
            args: vec![],
            restart,
            restart_sec: 0.2,
            start_limit_burst: 3,
            start_limit_interval_sec: 10.0,
            watchdog_sec: 3.0,
            nice: 0,
        }
    }

    #[test]
    fn on_failure_restarts_crashes_with_doubling_backoff_then_hits_the_limit() {
        let mut s = RestartState::new(&cfg(RestartPolicy::OnFailure));
        let t0 = Instant::now();
        s.started(t0);
        let d1 = s.ended(Exit::Signal(9), t0, t0 + Duration::from_millis(10));
        assert_eq!(d1, Decision::RestartAfter(Duration::from_millis(200)));
        s.started(t0 + Duration::from_millis(300));
        let d2 = s.ended(Exit::Code(1), t0, t0 + Duration::from_millis(400));
        assert_eq!(d2, Decision::RestartAfter(Duration::from_millis(400)));
        s.started(t0 + Duration::from_millis(900));
        assert_eq!(
            s.ended(Exit::Code(1), t0, t0 + Duration::from_secs(1)),
            Decision::StartLimitHit
        );
    }

    #[test]
    fn on_failure_does_not_restart_a_clean_exit() {
        let mut s = RestartState::new(&cfg(RestartPolicy::OnFailure));
        let t0 = Instant::now();
        s.started(t0);
        assert_eq!(s.ended(Exit::Code(0), t0, t0), Decision::Done);
    }

    #[test]
    fn no_policy_never_restarts_and_always_restarts_clean_exits() {
        let t0 = Instant::now();
        let mut s = RestartState::new(&cfg(RestartPolicy::No));
        s.started(t0);
        assert_eq!(s.ended(Exit::Signal(9), t0, t0), Decision::Done);
        let mut s = RestartState::new(&cfg(RestartPolicy::Always));
        s.started(t0);
        assert!(matches!(
            s.ended(Exit::Code(0), t0, t0),
            Decision::RestartAfter(_)
        ));
    }

    #[test]
    fn starts_outside_the_interval_do_not_count_and_a_stable_run_resets_backoff() {
        let mut s = RestartState::new(&cfg(RestartPolicy::OnFailure));
        let t0 = Instant::now();
        for i in 0..6u64 {
            let start = t0 + Duration::from_secs(20 * i);
            s.started(start);
            let d = s.ended(Exit::Code(1), start, start + Duration::from_secs(15));
            assert_eq!(d, Decision::RestartAfter(Duration::from_millis(200)));
        }
    }
}
