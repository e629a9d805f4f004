//! The Zenoh side: the session (endpoints, TLS, user/password from the config's files,
//! multicast scouting off), one publisher per topic that goes out, the subscribers of what
//! comes in, and this site's liveliness token with its drones.
//!
//! Nothing here blocks the local fabric: messages out wait in a bounded queue for the
//! sender thread, which puts them with congestion control `Block` (frames: `Drop`), so a
//! slow or gone peer holds back only that thread and the queue before it drops, counted
//! (see [`congestion`]); messages in are handed from Zenoh's
//! own threads into a bounded queue (a full one drops, counted) for the thread that
//! publishes them on the fabric.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, Sender, TrySendError};
use ipc_types::health::Counters;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Config, Session, Wait};

use crate::settings::GatewayConfig;
use crate::topics::{self, Pattern};

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("gateway.{key}: {path}: {why}")]
    File {
        key: &'static str,
        path: String,
        why: String,
    },
    #[error("zenoh config {key}: {why}")]
    Config { key: String, why: String },
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
    #[error("zenoh {what} {key}: {why}")]
    Declare {
        what: &'static str,
        key: String,
        why: String,
    },
}

/// A message that came in: its key and bytes.
#[derive(Debug)]
pub struct Incoming {
    pub key: String,
    pub bytes: Vec<u8>,
}

/// Another site's gateway appeared (with its drones) or went.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SiteEvent {
    Joined(String, Vec<u32>),
    Left(String),
}

/// Counts kept by Zenoh's threads and the sender thread, read into health by the shell.
#[derive(Debug, Default)]
pub struct LinkStats {
    /// Puts Zenoh refused.
    pub out_failed: AtomicU64,
    /// Messages that found the queue in full.
    pub in_dropped: AtomicU64,
}

enum Out {
    /// A message for the publisher of slot `.0`.
    Slot(usize, Vec<u8>),
    /// A message for `key` (health, whose units come and go).
    Key(String, Vec<u8>),
}

/// Why a message did not go out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotSent {
    /// The queue to Zenoh is full: the remote side is slow or gone (`out_dropped`).
    QueueFull,
    /// The sender thread is gone (counted in `out_failed` by the link).
    Closed,
}

/// The Zenoh session and what this gateway declared on it.
pub struct Link {
    session: Session,
    publishers: Arc<Vec<Publisher<'static>>>,
    out: Option<Sender<Out>>,
    sender: Option<JoinHandle<()>>,
    pub stats: Arc<LinkStats>,
    /// Keeps the queue in open while the link lives (with no `in` topic there is no other).
    _in_tx: Sender<Incoming>,
    _token: LivelinessToken,
    _subscribers: Vec<Subscriber<()>>,
}

fn read(key: &'static str, path: &Path) -> Result<String, LinkError> {
    std::fs::read_to_string(path).map_err(|e| LinkError::File {
        key,
        path: path.display().to_string(),
        why: format!("cannot read: {e}"),
    })
}

/// Checks that a file the config names can be read (zenoh reads it itself).
fn readable(key: &'static str, path: &Option<std::path::PathBuf>) -> Result<String, LinkError> {
    match path {
        Some(p) => read(key, p).map(|_| p.display().to_string()),
        None => Ok(String::new()),
    }
}

fn json(s: &str) -> String {
    format!("{s:?}")
}

fn json_list(l: &[String]) -> String {
    format!(
        "[{}]",
        l.iter().map(|s| json(s)).collect::<Vec<_>>().join(",")
    )
}

/// The Zenoh config of `s`: mode, endpoints, no multicast scouting, TLS (mutual) and
/// user/password authentication from the files it names.
pub fn zenoh_config(s: &GatewayConfig) -> Result<Config, LinkError> {
    let mut c = Config::default();
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value).map_err(|e| LinkError::Config {
            key: key.to_string(),
            why: e.to_string(),
        })
    };
    set("mode", json(s.mode.as_str()))?;
    set("listen/endpoints", json_list(&s.listen))?;
    set("connect/endpoints", json_list(&s.connect))?;
    // Only the endpoints listed: no multicast to find peers on the networks around.
    set("scouting/multicast/enabled", "false".into())?;
    // A peer that is not there yet (or restarting) is retried, not fatal.
    set("connect/exit_on_failure", "false".into())?;
    if s.tls() {
        let ca = readable("tls_root_ca", &s.tls_root_ca)?;
        let cert = readable("tls_cert", &s.tls_cert)?;
        let key = readable("tls_key", &s.tls_key)?;
        set("transport/link/tls/root_ca_certificate", json(&ca))?;
        set("transport/link/tls/listen_certificate", json(&cert))?;
        set("transport/link/tls/listen_private_key", json(&key))?;
        set("transport/link/tls/connect_certificate", json(&cert))?;
        set("transport/link/tls/connect_private_key", json(&key))?;
        set("transport/link/tls/enable_mtls", "true".into())?;
        let verify = if s.tls_verify_name { "true" } else { "false" };
        set("transport/link/tls/verify_name_on_connect", verify.into())?;
    }
    if let (Some(cred), Some(_)) = (&s.credentials, &s.users) {
        let text = read("credentials", cred)?;
        let line = text.lines().map(str::trim).find(|l| !l.is_empty());
        let Some((user, password)) = line.and_then(|l| l.split_once(':')) else {
            return Err(LinkError::File {
                key: "credentials",
                path: cred.display().to_string(),
                why: "must hold one line user:password".into(),
            });
        };
        let users = readable("users", &s.users)?;
        set("transport/auth/usrpwd/user", json(user))?;
        set("transport/auth/usrpwd/password", json(password))?;
        set("transport/auth/usrpwd/dictionary_file", json(&users))?;
    }
    Ok(c)
}

/// How Zenoh treats a put to `key` that finds its transmission queue full: frames (large,
/// only the latest matters) are dropped; every other message blocks the sender thread (and
/// only it) until the link takes it, so that nothing is lost uncounted. Zenoh's `Drop`
/// loses a message silently (the put still returns `Ok`): on a loaded two-core machine its
/// few batches filled while its I/O thread waited for a core, and messages of a healthy
/// link went missing (`gateway_netns`: two of about 50 targets messages in some runs,
/// none in 7 runs after this change). A blocked sender fills the bounded queue before it,
/// and that counts (`out_dropped`); Zenoh closes a link that stays blocked (a cut one)
/// after its `wait_before_close`.
fn congestion(key: &str) -> CongestionControl {
    match topics::parse_key(key) {
        Some((_, topics::Remote::Topic(_, topics::Kind::Frame))) => CongestionControl::Drop,
        _ => CongestionControl::Block,
    }
}

impl Link {
    /// Opens the session of `s`, declares this site's token (with `own` drones) and a
    /// publisher on each key of `out_keys` (slot = index), and subscribes the `in` patterns
    /// into a queue of `in_queue`. Returns the link, what comes in, and the other sites'
    /// comings and goings (the ones alive now first).
    pub fn open(
        s: &GatewayConfig,
        own: &[u32],
        out_keys: &[String],
    ) -> Result<(Link, Receiver<Incoming>, Receiver<SiteEvent>), LinkError> {
        let session = zenoh::open(zenoh_config(s)?)
            .wait()
            .map_err(|e| LinkError::Open(e.to_string()))?;
        let declare = |what: &'static str, key: &str| {
            let key = key.to_string();
            move |e: zenoh::Error| LinkError::Declare {
                what,
                key,
                why: e.to_string(),
            }
        };
        let token_key = topics::token_key(&s.site, own);
        let token = (session.liveliness().declare_token(&token_key).wait())
            .map_err(declare("token", &token_key))?;
        let (site_tx, sites) = channel::bounded(256);
        let me = s.site.clone();
        let site_sub = (session.liveliness().declare_subscriber(topics::TOKENS))
            .history(true)
            .callback(move |sample| {
                let Some((site, drones)) = topics::parse_token(sample.key_expr().as_str()) else {
                    return;
                };
                if site == me {
                    return;
                }
                let ev = match sample.kind() {
                    SampleKind::Put => SiteEvent::Joined(site.to_string(), drones),
                    SampleKind::Delete => SiteEvent::Left(site.to_string()),
                };
                let _ = site_tx.try_send(ev);
            })
            .wait()
            .map_err(declare("liveliness subscriber", topics::TOKENS))?;
        let mut publishers = Vec::with_capacity(out_keys.len());
        for key in out_keys {
            let p = (session.declare_publisher(key.clone()))
                .congestion_control(congestion(key))
                .express(true)
                .wait()
                .map_err(declare("publisher", key))?;
            publishers.push(p);
        }
        let stats = Arc::new(LinkStats::default());
        let (in_tx, incoming) = channel::bounded(s.in_queue);
        let mut subscribers = vec![site_sub];
        for p in s.in_patterns() {
            let expr = p.key_expr();
            let (tx, st) = (in_tx.clone(), stats.clone());
            let sub = (session.declare_subscriber(expr.clone()))
                .callback(move |sample| {
                    let msg = Incoming {
                        key: sample.key_expr().as_str().to_string(),
                        bytes: sample.payload().to_bytes().into_owned(),
                    };
                    if tx.try_send(msg).is_err() {
                        st.in_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(declare("subscriber", &expr))?;
            subscribers.push(sub);
        }
        let publishers = Arc::new(publishers);
        let (out_tx, out_rx) = channel::bounded::<Out>(s.out_queue);
        let (pubs, st, sess) = (publishers.clone(), stats.clone(), session.clone());
        let sender = std::thread::Builder::new()
            .name("gateway-out".into())
            .spawn(move || {
                for m in out_rx {
                    let r = match m {
                        Out::Slot(i, bytes) => match pubs.get(i) {
                            Some(p) => p.put(bytes).wait(),
                            None => continue,
                        },
                        Out::Key(key, bytes) => (sess.put(key, bytes))
                            .congestion_control(CongestionControl::Block)
                            .wait(),
                    };
                    if r.is_err() {
                        st.out_failed.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .map_err(|e| LinkError::Open(format!("cannot start the sender thread: {e}")))?;
        let link = Link {
            session,
            publishers,
            out: Some(out_tx),
            sender: Some(sender),
            stats,
            _in_tx: in_tx,
            _token: token,
            _subscribers: subscribers,
        };
        Ok((link, incoming, sites))
    }

    /// Queues `m`; a closed queue counts in `out_failed`.
    fn queue(&self, m: Out) -> Result<(), NotSent> {
        let r = match &self.out {
            Some(out) => out.try_send(m).map_err(|e| match e {
                TrySendError::Full(_) => NotSent::QueueFull,
                TrySendError::Disconnected(_) => NotSent::Closed,
            }),
            None => Err(NotSent::Closed),
        };
        if r == Err(NotSent::Closed) {
            self.stats.out_failed.fetch_add(1, Ordering::Relaxed);
        }
        r
    }

    /// Queues `bytes` for the publisher of slot `slot`; never waits.
    pub fn send(&self, slot: usize, bytes: Vec<u8>) -> Result<(), NotSent> {
        self.queue(Out::Slot(slot, bytes))
    }

    /// Queues `bytes` for `key`; never waits.
    pub fn send_key(&self, key: String, bytes: Vec<u8>) -> Result<(), NotSent> {
        self.queue(Out::Key(key, bytes))
    }

    /// Whether some remote subscriber wants what slot `slot` publishes (frames go out only
    /// then).
    pub fn wanted(&self, slot: usize) -> bool {
        (self.publishers.get(slot))
            .and_then(|p| p.matching_status().wait().ok())
            .is_some_and(|m| m.matching())
    }

    /// Zenoh sessions this one is connected to now.
    pub fn peers(&self) -> usize {
        let info = self.session.info();
        info.peers_zid().wait().count() + info.routers_zid().wait().count()
    }

    /// Sets the link's counters in `c`: `out_failed`, `in_dropped` and the gauge `peers`.
    pub fn count(&self, c: &mut Counters) {
        let st = &self.stats;
        c.set_to("out_failed", st.out_failed.load(Ordering::Relaxed));
        c.set_to("in_dropped", st.in_dropped.load(Ordering::Relaxed));
        c.set_to("peers", self.peers() as u64);
    }

    /// Closes the link (what is queued put, the session closed) within `wait`: false when
    /// it did not, and the closing goes on in its own thread, which the process's exit ends.
    /// A cut or slow peer can hold Zenoh's close for its own 10 s, longer than a service
    /// manager waits for a stop.
    pub fn close_within(self, wait: Duration) -> bool {
        let (done, closed) = channel::bounded::<()>(1);
        let closing = std::thread::Builder::new()
            .name("gateway-close".into())
            .spawn(move || {
                drop(self);
                let _ = done.send(());
            });
        match closing {
            Ok(_) => closed.recv_timeout(wait).is_ok(),
            Err(_) => false,
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        // Ends the sender thread once it has put what is queued.
        self.out = None;
        if let Some(t) = self.sender.take() {
            let _ = t.join();
        }
    }
}

/// The other sites alive at start: the site events that come within `wait` (every token
/// already there arrives first; a site out of reach now is learnt later).
pub fn discover(events: &Receiver<SiteEvent>, wait: Duration) -> Vec<SiteEvent> {
    let deadline = Instant::now() + wait;
    let mut seen = Vec::new();
    while let Ok(ev) = events.recv_deadline(deadline) {
        seen.push(ev);
    }
    seen
}

/// Whether any `in` pattern subscribes frames (the shell then sizes a frame sender).
pub fn wants_frames(s: &GatewayConfig) -> bool {
    (s.in_patterns().iter()).any(|p| matches!(p, Pattern::Drone(_, topics::Kind::Frame)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_link_whose_peer_is_not_there_closes_within_its_bound() {
        // A peer on loopback that never answers (nothing listens on port 1): the session
        // keeps retrying it; closing must not wait on that.
        let s = GatewayConfig {
            site: "a".into(),
            connect: vec!["tcp/127.0.0.1:1".into()],
            ..GatewayConfig::default()
        };
        let keys = vec!["skyweave/a/drone/0/tracks".to_string()];
        let (link, _incoming, _events) = Link::open(&s, &[0], &keys).expect("the link opens");
        let t = Instant::now();
        assert!(
            link.close_within(Duration::from_secs(3)),
            "not closed within 3 s"
        );
        assert!(t.elapsed() < Duration::from_secs(3));
    }
}
