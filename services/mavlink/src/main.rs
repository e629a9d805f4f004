//! `skyweave-mavlink --drone D [--udp HOST:PORT] [--bind ADDR] [--config FILE]`: the bridge
//! between the fabric and one drone's autopilot (PX4 or ArduPilot) over MAVLink 2 on UDP.
//!
//! - Each `drone/{D}/command` goes out at once as one `SET_POSITION_TARGET_LOCAL_NED`
//!   (velocity and yaw rate, see [`mavlink_bridge::setpoint`]) to `--udp`. The bridge adds
//!   no set-points of its own: when guidance goes quiet the stream stops, and the
//!   autopilot's own offboard/guided timeout takes over (PX4 leaves offboard after 0.5 s).
//! - A `HEARTBEAT` (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) every second.
//! - `LOCAL_POSITION_NED`, `ATTITUDE` and `GLOBAL_POSITION_INT` from the autopilot's system
//!   (`--target-system`) update `drone/{D}/pose` (ENU), published after each batch of
//!   datagrams that changed it; other systems' pose messages are counted, not used.
//!
//! One UDP socket, bound to `--bind`, sends and receives, so an autopilot that answers to
//! where its traffic comes from finds the bridge. A reader thread blocks on the socket and
//! hands datagrams over a channel; the event loop takes them every 10 ms (a WaitSet tick,
//! as the socket cannot wake the WaitSet) and wakes on commands. A datagram that is not
//! MAVLink is counted (`malformed_datagrams`) and skipped.

use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use clap::Parser;
use crossbeam::channel::{Receiver as ChannelRx, Sender as ChannelTx, TrySendError, bounded};
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{
    CounterId, Flow, ServiceRuntime, Wake, cannot_start, init_logging, load_config_or_exit,
};
use ipc_types::{DronePose, GuidanceCommand, Topic, monotonic_ns};
use mavlink::dialects::common::MavMessage;
use mavlink_bridge::{Applied, Link, PoseAssembler, decode_datagram, encode, heartbeat, setpoint};

#[derive(Debug, Parser)]
#[command(
    name = "skyweave-mavlink",
    about = "skyweave MAVLink bridge: guidance commands to an autopilot, its pose back"
)]
struct Cli {
    /// The drone whose commands and pose this bridge carries.
    #[arg(long, value_name = "D")]
    drone: u32,
    /// The deployment config (`[drone.mavlink]` of this drone gives the defaults below).
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// Unit name (node and health topic); default mavlink-D.
    #[arg(long)]
    name: Option<String>,
    /// Autopilot endpoint to send to, HOST:PORT (default: `[drone.mavlink] udp`).
    #[arg(long, value_name = "HOST:PORT")]
    udp: Option<String>,
    /// Local address to receive on (default: `[drone.mavlink] bind`, else 0.0.0.0:14550).
    #[arg(long, value_name = "ADDR:PORT")]
    bind: Option<String>,
    /// MAVLink system id of the autopilot (default: `[drone.mavlink]`, else 1).
    #[arg(long)]
    target_system: Option<u8>,
    /// MAVLink component id of the autopilot (default: `[drone.mavlink]`, else 1).
    #[arg(long)]
    target_component: Option<u8>,
    /// Our own system id (255: the ground station's).
    #[arg(long, default_value_t = mavlink_bridge::DEFAULT_SYSTEM_ID)]
    system_id: u8,
    /// Our own component id (190: MAV_COMP_ID_MISSIONPLANNER).
    #[arg(long, default_value_t = mavlink_bridge::DEFAULT_COMPONENT_ID)]
    component_id: u8,
}

/// Datagrams the reader may queue before the event loop takes them.
const QUEUE: usize = 256;
/// How often the event loop takes the reader's datagrams.
const DRAIN_EVERY: Duration = Duration::from_millis(10);
const HEARTBEAT_EVERY_NS: u64 = 1_000_000_000;

/// One datagram as the reader received it.
struct Received {
    recv_ns: u64,
    from: SocketAddr,
    bytes: Vec<u8>,
}

/// What the reader thread counts (it has no access to the runtime's counters).
#[derive(Default)]
struct ReaderCounts {
    dropped: AtomicU64,
    errors: AtomicU64,
}

struct Ids {
    commands_in: CounterId,
    setpoints_sent: CounterId,
    heartbeats_sent: CounterId,
    datagrams_in: CounterId,
    mavlink_in: CounterId,
    other_dialect: CounterId,
    foreign_system: CounterId,
    autopilot_heartbeats: CounterId,
    poses_out: CounterId,
    datagrams_dropped: CounterId,
    udp_recv_errors: CounterId,
}

fn main() {
    init_logging();
    let cli = Cli::parse();
    let cfg = load_config_or_exit(&cli.config);
    let drone = cli.drone;
    let Some(drone_cfg) = cfg.drone(drone) else {
        cannot_start(format!(
            "{}: no [[drone]] with id = {drone}; give --drone one of {:?}",
            cli.config.display(),
            cfg.drones.iter().map(|d| d.id).collect::<Vec<_>>()
        ));
    };
    let link_cfg = drone_cfg.mavlink.clone();
    let Some(udp) = cli
        .udp
        .clone()
        .or_else(|| link_cfg.as_ref().map(|m| m.udp.clone()))
    else {
        cannot_start(format!(
            "{}: drone {drone} has no autopilot endpoint; give --udp HOST:PORT or set \
             `mavlink = {{ udp = \"HOST:PORT\" }}` in its [[drone]]",
            cli.config.display()
        ));
    };
    let bind = cli
        .bind
        .clone()
        .or_else(|| link_cfg.as_ref().map(|m| m.bind.clone()))
        .unwrap_or_else(ipc_types::config::MavlinkConfig::default_bind);
    let link = Link {
        system_id: cli.system_id,
        component_id: cli.component_id,
        target_system: cli
            .target_system
            .or(link_cfg.as_ref().map(|m| m.target_system))
            .unwrap_or(1),
        target_component: cli
            .target_component
            .or(link_cfg.as_ref().map(|m| m.target_component))
            .unwrap_or(1),
    };
    let local_origin = link_cfg.as_ref().map_or([0.0; 3], |m| m.local_origin);
    let endpoint = resolve(&udp).unwrap_or_else(|e| {
        cannot_start(format!(
            "autopilot endpoint {udp:?} (--udp or [drone.mavlink] udp): {e}"
        ))
    });
    let socket = UdpSocket::bind(&bind).unwrap_or_else(|e| {
        cannot_start(format!(
            "cannot bind {bind:?} (--bind or [drone.mavlink] bind): {e}; another bridge may \
             hold the port: give each drone its own"
        ))
    });
    let reader_socket = socket
        .try_clone()
        .unwrap_or_else(|e| cannot_start(format!("cannot share the UDP socket: {e}")));
    let local = socket
        .local_addr()
        .map_or_else(|_| bind.clone(), |a| a.to_string());

    let name = cli
        .name
        .clone()
        .unwrap_or_else(|| format!("mavlink-{drone}"));
    let mut rt = ServiceRuntime::new(&name, &cfg)
        .unwrap_or_else(|e| cannot_start(format!("{name}: cannot join the fabric: {e}")));
    let commands: Receiver<GuidanceCommand> = rt.receiver_or_exit(Topic::Command(drone));
    let poses: Sender<DronePose> = rt.sender_or_exit(Topic::Pose(drone));
    let ids = Ids {
        commands_in: rt.counters.register("commands_in"),
        setpoints_sent: rt.counters.register("setpoints_sent"),
        heartbeats_sent: rt.counters.register("heartbeats_sent"),
        datagrams_in: rt.counters.register("datagrams_in"),
        mavlink_in: rt.counters.register("mavlink_in"),
        other_dialect: rt.counters.register("other_dialect"),
        foreign_system: rt.counters.register("foreign_system"),
        autopilot_heartbeats: rt.counters.register("autopilot_heartbeats"),
        poses_out: rt.counters.register("poses_out"),
        datagrams_dropped: rt.counters.register("datagrams_dropped"),
        udp_recv_errors: rt.counters.register("udp_recv_errors"),
    };
    rt.counters.register("malformed_datagrams");

    let (tx, rx) = bounded::<Received>(QUEUE);
    let reader_counts = Arc::new(ReaderCounts::default());
    let counts = Arc::clone(&reader_counts);
    if let Err(e) = std::thread::Builder::new()
        .name("mavlink-udp".into())
        .spawn(move || read_socket(reader_socket, tx, &counts))
    {
        cannot_start(format!("cannot start the UDP reader thread: {e}"));
    }

    tracing::info!(
        drone,
        endpoint = %endpoint,
        local = %local,
        system = link.system_id,
        component = link.component_id,
        target_system = link.target_system,
        target_component = link.target_component,
        "bridging {} and {} to MAVLink",
        Topic::Command(drone),
        Topic::Pose(drone)
    );

    let mut bridge = Bridge {
        drone,
        link,
        socket,
        endpoint,
        sequence: 0,
        started_ns: monotonic_ns(),
        last_heartbeat_ns: None,
        assembler: PoseAssembler::new(drone, link.target_system, local_origin),
        autopilot_seen: false,
    };
    let result = rt.run(&[commands.listener()], Some(DRAIN_EVERY), |wake, rt| {
        match wake {
            Wake::Input(_) => bridge.drain_commands(&commands, rt, &ids),
            Wake::Tick => {
                bridge.heartbeat_if_due(rt, &ids);
                bridge.drain_datagrams(&rx, &poses, rt, &ids);
                rt.counters.set(
                    ids.datagrams_dropped,
                    reader_counts.dropped.load(Ordering::Relaxed),
                );
                rt.counters.set(
                    ids.udp_recv_errors,
                    reader_counts.errors.load(Ordering::Relaxed),
                );
            }
        }
        Flow::Continue
    });
    if let Err(e) = result {
        eprintln!("{name}: {e}");
        std::process::exit(1);
    }
}

fn resolve(addr: &str) -> Result<SocketAddr, String> {
    addr.to_socket_addrs()
        .map_err(|e| e.to_string())?
        .next()
        .ok_or_else(|| "resolves to no address".into())
}

/// The reader thread: blocks on the socket and queues each datagram with its receive time.
/// A full queue drops the datagram (counted); it ends when the event loop is gone.
fn read_socket(socket: UdpSocket, tx: ChannelTx<Received>, counts: &ReaderCounts) {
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

struct Bridge {
    drone: u32,
    link: Link,
    socket: UdpSocket,
    endpoint: SocketAddr,
    sequence: u8,
    started_ns: u64,
    last_heartbeat_ns: Option<u64>,
    assembler: PoseAssembler,
    autopilot_seen: bool,
}

impl Bridge {
    fn send(&mut self, msg: &MavMessage, rt: &mut ServiceRuntime) -> bool {
        let bytes = encode(&self.link, self.sequence, msg);
        self.sequence = self.sequence.wrapping_add(1);
        match self.socket.send_to(&bytes, self.endpoint) {
            Ok(_) => true,
            Err(e) => {
                rt.counters.problem(
                    "udp_send_failed",
                    format_args!("sending to {}: {e}", self.endpoint),
                );
                false
            }
        }
    }

    /// The bridge's uptime in ms: the `time_boot_ms` of what it sends.
    fn boot_ms(&self) -> u32 {
        ((monotonic_ns() - self.started_ns) / 1_000_000) as u32
    }

    fn drain_commands(
        &mut self,
        rx: &Receiver<GuidanceCommand>,
        rt: &mut ServiceRuntime,
        ids: &Ids,
    ) {
        loop {
            let cmd = match rx.receive() {
                Ok(Some(s)) => *s.payload(),
                Ok(None) => break,
                Err(e) => {
                    rt.counters.problem("receive_failed", e);
                    break;
                }
            };
            rt.counters.inc(ids.commands_in);
            match setpoint(&cmd, self.drone, &self.link, self.boot_ms()) {
                Ok(sp) => {
                    if self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp), rt) {
                        rt.counters.inc(ids.setpoints_sent);
                    }
                }
                Err(e) => rt.counters.problem(e.kind(), e),
            }
        }
    }

    fn heartbeat_if_due(&mut self, rt: &mut ServiceRuntime, ids: &Ids) {
        let now = monotonic_ns();
        if self
            .last_heartbeat_ns
            .is_some_and(|t| now - t < HEARTBEAT_EVERY_NS)
        {
            return;
        }
        self.last_heartbeat_ns = Some(now);
        if self.send(&MavMessage::HEARTBEAT(heartbeat()), rt) {
            rt.counters.inc(ids.heartbeats_sent);
        }
    }

    fn drain_datagrams(
        &mut self,
        rx: &ChannelRx<Received>,
        poses: &Sender<DronePose>,
        rt: &mut ServiceRuntime,
        ids: &Ids,
    ) {
        let mut changed = false;
        while let Ok(d) = rx.try_recv() {
            rt.counters.inc(ids.datagrams_in);
            let datagram = match decode_datagram(&d.bytes) {
                Ok(x) => x,
                Err(e) => {
                    rt.counters
                        .problem("malformed_datagrams", format_args!("from {}: {e}", d.from));
                    continue;
                }
            };
            rt.counters
                .add(ids.other_dialect, datagram.other_dialect as u64);
            for (header, msg) in &datagram.messages {
                rt.counters.inc(ids.mavlink_in);
                if let MavMessage::HEARTBEAT(h) = msg
                    && header.system_id == self.link.target_system as u32
                {
                    rt.counters.inc(ids.autopilot_heartbeats);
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
                    Applied::ForeignSystem => rt.counters.inc(ids.foreign_system),
                    Applied::Ignored => {}
                    Applied::NotFinite => rt.counters.problem(
                        "pose_not_finite",
                        format_args!("{} from {} with non-finite numbers", msg_name(msg), d.from),
                    ),
                }
            }
        }
        if changed {
            let pose = *self.assembler.pose();
            match poses.publish(|p| *p = pose) {
                Ok(_) => rt.counters.inc(ids.poses_out),
                Err(e) => rt.counters.problem("send_failed", e),
            }
        }
    }
}

fn msg_name(m: &MavMessage) -> &'static str {
    mavlink::Message::message_name(m)
}
