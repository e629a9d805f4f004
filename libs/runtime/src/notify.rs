//! The service manager's protocol (`sd_notify(3)`), spoken to systemd under a unit and to
//! `skyweave up` in development: both hand a service `NOTIFY_SOCKET` (and `WATCHDOG_USEC`
//! when a watchdog is set), so readiness and liveness come from one signal on both paths.
//!
//! - `READY=1` once every port is open and the event loop is about to wait;
//! - `WATCHDOG=1` from the event loop, at half the watchdog interval: a loop that stops
//!   turning (SIGSTOP, a stuck inference) stops the pings, and the manager kills it;
//! - `STATUS=` one line of the service's counters, with each ping (at least once a second);
//! - `STOPPING=1` when SIGTERM/SIGINT ends the loop.
//!
//! Without `NOTIFY_SOCKET` (a service started by hand or by a test) nothing is sent.

use std::time::Duration;

use ipc_types::health::Counters;
use sd_notify::NotifyState;

/// The longest STATUS= line sent (systemd shows the first line of it in `systemctl status`).
const MAX_STATUS: usize = 400;
/// How often STATUS= is sent when no watchdog asks for more.
const STATUS_EVERY: Duration = Duration::from_secs(1);

/// This process's link to its service manager.
#[derive(Debug, Clone)]
pub struct Notifier {
    socket: bool,
    watchdog: Option<Duration>,
    warned: bool,
}

impl Notifier {
    /// Reads `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID` from the environment.
    pub fn from_env() -> Self {
        Self {
            socket: std::env::var_os("NOTIFY_SOCKET").is_some(),
            watchdog: sd_notify::watchdog_enabled().filter(|d| !d.is_zero()),
            warned: false,
        }
    }

    /// Whether a manager listens.
    pub fn enabled(&self) -> bool {
        self.socket
    }

    /// The manager's watchdog interval, if it set one.
    pub fn watchdog(&self) -> Option<Duration> {
        self.watchdog.filter(|_| self.socket)
    }

    /// How often the event loop should call [`Notifier::alive`]: half the watchdog interval,
    /// at most [`STATUS_EVERY`]; `None` without a manager.
    pub fn interval(&self) -> Option<Duration> {
        if !self.socket {
            return None;
        }
        Some(
            self.watchdog
                .map_or(STATUS_EVERY, |w| (w / 2).min(STATUS_EVERY))
                .max(Duration::from_millis(10)),
        )
    }

    fn send(&mut self, states: &[NotifyState]) {
        if !self.socket {
            return;
        }
        if let Err(e) = sd_notify::notify(states) {
            // A manager that went away must not stop the service: say it once.
            if !self.warned {
                self.warned = true;
                tracing::warn!("cannot notify the service manager (NOTIFY_SOCKET): {e}");
            }
        }
    }

    /// `READY=1` with a first `STATUS=`.
    pub fn ready(&mut self, status: &str) {
        self.send(&[NotifyState::Ready, NotifyState::Status(status)]);
    }

    /// `WATCHDOG=1` (when the manager set a watchdog) and `STATUS=`.
    pub fn alive(&mut self, status: &str) {
        if self.watchdog.is_some() {
            self.send(&[NotifyState::Watchdog, NotifyState::Status(status)]);
        } else {
            self.send(&[NotifyState::Status(status)]);
        }
    }

    /// `STOPPING=1`.
    pub fn stopping(&mut self) {
        self.send(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
    }
}

/// One line of counters, `name=value` separated by spaces, cut to [`MAX_STATUS`] bytes at a
/// whole entry: what `systemctl status` shows beside `Status:`.
pub fn status_line(counters: &Counters) -> String {
    let mut line = String::new();
    for (name, value) in counters.iter() {
        let entry = format!("{name}={value}");
        let sep = usize::from(!line.is_empty());
        if line.len() + sep + entry.len() > MAX_STATUS {
            line.push_str(" ...");
            break;
        }
        if sep == 1 {
            line.push(' ');
        }
        line.push_str(&entry);
    }
    if line.is_empty() {
        line.push_str("running");
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_lists_counters_in_order_and_stays_short() {
        let mut c = Counters::default();
        assert_eq!(status_line(&c), "running");
        c.add_to("frames_in", 12);
        c.add_to("tracks_out", 3);
        assert_eq!(status_line(&c), "frames_in=12 tracks_out=3");
        let names: Vec<&'static str> = (0..100)
            .map(|i| &*Box::leak(format!("counter_number_{i}").into_boxed_str()))
            .collect();
        for n in &names {
            c.add_to(n, 123_456);
        }
        let long = status_line(&c);
        assert!(long.len() <= MAX_STATUS + 4, "{} bytes", long.len());
        assert!(long.ends_with(" ..."), "{long}");
        assert!(long.starts_with("frames_in=12 tracks_out=3 counter_number_0=123456"));
    }

    #[test]
    fn without_a_socket_nothing_is_asked_for() {
        let n = Notifier {
            socket: false,
            watchdog: Some(Duration::from_secs(3)),
            warned: false,
        };
        assert_eq!(n.interval(), None);
        assert_eq!(n.watchdog(), None);
    }

    #[test]
    fn pings_come_at_half_the_watchdog_and_at_least_every_second() {
        let n = |w: Option<u64>| Notifier {
            socket: true,
            watchdog: w.map(Duration::from_millis),
            warned: false,
        };
        assert_eq!(n(Some(3000)).interval(), Some(Duration::from_secs(1)));
        assert_eq!(n(Some(1000)).interval(), Some(Duration::from_millis(500)));
        assert_eq!(n(None).interval(), Some(Duration::from_secs(1)));
    }
}
