//! The gateway's iceoryx2 side (part of the process shell): the receivers of what goes out
//! and what the event loop does with them, and the thread that publishes what comes in.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver as Chan, Sender as Stop, select};
use gateway::frames::{FrameOut, decode_jpeg};
use gateway::fresh::Freshness;
use gateway::link::{Incoming, Link, NotSent, SiteEvent};
use gateway::sites::{Sites, Skip};
use gateway::topics::{self, Kind, Pattern, Remote};
use gateway::{GatewayConfig, wire};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use ipc_types::clock::{monotonic_minus_realtime_ns, shift_time};
use ipc_types::health::{Counters, SeqGaps};
use ipc_types::ports::{Fabric, FrameReceiver, FrameSender, PortError, Receiver, Sender};
use ipc_types::wire::Wire;
use ipc_types::{
    DeploymentConfig, DronePose, Health, Message, TargetSelection, TopicId, Traced, monotonic_ns,
    topic,
};
use runtime::{Error, ServiceRuntime};

/// A receiver of something that goes out.
trait OutPort {
    fn listener(&self) -> &Listener<ipc::Service>;
    /// Sends every queued message (frames: the newest, when wanted and due).
    fn drain(&self, slot: usize, link: &Link, c: &mut Counters, f: &mut FrameOut);
}

struct MsgOut<T: Message>(Receiver<T>, Kind);

/// The receiver of drone `d`'s (or the global) topic of `kind`.
fn out_port(rt: &ServiceRuntime, kind: Kind, d: u32) -> Result<Option<Box<dyn OutPort>>, Error> {
    fn msg<T: Message + Wire>(r: Receiver<T>, k: Kind) -> Option<Box<dyn OutPort>> {
        Some(Box::new(MsgOut(r, k)))
    }
    Ok(match kind {
        Kind::Detections => msg(rt.receiver(topic::detections(d))?, kind),
        Kind::Embeddings => msg(rt.receiver(topic::embeddings(d))?, kind),
        Kind::Tracks => msg(rt.receiver(topic::tracks(d))?, kind),
        Kind::TrackEmbeddings => msg(rt.receiver(topic::track_embeddings(d))?, kind),
        Kind::Targets => msg(rt.receiver(topic::targets(d))?, kind),
        Kind::Command => msg(rt.receiver(topic::command(d))?, kind),
        Kind::Select => msg(rt.receiver(topic::select(d))?, kind),
        Kind::Pose => msg(rt.receiver(topic::pose(d))?, kind),
        Kind::Global => msg(rt.receiver(topic::global_tracks())?, kind),
        Kind::Frame => Some(Box::new(FramesOut(rt.frame_receiver(topic::frame(d))?))),
        Kind::Health => None,
    })
}

/// Counts a message that went out (or why not).
fn sent(r: Result<(), NotSent>, kind: Kind, bytes: usize, c: &mut Counters) {
    let [msgs, b, _, _] = kind.counters();
    match r {
        Ok(()) => {
            c.add_to("out_msgs", 1);
            c.add_to("out_bytes", bytes as u64);
            c.add_to(msgs, 1);
            c.add_to(b, bytes as u64);
        }
        Err(NotSent::QueueFull) => c.add_to("out_dropped", 1),
        Err(NotSent::Closed) => {}
    }
}

impl<T: Message + Wire> OutPort for MsgOut<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, slot: usize, link: &Link, c: &mut Counters, _: &mut FrameOut) {
        loop {
            let s = match self.0.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => break c.problem("receive_failed", e),
            };
            let mut bytes = Vec::new();
            if let Err(e) = wire::encode(self.1, s.payload(), monotonic_ns(), &mut bytes) {
                c.problem("encode_failed", e);
                continue;
            }
            let n = bytes.len();
            sent(link.send(slot, bytes), self.1, n, c);
        }
    }
}

struct FramesOut(FrameReceiver);

impl OutPort for FramesOut {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, slot: usize, link: &Link, c: &mut Counters, f: &mut FrameOut) {
        let latest = match self.0.latest() {
            Ok(l) => l,
            Err(e) => return c.problem("receive_failed", e),
        };
        let Some(s) = latest.frame else { return };
        // Only on request (a remote subscriber), paced, downscaled, JPEG.
        if !link.wanted(slot) || !f.due(self.0.drone(), monotonic_ns()) {
            return;
        }
        let mut bytes = Vec::new();
        if let Err(e) = f.encode(s.user_header(), s.payload(), monotonic_ns(), &mut bytes) {
            return c.problem("frame_failed", e);
        }
        c.add_to("frames_out", 1);
        let n = bytes.len();
        sent(link.send(slot, bytes), Kind::Frame, n, c);
    }
}

/// What goes out: a receiver per topic (slot = its publisher's), and the health of the
/// local units, found and read at each tick.
pub struct Outbound {
    ports: Vec<Box<dyn OutPort>>,
    keys: Vec<String>,
    health: Vec<Pattern>,
    site: String,
}

impl Outbound {
    pub fn open(
        rt: &ServiceRuntime,
        cfg: &DeploymentConfig,
        s: &GatewayConfig,
    ) -> Result<Self, Error> {
        let drones: Vec<u32> = cfg.drones.iter().map(|d| d.id).collect();
        let (mut ports, mut keys) = (Vec::new(), Vec::new());
        for p in s.out_patterns() {
            for id in p.topics(&drones) {
                let Some(kind) = Kind::of(id) else { continue };
                if let Some(port) = out_port(rt, kind, id.drone().unwrap_or(0))? {
                    ports.push(port);
                    keys.push(topics::key_of(&s.site, id));
                }
            }
        }
        let health = (s.out_patterns().into_iter())
            .filter(|p| matches!(p, Pattern::Health(_)))
            .collect();
        Ok(Self {
            ports,
            keys,
            health,
            site: s.site.clone(),
        })
    }

    pub fn keys(&self) -> &[String] {
        &self.keys
    }

    /// The listeners, by slot, for the event loop.
    pub fn inputs(&self) -> Vec<(usize, &Listener<ipc::Service>)> {
        self.ports
            .iter()
            .map(|p| p.listener())
            .enumerate()
            .collect()
    }

    pub fn drain(&self, slot: usize, link: &Link, c: &mut Counters, f: &mut FrameOut) {
        self.ports[slot].drain(slot, link, c, f);
    }
}

/// The health of local units that goes out: found every few seconds, read at each tick.
#[derive(Default)]
pub struct HealthOut {
    receivers: HashMap<String, Receiver<Health>>,
    looked: Option<Instant>,
}

impl HealthOut {
    pub fn tick(&mut self, out: &Outbound, link: &Link, rt: &mut ServiceRuntime) {
        if out.health.is_empty() {
            return;
        }
        if self
            .looked
            .is_none_or(|t| t.elapsed() > Duration::from_secs(2))
        {
            self.looked = Some(Instant::now());
            for unit in ipc_types::ports::health_units().unwrap_or_default() {
                if !self.receivers.contains_key(&unit)
                    && out.health.iter().any(|p| p.takes_health(&unit))
                {
                    match rt.fabric().health_receiver(&unit) {
                        Ok(r) => drop(self.receivers.insert(unit, r)),
                        Err(e) => rt.counters.problem("receive_failed", e),
                    }
                }
            }
        }
        for (unit, rx) in &self.receivers {
            let mut newest = None;
            while let Ok(Some(s)) = rx.receive() {
                newest = Some(s);
            }
            let Some(h) = newest else { continue };
            let mut bytes = Vec::new();
            if let Err(e) = wire::encode(Kind::Health, h.payload(), monotonic_ns(), &mut bytes) {
                rt.counters.problem("encode_failed", e);
                continue;
            }
            let n = bytes.len();
            sent(
                link.send_key(topics::health_key(&out.site, unit), bytes),
                Kind::Health,
                n,
                &mut rt.counters,
            );
        }
    }
}

/// A sender of something that comes in.
trait InPort {
    /// Decodes `bytes` into a loaned message, moves its times by `shift_ns` onto this host's
    /// clock ([`wire::clock_shift_ns`]) and sends it; the message's sequence number.
    fn publish(&self, bytes: &[u8], shift_ns: i64) -> Result<Option<u64>, String>;
}

struct MsgIn<T: Message>(Sender<T>, Kind);

impl<T: Message + Wire + Traced> InPort for MsgIn<T> {
    fn publish(&self, bytes: &[u8], shift_ns: i64) -> Result<Option<u64>, String> {
        let mut out = self.0.loan().map_err(|e| format!("send_failed: {e}"))?;
        let msg = out.payload_mut();
        wire::decode(bytes, self.1, msg).map_err(|e| format!("{}: {e}", e.kind()))?;
        if shift_ns != 0 {
            msg.shift_clock(shift_ns);
        }
        let seq = msg.seq();
        self.0.send(out).map_err(|e| format!("send_failed: {e}"))?;
        Ok(Some(seq))
    }
}

/// A message without a trace whose times are moved onto this host's clock.
trait Times {
    fn shift_times(&mut self, by_ns: i64);
}

impl Times for TargetSelection {
    fn shift_times(&mut self, by_ns: i64) {
        shift_time(&mut self.time_ns, by_ns);
    }
}

impl Times for DronePose {
    fn shift_times(&mut self, by_ns: i64) {
        for t in [
            &mut self.time_ns,
            &mut self.position_ns,
            &mut self.attitude_ns,
            &mut self.global_ns,
        ] {
            shift_time(t, by_ns);
        }
    }
}

/// Plain messages (selections, poses) have no sequence number.
struct PlainIn<T: Message>(Sender<T>, Kind);

impl<T: Message + Wire + Times> InPort for PlainIn<T> {
    fn publish(&self, bytes: &[u8], shift_ns: i64) -> Result<Option<u64>, String> {
        let mut out = self.0.loan().map_err(|e| format!("send_failed: {e}"))?;
        wire::decode(bytes, self.1, out.payload_mut()).map_err(|e| format!("{}: {e}", e.kind()))?;
        if shift_ns != 0 {
            out.payload_mut().shift_times(shift_ns);
        }
        self.0.send(out).map_err(|e| format!("send_failed: {e}"))?;
        Ok(None)
    }
}

struct FramesIn(FrameSender);

impl InPort for FramesIn {
    fn publish(&self, bytes: &[u8], shift_ns: i64) -> Result<Option<u64>, String> {
        let (mut h, jpeg) = wire::decode_frame(bytes).map_err(|e| format!("{}: {e}", e.kind()))?;
        if shift_ns != 0 {
            h.shift_clock(shift_ns);
        }
        let (w, ht, rgb) = decode_jpeg(jpeg).map_err(|e| format!("bad_message: {e}"))?;
        self.0
            .publish(rgb.len(), |hdr, px| {
                px.copy_from_slice(&rgb);
                hdr.set_rgb8(h.origin, w, ht);
                hdr.trace = h.trace;
            })
            .map_err(|e| format!("send_failed: {e}"))?;
        // Paced at the sender (`frame_rate_hz`): skipped numbers are not losses.
        Ok(None)
    }
}

/// The sender of a topic that comes in.
fn in_port(
    f: &Fabric,
    id: TopicId,
    kind: Kind,
    max_frame: usize,
) -> Result<Box<dyn InPort>, String> {
    fn traced<T: Message + Wire + Traced>(
        r: Result<Sender<T>, PortError>,
        k: Kind,
    ) -> Result<Box<dyn InPort>, String> {
        r.map(|tx| Box::new(MsgIn(tx, k)) as Box<dyn InPort>)
            .map_err(|e| e.to_string())
    }
    fn plain<T: Message + Wire + Times>(
        r: Result<Sender<T>, PortError>,
        k: Kind,
    ) -> Result<Box<dyn InPort>, String> {
        r.map(|tx| Box::new(PlainIn(tx, k)) as Box<dyn InPort>)
            .map_err(|e| e.to_string())
    }
    let d = id.drone().unwrap_or(0);
    match kind {
        Kind::Detections => traced(f.sender(topic::detections(d)), kind),
        Kind::Embeddings => traced(f.sender(topic::embeddings(d)), kind),
        Kind::Tracks => traced(f.sender(topic::tracks(d)), kind),
        Kind::TrackEmbeddings => traced(f.sender(topic::track_embeddings(d)), kind),
        Kind::Targets => traced(f.sender(topic::targets(d)), kind),
        Kind::Command => traced(f.sender(topic::command(d)), kind),
        Kind::Select => plain(f.sender(topic::select(d)), kind),
        Kind::Pose => plain(f.sender(topic::pose(d)), kind),
        Kind::Global => traced(f.sender(topic::global_tracks()), kind),
        Kind::Frame => (f.frame_sender(topic::frame(d), max_frame))
            .map(|tx| Box::new(FramesIn(tx)) as Box<dyn InPort>)
            .map_err(|e| e.to_string()),
        Kind::Health => Err("health has its own senders".into()),
    }
}

/// The in-thread's state: its own node on the fabric, a sender per topic and remote unit
/// (opened on the first message), the sequence numbers seen per key, the sites.
struct InState {
    fabric: Fabric,
    ports: HashMap<TopicId, Box<dyn InPort>>,
    health: HashMap<String, Sender<Health>>,
    gaps: HashMap<String, SeqGaps>,
    sites: Sites,
    fresh: Freshness,
    /// Per site, the clock shift last logged.
    clocks: HashMap<String, i64>,
    max_frame: usize,
}

/// Most remote units whose health is republished.
const MAX_REMOTE_UNITS: usize = 64;

impl InState {
    fn take(&mut self, m: Incoming, c: &mut Counters) {
        c.add_to("in_msgs", 1);
        c.add_to("in_bytes", m.bytes.len() as u64);
        let Some((site, remote)) = topics::parse_key(&m.key) else {
            return c.problem(
                "bad_key",
                format!("{}: not a key this gateway takes", m.key),
            );
        };
        let (kind, drone) = match &remote {
            Remote::Topic(id, kind) => (*kind, id.drone()),
            Remote::Health(_) => (Kind::Health, None),
        };
        match self.sites.accept(site, drone, kind == Kind::Select) {
            Ok(()) => {}
            // This site's own message (a topic both in `out` and `in`): expected, not a problem.
            Err(Skip::Own) => return c.add_to(Skip::Own.kind(), 1),
            Err(skip) => return c.problem(skip.kind(), format!("{}: from site {site}", m.key)),
        }
        // Held back (a cut link) and arriving late: dropped, a gap for the receivers.
        if let Some(sent) = wire::sent_ns(&m.bytes)
            && !self.fresh.fresh(site, sent, monotonic_ns())
        {
            return c.add_to("in_stale", 1);
        }
        let shift = wire::clock_shift_ns(&m.bytes, monotonic_minus_realtime_ns()).unwrap_or(0);
        self.note_clock(site, shift);
        let [_, _, msgs, bytes] = kind.counters();
        let r = match remote {
            Remote::Topic(id, kind) => self.topic(id, kind, &m.bytes, shift),
            Remote::Health(unit) => {
                self.remote_health(&topics::remote_unit(&unit, site), &m.bytes, shift)
            }
        };
        match r {
            Ok(seq) => {
                c.add_to(msgs, 1);
                c.add_to(bytes, m.bytes.len() as u64);
                if let Some(seq) = seq {
                    let missed = self.gaps.entry(m.key).or_default().observe(seq);
                    c.add_to("in_gaps", missed);
                }
            }
            Err(e) => {
                let kind = [
                    "bad_magic",
                    "bad_version",
                    "bad_kind",
                    "bad_message",
                    "send_failed",
                ]
                .into_iter()
                .find(|k| e.starts_with(k))
                .unwrap_or("port_failed");
                c.problem(kind, format!("{}: {e}", m.key));
            }
        }
    }

    /// Logs a site's clock shift when it is first seen and when it moves by a second or more
    /// (the other host rebooted, or a wall clock was stepped).
    fn note_clock(&mut self, site: &str, shift: i64) {
        let seen = self.clocks.get(site).copied();
        if seen.is_none_or(|s| (s - shift).abs() >= 1_000_000_000) {
            tracing::info!(
                site,
                shift_ms = shift / 1_000_000,
                "its monotonic clock, onto ours: capture times and trace stamps moved by this"
            );
            self.clocks.insert(site.to_string(), shift);
        }
    }

    fn topic(
        &mut self,
        id: TopicId,
        kind: Kind,
        bytes: &[u8],
        shift: i64,
    ) -> Result<Option<u64>, String> {
        if !self.ports.contains_key(&id) {
            let port = in_port(&self.fabric, id, kind, self.max_frame)?;
            self.ports.insert(id, port);
        }
        match self.ports.get(&id) {
            Some(p) => p.publish(bytes, shift),
            None => Ok(None),
        }
    }

    fn remote_health(
        &mut self,
        unit: &str,
        bytes: &[u8],
        shift: i64,
    ) -> Result<Option<u64>, String> {
        if !self.health.contains_key(unit) {
            if self.health.len() >= MAX_REMOTE_UNITS {
                return Err(format!(
                    "port_failed: more than {MAX_REMOTE_UNITS} remote units"
                ));
            }
            let tx = self.fabric.health_sender(unit).map_err(|e| e.to_string())?;
            self.health.insert(unit.to_string(), tx);
        }
        let Some(tx) = self.health.get(unit) else {
            return Ok(None);
        };
        let mut out = tx.loan().map_err(|e| format!("send_failed: {e}"))?;
        let h = out.payload_mut();
        wire::decode(bytes, Kind::Health, h).map_err(|e| format!("{}: {e}", e.kind()))?;
        h.service = ipc_types::FixedStr::new(unit);
        // Its times on this host's clock (a status shows the heartbeat's age).
        shift_time(&mut h.started_ns, shift);
        shift_time(&mut h.now_ns, shift);
        tx.send(out).map_err(|e| format!("send_failed: {e}"))?;
        Ok(None)
    }

    fn site(&mut self, ev: SiteEvent, c: &mut Counters) {
        match ev {
            SiteEvent::Joined(site, drones) => {
                tracing::info!(site, ?drones, "site joined");
                if let Err(e) = self.sites.joined(&site, &drones) {
                    tracing::error!("{e}");
                    c.add_to("site_clash", 1);
                }
            }
            SiteEvent::Left(site) => {
                tracing::info!(site, "site left");
                self.sites.left(&site);
            }
        }
        c.set_to("sites", self.sites.count() as u64);
    }
}

/// The thread that publishes what comes in on the fabric (its own iceoryx2 node, so the
/// event loop never waits for it); its counters are merged into health at each tick.
pub struct Inbound {
    thread: Option<JoinHandle<()>>,
    tally: Arc<Mutex<Counters>>,
    /// Dropped to end the thread, whether or not Zenoh has let go of its callbacks yet.
    stop: Option<Stop<()>>,
}

impl Inbound {
    pub fn spawn(
        cfg: &DeploymentConfig,
        s: &GatewayConfig,
        unit: &str,
        sites: Sites,
        incoming: Chan<Incoming>,
        events: Chan<SiteEvent>,
    ) -> Result<Self, Error> {
        let tally = Arc::new(Mutex::new(Counters::default()));
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let (fabric_cfg, name, max_frame) = (
            cfg.fabric.clone(),
            format!("{unit}-in"),
            cfg.max_frame_bytes(),
        );
        let t = tally.clone();
        let fresh = Freshness::new(s.in_max_delay_ms);
        let (stop, stopped) = channel::bounded::<()>(0);
        let thread = std::thread::Builder::new()
            .name("gateway-in".into())
            .spawn(move || {
                let fabric = match Fabric::new(&name, &fabric_cfg) {
                    Ok(f) => f,
                    Err(e) => return drop(ready_tx.send(Err(e.to_string()))),
                };
                let _ = ready_tx.send(Ok(()));
                let mut st = InState {
                    fabric,
                    ports: HashMap::new(),
                    health: HashMap::new(),
                    gaps: HashMap::new(),
                    sites,
                    fresh,
                    clocks: HashMap::new(),
                    max_frame,
                };
                loop {
                    select! {
                        recv(incoming) -> m => match m {
                            Ok(m) => st.take(m, &mut t.lock().unwrap_or_else(|p| p.into_inner())),
                            Err(_) => break,
                        },
                        recv(events) -> e => match e {
                            Ok(e) => st.site(e, &mut t.lock().unwrap_or_else(|p| p.into_inner())),
                            Err(_) => break,
                        },
                        recv(stopped) -> _ => break,
                    }
                }
            });
        let thread = thread
            .map_err(|e| Error::cannot_start(format!("{unit}: cannot start the in-thread: {e}")))?;
        match ready.recv() {
            Ok(Ok(())) => Ok(Self {
                thread: Some(thread),
                tally,
                stop: Some(stop),
            }),
            Ok(Err(e)) => Err(Error::cannot_start(format!("{unit}: {e}"))),
            Err(e) => Err(Error::cannot_start(format!(
                "{unit}: the in-thread ended: {e}"
            ))),
        }
    }

    /// Copies the in-thread's counters into `c`.
    pub fn tally_into(&self, c: &mut Counters) {
        let t = self.tally.lock().unwrap_or_else(|p| p.into_inner());
        for (name, v) in t.iter() {
            c.set_to(name, v);
        }
    }

    /// Ends the thread and waits for it (its fabric node closed): at once, without waiting
    /// for the link to close.
    pub fn join(mut self) {
        self.stop = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_poses_and_a_selections_times_move_and_unset_ones_stay() {
        let mut p = DronePose {
            time_ns: 5,
            position_ns: 4,
            global_ns: 0,
            ..Default::default()
        };
        p.shift_times(1_000);
        assert_eq!(
            (p.time_ns, p.position_ns, p.attitude_ns, p.global_ns),
            (1_005, 1_004, 0, 0)
        );
        let mut s = TargetSelection {
            time_ns: 2_000,
            ..Default::default()
        };
        s.shift_times(-1_500);
        assert_eq!(s.time_ns, 500);
        s.shift_times(-10_000);
        assert_eq!(s.time_ns, 1, "never moved to 0 (unset) or below");
    }
}
