//! The bridge's UDP side and its state, free of IPC: guidance commands in, MAVLink bytes out
//! to the autopilot; the autopilot's datagrams in, the drone's pose and the health counters
//! (by name) out. `main.rs` only receives commands, publishes poses and runs the loop.
//!
//! - Each `drone/{D}/command` goes out at once as one `SET_POSITION_TARGET_LOCAL_NED`
//!   (velocity and yaw rate, see [`crate::setpoint`]) to `--udp` ([`Bridge::command`]). The
//!   bridge adds no set-points of its own: when guidance goes quiet the stream stops, and
//!   the autopilot's own offboard/guided timeout takes over (PX4 leaves offboard after
//!   0.5 s).
//! - A `HEARTBEAT` (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) every second.
//! - `LOCAL_POSITION_NED`, `ATTITUDE` and `GLOBAL_POSITION_INT` from the autopilot's system
//!   (`--target-system`) update `drone/{D}/pose` (ENU), published after each batch of
//!   datagrams that changed it ([`Bridge::tick`]); other systems' pose messages are
//!   counted, not used.
//!
//! One UDP socket, bound to `--bind`, sends and receives, so an autopilot that answers to
//! where its traffic comes from finds the bridge. A reader thread blocks on the socket and
//! hands datagrams over a bounded channel; the service takes them every [`DRAIN_EVERY`]
//! ([`Bridge::tick`] on a WaitSet tick, as the socket cannot wake the WaitSet), which also
//! sends the heartbeat when it is due. A datagram that is not MAVLink is counted
//! (`malformed_datagrams`) and skipped.

use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use ipc_types::config::MavlinkConfig;
use ipc_types::health::Counters;
use ipc_types::{DronePose, GuidanceCommand, Stage, monotonic_ns, topic};
use mavlink::dialects::common::MavMessage;

use crate::{Applied, Link, PoseAssembler, decode_datagram, encode, heartbeat, setpoint};

/// How often the service takes the reader's datagrams (and checks the heartbeat).
pub const DRAIN_EVERY: Duration = Duration::from_millis(10);
/// Datagrams the reader may queue before the service takes them.
const QUEUE: usize = 256;
const HEARTBEAT_EVERY_NS: u64 = 1_000_000_000;

/// The bridge's counters, registered when it opens so every heartbeat carries them.
pub const COUNTERS: [&str; 13] = [
    "commands_in",
    "setpoints_sent",
    "setpoint_send_us",
    "heartbeats_sent",
    "datagrams_in",
    "mavlink_in",
    "other_dialect",
    "foreign_system",
    "autopilot_heartbeats",
    "poses_out",
    "datagrams_dropped",
    "udp_recv_errors",
    "malformed_datagrams",
];

/// The link's flags; each overrides its key of the drone's `[drone.mavlink]`.
#[derive(Debug, Clone, clap::Args)]
pub struct LinkArgs {
    /// Autopilot endpoint to send to, HOST:PORT (default: `[drone.mavlink] udp`).
    #[arg(long, value_name = "HOST:PORT")]
    pub udp: Option<String>,
    /// Local address to receive on (default: `[drone.mavlink] bind`, else 0.0.0.0:14550).
    #[arg(long, value_name = "ADDR:PORT")]
    pub bind: Option<String>,
    /// MAVLink system id of the autopilot (default: `[drone.mavlink]`, else 1).
    #[arg(long)]
    pub target_system: Option<u8>,
    /// MAVLink component id of the autopilot (default: `[drone.mavlink]`, else 1).
    #[arg(long)]
    pub target_component: Option<u8>,
    /// Our own system id (255: the ground station's).
    #[arg(long, default_value_t = crate::DEFAULT_SYSTEM_ID)]
    pub system_id: u8,
    /// Our own component id (190: MAV_COMP_ID_MISSIONPLANNER).
    #[arg(long, default_value_t = crate::DEFAULT_COMPONENT_ID)]
    pub component_id: u8,
}

/// The link as flags and config give it.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkSettings {
    /// Autopilot endpoint, `HOST:PORT`.
    pub udp: String,
    /// Local address of the socket.
    pub bind: String,
    pub link: Link,
    /// Where the autopilot's local NED origin lies in the world, ENU m.
    pub local_origin: [f64; 3],
}

/// Why the bridge cannot start (exit 2): each names the flag and the config key.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(
        "{}: drone {drone} has no autopilot endpoint; give --udp HOST:PORT or set \
         `mavlink = {{ udp = \"HOST:PORT\" }}` in its [[drone]]",
        config.display()
    )]
    NoEndpoint { config: PathBuf, drone: u32 },
    #[error("autopilot endpoint {udp:?} (--udp or [drone.mavlink] udp): {reason}")]
    Endpoint { udp: String, reason: String },
    #[error(
        "cannot bind {bind:?} (--bind or [drone.mavlink] bind): {source}; another bridge may \
         hold the port: give each drone its own"
    )]
    Bind {
        bind: String,
        source: std::io::Error,
    },
    #[error("cannot share the UDP socket: {0}")]
    Share(std::io::Error),
    #[error("cannot start the UDP reader thread: {0}")]
    Reader(std::io::Error),
}

impl LinkArgs {
    /// The link of drone `drone`: each flag, else its key of `cfg` (the drone's
    /// `[drone.mavlink]` in the file `config`), else the default. No endpoint is an error.
    pub fn settings(
        &self,
        drone: u32,
        cfg: Option<&MavlinkConfig>,
        config: &Path,
    ) -> Result<LinkSettings, StartError> {
        let udp = self.udp.clone().or_else(|| cfg.map(|m| m.udp.clone()));
        let Some(udp) = udp else {
            return Err(StartError::NoEndpoint {
                config: config.to_path_buf(),
                drone,
            });
        };
        let bind = self.bind.clone().or_else(|| cfg.map(|m| m.bind.clone()));
        Ok(LinkSettings {
            udp,
            bind: bind.unwrap_or_else(MavlinkConfig::default_bind),
            link: Link {
                system_id: self.system_id,
                component_id: self.component_id,
                target_system: self
                    .target_system
                    .or(cfg.map(|m| m.target_system))
                    .unwrap_or(1),
                target_component: self
                    .target_component
                    .or(cfg.map(|m| m.target_component))
                    .unwrap_or(1),
            },
            local_origin: cfg.map_or([0.0; 3], |m| m.local_origin),
        })
    }
}

/// One datagram as the reader received it.
struct Received {
    recv_ns: u64,
    from: SocketAddr,
    bytes: Vec<u8>,
}

/// What the reader thread counts (it has no access to the service's counters).
#[derive(Default)]
struct ReaderCounts {
    dropped: AtomicU64,
    errors: AtomicU64,
}

/// The bridge of one drone: its socket, the reader thread's queue, the MAVLink sequence
/// number, the heartbeat clock and the pose assembled so far.
pub struct Bridge {
    drone: u32,
    link: Link,
    socket: UdpSocket,
    endpoint: SocketAddr,
    sequence: u8,
    started_ns: u64,
    last_heartbeat_ns: Option<u64>,
    assembler: PoseAssembler,
    autopilot_seen: bool,
    datagrams: Receiver<Received>,
    reader: Arc<ReaderCounts>,
}

impl Bridge {
    /// Resolves the endpoint, binds the socket, starts the reader thread and registers
    /// [`COUNTERS`].
    pub fn open(drone: u32, s: &LinkSettings, counters: &mut Counters) -> Result<Self, StartError> {
        let endpoint = resolve(&s.udp).map_err(|reason| StartError::Endpoint {
            udp: s.udp.clone(),
            reason,
        })?;
        let socket = UdpSocket::bind(&s.bind).map_err(|source| StartError::Bind {
            bind: s.bind.clone(),
            source,
        })?;
        let reader_socket = socket.try_clone().map_err(StartError::Share)?;
        let (tx, datagrams) = bounded::<Received>(QUEUE);
        let reader = Arc::new(ReaderCounts::default());
        let counts = Arc::clone(&reader);
        std::thread::Builder::new()
            .name("mavlink-udp".into())
            .spawn(move || read_socket(reader_socket, tx, &counts))
            .map_err(StartError::Reader)?;
        for c in COUNTERS {
            counters.register(c);
        }
        let l = s.link;
        tracing::info!(
            drone,
            endpoint = %endpoint,
            local = %socket.local_addr().map_or_else(|_| s.bind.clone(), |a| a.to_string()),
            system = l.system_id,
            component = l.component_id,
            target_system = l.target_system,
            target_component = l.target_component,
            "bridging {} and {} to MAVLink",
            topic::command(drone),
            topic::pose(drone)
        );
        Ok(Self {
            drone,
            link: s.link,
            socket,
            endpoint,
            sequence: 0,
            started_ns: monotonic_ns(),
            last_heartbeat_ns: None,
            assembler: PoseAssembler::new(drone, s.link.target_system, s.local_origin),
            autopilot_seen: false,
            datagrams,
            reader,
        })
    }

    /// Where the bridge sends to.
    pub fn endpoint(&self) -> SocketAddr {
        self.endpoint
    }

    /// Where the bridge receives on (its socket's address).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Sends one command at once as a set-point (counted `commands_in`, `setpoints_sent`;
    /// `setpoint_send_us` is the time from its `guidance.send` stamp to the send);
    /// a refused one is counted under its kind.
    pub fn command(&mut self, cmd: &GuidanceCommand, now_ns: u64, counters: &mut Counters) {
        counters.add_to("commands_in", 1);
        let boot_ms = (now_ns.saturating_sub(self.started_ns) / 1_000_000) as u32;
        match setpoint(cmd, self.drone, &self.link, boot_ms) {
            Ok(sp) => {
                if self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp), counters) {
                    counters.add_to("setpoints_sent", 1);
                    // guidance.send -> the datagram handed to the socket.
                    if let Some(sent) = cmd.trace.get(Stage::GuidanceSend) {
                        let us = monotonic_ns().saturating_sub(sent) / 1000;
                        counters.set_to("setpoint_send_us", us);
                    }
                }
            }
            Err(e) => counters.problem(e.kind(), e),
        }
    }

    /// The periodic work: the heartbeat when one is due, then every queued datagram. Returns
    /// the pose when they changed it (to publish), and updates the reader's gauges.
    pub fn tick(&mut self, now_ns: u64, counters: &mut Counters) -> Option<DronePose> {
        self.heartbeat_if_due(now_ns, counters);
        let mut changed = false;
        while let Ok(d) = self.datagrams.try_recv() {
            changed |= self.take(&d, counters);
        }
        let (dropped, errors) = (&self.reader.dropped, &self.reader.errors);
        counters.set_to("datagrams_dropped", dropped.load(Ordering::Relaxed));
        counters.set_to("udp_recv_errors", errors.load(Ordering::Relaxed));
        changed.then(|| *self.assembler.pose())
    }

    fn send(&mut self, msg: &MavMessage, counters: &mut Counters) -> bool {
        let bytes = encode(&self.link, self.sequence, msg);
        self.sequence = self.sequence.wrapping_add(1);
        match self.socket.send_to(&bytes, self.endpoint) {
            Ok(_) => true,
            Err(e) => {
                let to = self.endpoint;
                counters.problem("udp_send_failed", format_args!("sending to {to}: {e}"));
                false
            }
        }
    }

    fn heartbeat_if_due(&mut self, now_ns: u64, counters: &mut Counters) {
        let last = self.last_heartbeat_ns;
        if last.is_some_and(|t| now_ns.saturating_sub(t) < HEARTBEAT_EVERY_NS) {
            return;
        }
        self.last_heartbeat_ns = Some(now_ns);
        if self.send(&MavMessage::HEARTBEAT(heartbeat()), counters) {
            counters.add_to("heartbeats_sent", 1);
        }
    }

    /// One datagram; true when it changed the pose.
    fn take(&mut self, d: &Received, counters: &mut Counters) -> bool {
        counters.add_to("datagrams_in", 1);
        let datagram = match decode_datagram(&d.bytes) {
            Ok(x) => x,
            Err(e) => {
                let from = d.from;
                counters.problem("malformed_datagrams", format_args!("from {from}: {e}"));
                return false;
            }
        };
        counters.add_to("other_dialect", datagram.other_dialect as u64);
        let mut changed = false;
        for (header, msg) in &datagram.messages {
            counters.add_to("mavlink_in", 1);
            if let MavMessage::HEARTBEAT(h) = msg
                && header.system_id == self.link.target_system as u32
            {
                counters.add_to("autopilot_heartbeats", 1);
                if !self.autopilot_seen {
                    self.autopilot_seen = true;
                    tracing::info!(
                        system = header.system_id,
                        component = header.component_id,
                        from = %d.from,
                        "autopilot heartbeat: {:?} {:?}",
                        h.mavtype,
                        h.autopilot
                    );
                }
            }
            match self.assembler.apply(header, msg, d.recv_ns) {
                Applied::Pose => changed = true,
                Applied::ForeignSystem => counters.add_to("foreign_system", 1),
                Applied::Ignored => {}
                Applied::NotFinite => counters.problem(
                    "pose_not_finite",
                    format_args!(
                        "{} from {} with non-finite numbers",
                        mavlink::Message::message_name(msg),
                        d.from
                    ),
                ),
            }
        }
        changed
    }
}

fn resolve(addr: &str) -> Result<SocketAddr, String> {
    addr.to_socket_addrs()
        .map_err(|e| e.to_string())?
        .next()
        .ok_or_else(|| "resolves to no address".into())
}

/// The reader thread: blocks on the socket and queues each datagram with its receive time.
/// A full queue drops the datagram (counted); it ends when the bridge is gone.
fn read_socket(socket: UdpSocket, tx: Sender<Received>, counts: &ReaderCounts) {
    let mut buf = vec![0u8; 65_536];
    loop {
        match socket.recv_from(&mut buf) {
            Ok((n, from)) => {
                let r = Received {
                    recv_ns: monotonic_ns(),
                    from,
                    bytes: buf[..n].to_vec(),
                };
                match tx.try_send(r) {
                    Ok(()) => {}
                    Err(TrySendError::Full(_)) => {
                        counts.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TrySendError::Disconnected(_)) => return,
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => {
                // E.g. ECONNREFUSED from an ICMP port-unreachable while the autopilot is
                // down: counted; a short pause keeps a persistent error from spinning.
                if counts.errors.fetch_add(1, Ordering::Relaxed) == 0 {
                    tracing::warn!("UDP receive failed: {e} (further errors are counted)");
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{GuidanceMode, Origin, pose_valid};
    use mavlink::MavHeader;
    use mavlink::dialects::common::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};
    use std::time::Instant;

    fn args() -> LinkArgs {
        LinkArgs {
            udp: None,
            bind: None,
            target_system: None,
            target_component: None,
            system_id: crate::DEFAULT_SYSTEM_ID,
            component_id: crate::DEFAULT_COMPONENT_ID,
        }
    }

    /// A stand-in autopilot: a socket on the loopback, and the bridge's settings for it.
    fn autopilot() -> (UdpSocket, LinkSettings) {
        let peer = UdpSocket::bind("127.0.0.1:0").unwrap();
        peer.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let a = LinkArgs {
            udp: Some(peer.local_addr().unwrap().to_string()),
            bind: Some("127.0.0.1:0".into()),
            ..args()
        };
        let s = a.settings(0, None, Path::new("x.toml")).unwrap();
        (peer, s)
    }

    /// The next frame the peer receives, decoded.
    fn next_message(peer: &UdpSocket) -> (MavHeader, MavMessage) {
        let mut buf = [0u8; 512];
        let (n, _) = peer
            .recv_from(&mut buf)
            .expect("a datagram from the bridge");
        let mut d = decode_datagram(&buf[..n]).unwrap();
        assert_eq!(d.messages.len(), 1);
        d.messages.remove(0)
    }

    /// Ticks until the bridge returns a pose or `want` holds for the counters (5 s at most).
    fn tick_until(
        b: &mut Bridge,
        c: &mut Counters,
        want: impl Fn(&Counters) -> bool,
    ) -> Option<DronePose> {
        let start = Instant::now();
        let mut pose = None;
        while start.elapsed() < Duration::from_secs(5) {
            pose = b.tick(monotonic_ns(), c).or(pose);
            if want(c) {
                return pose;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        panic!("counters never got there: {c:?}");
    }

    #[test]
    fn flags_override_the_config_and_the_defaults_fill_the_rest() {
        let cfg = MavlinkConfig {
            udp: "10.0.0.2:14540".into(),
            bind: MavlinkConfig::default_bind(),
            target_system: 3,
            target_component: 4,
            local_origin: [1.0, 2.0, 3.0],
        };
        let s = args().settings(0, Some(&cfg), Path::new("c.toml")).unwrap();
        assert_eq!(s.udp, "10.0.0.2:14540");
        assert_eq!(s.bind, "0.0.0.0:14550");
        assert_eq!((s.link.target_system, s.link.target_component), (3, 4));
        assert_eq!((s.link.system_id, s.link.component_id), (255, 190));
        assert_eq!(s.local_origin, [1.0, 2.0, 3.0]);
        let a = LinkArgs {
            udp: Some("127.0.0.1:5".into()),
            bind: Some("127.0.0.1:6".into()),
            target_system: Some(9),
            ..args()
        };
        let s = a.settings(0, Some(&cfg), Path::new("c.toml")).unwrap();
        assert_eq!(
            (s.udp.as_str(), s.bind.as_str()),
            ("127.0.0.1:5", "127.0.0.1:6")
        );
        assert_eq!((s.link.target_system, s.link.target_component), (9, 4));
        let s = a.settings(0, None, Path::new("c.toml")).unwrap();
        assert_eq!((s.link.target_component, s.local_origin), (1, [0.0; 3]));
    }

    #[test]
    fn no_endpoint_and_bad_addresses_cannot_start_naming_the_setting() {
        let e = args().settings(2, None, Path::new("d.toml")).unwrap_err();
        let text = e.to_string();
        assert!(
            text.starts_with("d.toml: drone 2 has no autopilot endpoint"),
            "{text}"
        );
        assert!(text.contains("--udp HOST:PORT") && text.contains("mavlink = { udp"));
        let mut c = Counters::default();
        let (_, mut s) = autopilot();
        s.udp = "127.0.0.1:99999".into();
        let e = Bridge::open(0, &s, &mut c).err().expect("a bad port");
        assert!(matches!(e, StartError::Endpoint { .. }), "{e}");
        assert!(e.to_string().contains("\"127.0.0.1:99999\" (--udp"), "{e}");
        let (_, mut s) = autopilot();
        s.bind = "nonsense".into();
        let e = Bridge::open(0, &s, &mut c).err().expect("a bad bind");
        assert!(
            e.to_string()
                .starts_with("cannot bind \"nonsense\" (--bind"),
            "{e}"
        );
        // A port another bridge holds.
        let (_, mut s) = autopilot();
        let b = Bridge::open(0, &s, &mut c).unwrap();
        s.bind = b.local_addr().unwrap().to_string();
        let e = Bridge::open(0, &s, &mut c).err().expect("a taken port");
        assert!(matches!(e, StartError::Bind { .. }), "{e}");
    }

    fn command(drone: u32, mode: u32, vx: f64) -> GuidanceCommand {
        GuidanceCommand {
            origin: Origin {
                drone,
                seq: 1,
                ..Default::default()
            },
            vx,
            vy: 2.0,
            mode,
            ..Default::default()
        }
    }

    #[test]
    fn commands_go_out_as_setpoints_and_refusals_are_counted_by_kind() {
        let (peer, s) = autopilot();
        let mut c = Counters::default();
        let mut b = Bridge::open(0, &s, &mut c).unwrap();
        assert_eq!(c.value("setpoints_sent"), Some(0), "registered at open");
        let follow = GuidanceMode::Follow as u32;
        b.command(&command(0, follow, 1.0), monotonic_ns(), &mut c);
        let (h, m) = next_message(&peer);
        assert_eq!((h.system_id, h.component_id, h.sequence), (255, 190, 0));
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = m else {
            panic!("not a set-point: {m:?}");
        };
        assert_eq!((sp.vx, sp.vy), (2.0, 1.0), "ENU east 1, north 2 -> NED");
        b.command(&command(0, follow, f64::NAN), monotonic_ns(), &mut c);
        b.command(&command(0, 9, 0.0), monotonic_ns(), &mut c);
        b.command(&command(1, follow, 0.0), monotonic_ns(), &mut c);
        assert_eq!(c.value("commands_in"), Some(4));
        assert_eq!(c.value("setpoints_sent"), Some(1));
        for kind in [
            "commands_not_finite",
            "commands_unknown_mode",
            "commands_wrong_drone",
        ] {
            assert_eq!(c.value(kind), Some(1), "{kind}");
        }
        // The next frame carries the next sequence number: the heartbeat of the first tick.
        b.tick(monotonic_ns(), &mut c);
        let (h, m) = next_message(&peer);
        assert!(
            matches!(m, MavMessage::HEARTBEAT(_)) && h.sequence == 1,
            "{m:?}"
        );
    }

    #[test]
    fn a_heartbeat_goes_out_once_a_second() {
        let (peer, s) = autopilot();
        let mut c = Counters::default();
        let mut b = Bridge::open(0, &s, &mut c).unwrap();
        let t = 5_000_000_000;
        for dt in [0, 300_000_000, 999_999_999, 1_000_000_000, 1_500_000_000] {
            b.tick(t + dt, &mut c);
        }
        assert_eq!(c.value("heartbeats_sent"), Some(2));
        for _ in 0..2 {
            assert!(matches!(next_message(&peer).1, MavMessage::HEARTBEAT(_)));
        }
    }

    #[test]
    fn the_autopilots_datagrams_become_the_pose_and_the_rest_is_counted() {
        let (peer, s) = autopilot();
        let mut c = Counters::default();
        let mut b = Bridge::open(0, &s, &mut c).unwrap();
        let to = b.local_addr().unwrap();
        let ap = Link {
            system_id: 1,
            component_id: 1,
            ..Link::default()
        };
        let foreign = Link { system_id: 7, ..ap };
        let pos = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: 10.0,
            y: -4.0,
            z: -25.0,
            ..Default::default()
        });
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA::default());
        let mut both = encode(&ap, 0, &pos);
        both.extend(encode(&ap, 1, &att));
        peer.send_to(&both, to).unwrap();
        peer.send_to(&encode(&ap, 2, &MavMessage::HEARTBEAT(heartbeat())), to)
            .unwrap();
        peer.send_to(&encode(&foreign, 0, &pos), to).unwrap();
        peer.send_to(b"not mavlink", to).unwrap();
        let pose =
            tick_until(&mut b, &mut c, |c| c.value("datagrams_in") == Some(4)).expect("a pose");
        assert_eq!((pose.pose.x, pose.pose.y, pose.pose.z), (-4.0, 10.0, 25.0));
        assert_eq!(pose.valid, pose_valid::POSITION | pose_valid::ATTITUDE);
        for (name, n) in [
            ("mavlink_in", 4),
            ("autopilot_heartbeats", 1),
            ("foreign_system", 1),
            ("malformed_datagrams", 1),
            ("datagrams_dropped", 0),
        ] {
            assert_eq!(c.value(name), Some(n), "{name}");
        }
        // Nothing new: no pose to publish.
        assert_eq!(b.tick(monotonic_ns(), &mut c), None);
    }
}
