//! The MAVLink bridge's pure part: guidance commands (ENU) to `SET_POSITION_TARGET_LOCAL_NED`
//! set-points, the ground station's `HEARTBEAT`, the autopilot's `LOCAL_POSITION_NED`,
//! `ATTITUDE` and `GLOBAL_POSITION_INT` to a [`DronePose`] in the world's conventions, and
//! the decoding of one UDP datagram. No sockets here; [`bridge`] holds the socket, the
//! reader thread and the bridge's state (no IPC there either: see `main.rs`).
//!
//! Frames (the camera model of `ipc-types/src/camera.rs`, MAVLink common spec):
//! - world: ENU, x east, y north, z up; yaw counter-clockwise from +x (east);
//! - MAVLink `MAV_FRAME_LOCAL_NED`: x north, y east, z down; yaw clockwise from north.
//!
//! So `(x, y, z)_ned = (y, x, -z)_enu` (the map is its own inverse), a yaw rate changes
//! sign, and `yaw_ned = pi/2 - yaw_enu`. Body axes: the autopilot reports attitude of its
//! FRD body (x forward, y right, z down) in NED as Z-Y-X Euler angles (yaw, pitch, roll);
//! [`Pose`] describes the FLU body (x forward, y left, z up) in ENU with roll positive
//! right wing down and pitch positive nose up, the same physical senses as FRD's roll and
//! pitch. Turning FRD into FLU flips y and z, NED into ENU swaps x/y and flips z, and the
//! two flips leave roll and pitch unchanged: `roll_enu = roll_ned`, `pitch_enu = pitch_ned`
//! (checked against the rotation matrices in the tests).

pub mod bridge;

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use ipc_types::{DronePose, GuidanceCommand, GuidanceMode, Pose, pose_valid};
use mavlink::dialects::common::{
    ATTITUDE_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot,
    MavFrame, MavMessage, MavModeFlag, MavState, MavType, PositionTargetTypemask,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::{MavHeader, Message};

/// Our MAVLink system id: 255, the ground-station id that ArduPilot's GCS failsafe watches
/// by default (`SYSID_MYGCS` = 255, `MAV_GCS_SYSID` on newer versions) and QGroundControl
/// and Mission Planner use. The bridge runs on the ground PC and speaks as its ground
/// station, so a vehicle accepts its set-points and its heartbeats keep the GCS link alive.
pub const DEFAULT_SYSTEM_ID: u8 = 255;
/// Our component id: `MAV_COMP_ID_MISSIONPLANNER` (190), the component of a ground control
/// station (not `MAV_COMP_ID_ONBOARD_COMPUTER`: the bridge is not on the vehicle).
pub const DEFAULT_COMPONENT_ID: u8 = 190;

/// Ignore position, acceleration (and force) and yaw; use velocity and yaw rate.
/// Common spec, `POSITION_TARGET_TYPEMASK`: X_IGNORE 1, Y_IGNORE 2, Z_IGNORE 4,
/// AX_IGNORE 64, AY_IGNORE 128, AZ_IGNORE 256, YAW_IGNORE 1024 -> 1479 (0x05C7, the
/// "velocity + yaw rate" mask of the PX4 offboard and ArduPilot guided-mode docs). VX/VY/VZ
/// (8, 16, 32) and YAW_RATE (2048) stay clear; FORCE_SET (512) stays clear (acceleration,
/// not force, and ignored anyway).
pub fn velocity_yaw_rate_mask() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
}

/// Whom the bridge speaks to and as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Link {
    pub system_id: u8,
    pub component_id: u8,
    pub target_system: u8,
    pub target_component: u8,
}

impl Default for Link {
    fn default() -> Self {
        Self {
            system_id: DEFAULT_SYSTEM_ID,
            component_id: DEFAULT_COMPONENT_ID,
            target_system: 1,
            target_component: 1,
        }
    }
}

/// Why a command is not sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    #[error("command of drone {drone} seq {seq}: unknown mode {mode}")]
    UnknownMode { drone: u32, seq: u64, mode: u32 },
    #[error("command of drone {drone} seq {seq}: non-finite velocity or yaw rate")]
    NotFinite { drone: u32, seq: u64 },
    #[error("command for drone {got} on the topic of drone {want}")]
    WrongDrone { want: u32, got: u32 },
}

impl CommandError {
    /// Health counter of this kind of refusal.
    pub fn kind(&self) -> &'static str {
        match self {
            CommandError::UnknownMode { .. } => "commands_unknown_mode",
            CommandError::NotFinite { .. } => "commands_not_finite",
            CommandError::WrongDrone { .. } => "commands_wrong_drone",
        }
    }
}

/// ENU vector to NED.
pub fn enu_to_ned([x, y, z]: [f64; 3]) -> [f64; 3] {
    [y, x, -z]
}

/// NED vector to ENU (the same swap and flip).
pub fn ned_to_enu([n, e, d]: [f64; 3]) -> [f64; 3] {
    [e, n, -d]
}

/// Wraps an angle into `(-pi, pi]`.
pub fn wrap_pi(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI { w + TAU } else { w }
}

/// Heading clockwise from north <-> yaw counter-clockwise from east (its own inverse).
pub fn yaw_ned_from_enu(yaw: f64) -> f64 {
    wrap_pi(FRAC_PI_2 - yaw)
}

/// Turns guidance's command into the autopilot's set-point: velocity and yaw rate in
/// `MAV_FRAME_LOCAL_NED` with [`velocity_yaw_rate_mask`]. Hold sends zero velocity and zero
/// yaw rate (the vehicle brakes and stays where it is, whatever the command's numbers);
/// Follow and Search send the command's velocity. `time_boot_ms` is the bridge's own
/// uptime (the sender's clock, as the spec asks).
pub fn setpoint(
    cmd: &GuidanceCommand,
    drone: u32,
    link: &Link,
    time_boot_ms: u32,
) -> Result<SET_POSITION_TARGET_LOCAL_NED_DATA, CommandError> {
    let (d, seq) = (cmd.origin.drone, cmd.origin.seq);
    if d != drone {
        return Err(CommandError::WrongDrone {
            want: drone,
            got: d,
        });
    }
    let mode = GuidanceMode::from_wire(cmd.mode).ok_or(CommandError::UnknownMode {
        drone: d,
        seq,
        mode: cmd.mode,
    })?;
    let ([vx, vy, vz], yaw_rate) = match mode {
        GuidanceMode::Hold => ([0.0; 3], 0.0),
        GuidanceMode::Follow | GuidanceMode::Search => {
            if ![cmd.vx, cmd.vy, cmd.vz, cmd.yaw_rate]
                .iter()
                .all(|v| v.is_finite())
            {
                return Err(CommandError::NotFinite { drone: d, seq });
            }
            (enu_to_ned([cmd.vx, cmd.vy, cmd.vz]), -cmd.yaw_rate)
        }
    };
    Ok(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: vx as f32,
        vy: vy as f32,
        vz: vz as f32,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: yaw_rate as f32,
        type_mask: velocity_yaw_rate_mask(),
        target_system: link.target_system,
        target_component: link.target_component,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// The ground station's heartbeat (1 Hz): a GCS that is no autopilot, active.
pub fn heartbeat() -> HEARTBEAT_DATA {
    HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    }
}

/// Serialises `msg` as one MAVLink 2 frame from `link`'s system and component.
pub fn encode(link: &Link, sequence: u8, msg: &MavMessage) -> Vec<u8> {
    let header = MavHeader {
        system_id: link.system_id as u32,
        component_id: link.component_id,
        sequence,
    };
    let mut out = Vec::with_capacity(64);
    // Writing into a Vec cannot fail.
    let _ = mavlink::write_v2_msg(&mut out, header, msg);
    out
}

/// What one datagram held.
#[derive(Debug, Default)]
pub struct Datagram {
    /// The frames decoded, with their headers.
    pub messages: Vec<(MavHeader, MavMessage)>,
    /// Well-formed frames of messages outside the common dialect (an ArduPilot dialect
    /// message, say): not an error, not used.
    pub other_dialect: usize,
}

/// Why a datagram was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DatagramError {
    #[error("{len}-byte datagram with no valid MAVLink frame (first bytes {head:02x?})")]
    NoFrame { len: usize, head: Vec<u8> },
    #[error("MAVLink frame that does not parse: {0}")]
    Parse(String),
}

/// Decodes the MAVLink frames of one UDP datagram (an autopilot may pack several). Bytes
/// that are not a CRC-valid frame are skipped by the reader; a datagram that yields no
/// frame at all is refused, unless it is one frame of a message id this dialect lacks.
pub fn decode_datagram(bytes: &[u8]) -> Result<Datagram, DatagramError> {
    let mut reader = mavlink::MavlinkReader::new(bytes);
    let mut out = Datagram::default();
    loop {
        match reader.read_any_message::<MavMessage>() {
            Ok(m) => out.messages.push(m),
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(mavlink::error::MessageReadError::Parse(e)) => {
                return Err(DatagramError::Parse(e.to_string()));
            }
        }
    }
    if out.messages.is_empty() {
        match foreign_message_id(bytes) {
            Some(_) => out.other_dialect += 1,
            None => {
                return Err(DatagramError::NoFrame {
                    len: bytes.len(),
                    head: bytes.iter().take(8).copied().collect(),
                });
            }
        }
    }
    Ok(out)
}

/// The message id of `bytes` when they are exactly one frame (MAVLink 1 or 2, by its
/// length byte) whose id the common dialect does not know.
fn foreign_message_id(bytes: &[u8]) -> Option<u32> {
    let (id, frame_len) = match *bytes {
        [0xFD, len, incompat, _, _, _, _, a, b, c, ..] => {
            let signed = incompat & 1 == 1;
            (
                u32::from_le_bytes([a, b, c, 0]),
                10 + len as usize + 2 + if signed { 13 } else { 0 },
            )
        }
        [0xFE, len, _, _, _, id, ..] => (id as u32, 6 + len as usize + 2),
        _ => return None,
    };
    (frame_len == bytes.len() && MavMessage::default_message_from_id(id).is_none()).then_some(id)
}

/// Builds the drone's pose from the autopilot's messages, part by part.
#[derive(Debug, Clone)]
pub struct PoseAssembler {
    pose: DronePose,
    /// The autopilot's local NED origin in the world, ENU m.
    local_origin: [f64; 3],
    target_system: u8,
}

/// What [`PoseAssembler::apply`] did with a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// A pose part was updated.
    Pose,
    /// From another system than the autopilot's.
    ForeignSystem,
    /// A message the bridge has no use for (the autopilot's heartbeat, status, ...).
    Ignored,
    /// A pose message with non-finite numbers.
    NotFinite,
}

impl PoseAssembler {
    pub fn new(drone: u32, target_system: u8, local_origin: [f64; 3]) -> Self {
        Self {
            pose: DronePose {
                drone,
                system_id: target_system as u32,
                ..Default::default()
            },
            local_origin,
            target_system,
        }
    }

    /// The pose as assembled so far.
    pub fn pose(&self) -> &DronePose {
        &self.pose
    }

    /// Takes one message received at `recv_ns`.
    pub fn apply(&mut self, header: &MavHeader, msg: &MavMessage, recv_ns: u64) -> Applied {
        let is_pose = matches!(
            msg,
            MavMessage::LOCAL_POSITION_NED(_)
                | MavMessage::ATTITUDE(_)
                | MavMessage::GLOBAL_POSITION_INT(_)
        );
        if !is_pose {
            return Applied::Ignored;
        }
        if header.system_id != self.target_system as u32 {
            return Applied::ForeignSystem;
        }
        let p = &mut self.pose;
        let boot_ms = match msg {
            MavMessage::LOCAL_POSITION_NED(m) => {
                let Some((pos, vel)) = local_position(m, self.local_origin) else {
                    return Applied::NotFinite;
                };
                [p.pose.x, p.pose.y, p.pose.z] = pos;
                [p.vx, p.vy, p.vz] = vel;
                p.position_ns = recv_ns;
                p.valid |= pose_valid::POSITION;
                m.time_boot_ms
            }
            MavMessage::ATTITUDE(m) => {
                let Some((roll, pitch, yaw)) = attitude(m) else {
                    return Applied::NotFinite;
                };
                (p.pose.roll, p.pose.pitch, p.pose.yaw) = (roll, pitch, yaw);
                p.attitude_ns = recv_ns;
                p.valid |= pose_valid::ATTITUDE;
                m.time_boot_ms
            }
            MavMessage::GLOBAL_POSITION_INT(m) => {
                let g = global_position(m);
                (p.lat_deg, p.lon_deg, p.alt_m, p.rel_alt_m) = g;
                p.global_ns = recv_ns;
                p.valid |= pose_valid::GLOBAL;
                m.time_boot_ms
            }
            _ => return Applied::Ignored,
        };
        p.time_ns = p.time_ns.max(recv_ns);
        p.boot_ms = boot_ms;
        Applied::Pose
    }
}

/// LOCAL_POSITION_NED to world position and velocity (ENU).
pub fn local_position(
    m: &LOCAL_POSITION_NED_DATA,
    local_origin: [f64; 3],
) -> Option<([f64; 3], [f64; 3])> {
    let pos = ned_to_enu([m.x as f64, m.y as f64, m.z as f64]);
    let vel = ned_to_enu([m.vx as f64, m.vy as f64, m.vz as f64]);
    let pos = [
        pos[0] + local_origin[0],
        pos[1] + local_origin[1],
        pos[2] + local_origin[2],
    ];
    pos.iter()
        .chain(&vel)
        .all(|v| v.is_finite())
        .then_some((pos, vel))
}

/// ATTITUDE to the world's roll, pitch and yaw (see the module docs).
pub fn attitude(m: &ATTITUDE_DATA) -> Option<(f64, f64, f64)> {
    let (roll, pitch, yaw) = (m.roll as f64, m.pitch as f64, m.yaw as f64);
    [roll, pitch, yaw]
        .iter()
        .all(|v| v.is_finite())
        .then(|| (roll, pitch, yaw_ned_from_enu(yaw)))
}

/// GLOBAL_POSITION_INT to (lat deg, lon deg, MSL altitude m, altitude above home m).
pub fn global_position(m: &GLOBAL_POSITION_INT_DATA) -> (f64, f64, f64, f64) {
    (
        m.lat as f64 * 1e-7,
        m.lon as f64 * 1e-7,
        m.alt as f64 * 1e-3,
        m.relative_alt as f64 * 1e-3,
    )
}

/// The world pose a [`DronePose`] stands for, when position and attitude are both known.
pub fn world_pose(p: &DronePose) -> Option<Pose> {
    let both = pose_valid::POSITION | pose_valid::ATTITUDE;
    (p.valid & both == both).then_some(p.pose)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Origin;
    use nalgebra::{Matrix3, Rotation3, Vector3};

    fn cmd(vx: f64, vy: f64, vz: f64, yaw_rate: f64, mode: GuidanceMode) -> GuidanceCommand {
        GuidanceCommand {
            origin: Origin {
                drone: 2,
                seq: 9,
                ..Default::default()
            },
            vx,
            vy,
            vz,
            yaw_rate,
            mode: mode as u32,
            ..Default::default()
        }
    }

    fn sp(c: &GuidanceCommand) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        setpoint(c, 2, &Link::default(), 1234).unwrap()
    }

    #[test]
    fn the_mask_keeps_velocity_and_yaw_rate_only() {
        let m = velocity_yaw_rate_mask();
        assert_eq!(m.bits(), 1479);
        assert_eq!(m.bits(), 0b0000_0101_1100_0111);
        for kept in [
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE,
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE,
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        ] {
            assert!(!m.contains(kept), "{kept:?} must stay clear");
        }
    }

    #[test]
    fn east_becomes_north_east_slot_and_up_becomes_negative_down() {
        // ENU +x (east) -> NED y.
        let s = sp(&cmd(2.0, 0.0, 0.0, 0.0, GuidanceMode::Follow));
        assert_eq!((s.vx, s.vy, s.vz), (0.0, 2.0, 0.0));
        // ENU +y (north) -> NED x.
        let s = sp(&cmd(0.0, 3.0, 0.0, 0.0, GuidanceMode::Follow));
        assert_eq!((s.vx, s.vy, s.vz), (3.0, 0.0, 0.0));
        // ENU +z (up) -> NED -z.
        let s = sp(&cmd(0.0, 0.0, 1.5, 0.0, GuidanceMode::Search));
        assert_eq!((s.vx, s.vy, s.vz), (0.0, 0.0, -1.5));
        // West and south.
        let s = sp(&cmd(-1.0, -4.0, -0.5, 0.0, GuidanceMode::Follow));
        assert_eq!((s.vx, s.vy, s.vz), (-4.0, -1.0, 0.5));
    }

    #[test]
    fn counter_clockwise_yaw_rate_becomes_negative_clockwise_rate() {
        assert_eq!(
            sp(&cmd(0.0, 0.0, 0.0, 0.4, GuidanceMode::Follow)).yaw_rate,
            -0.4
        );
        assert_eq!(
            sp(&cmd(0.0, 0.0, 0.0, -0.25, GuidanceMode::Follow)).yaw_rate,
            0.25
        );
    }

    #[test]
    fn setpoint_carries_frame_mask_targets_and_ignores_position() {
        let link = Link {
            target_system: 7,
            target_component: 3,
            ..Link::default()
        };
        let s = setpoint(&cmd(1.0, 1.0, 0.0, 0.1, GuidanceMode::Follow), 2, &link, 42).unwrap();
        assert_eq!(s.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(s.type_mask, velocity_yaw_rate_mask());
        assert_eq!((s.target_system, s.target_component), (7, 3));
        assert_eq!(s.time_boot_ms, 42);
        assert_eq!((s.x, s.y, s.z, s.yaw), (0.0, 0.0, 0.0, 0.0));
    }

    #[test]
    fn hold_sends_zero_velocity_whatever_the_numbers() {
        let s = sp(&cmd(3.0, -2.0, 1.0, 0.7, GuidanceMode::Hold));
        assert_eq!((s.vx, s.vy, s.vz, s.yaw_rate), (0.0, 0.0, 0.0, 0.0));
        assert_eq!(s.type_mask, velocity_yaw_rate_mask());
        // Even NaN numbers: hold needs none of them.
        let s = sp(&cmd(f64::NAN, 0.0, 0.0, 0.0, GuidanceMode::Hold));
        assert_eq!(s.vx, 0.0);
    }

    #[test]
    fn bad_commands_are_refused_with_their_kind() {
        let l = Link::default();
        let e = setpoint(
            &cmd(f64::NAN, 0.0, 0.0, 0.0, GuidanceMode::Follow),
            2,
            &l,
            0,
        );
        assert_eq!(e.unwrap_err().kind(), "commands_not_finite");
        let mut c = cmd(0.0, 0.0, 0.0, f64::INFINITY, GuidanceMode::Search);
        assert_eq!(
            setpoint(&c, 2, &l, 0).unwrap_err().kind(),
            "commands_not_finite"
        );
        c.mode = 9;
        assert_eq!(
            setpoint(&c, 2, &l, 0).unwrap_err().kind(),
            "commands_unknown_mode"
        );
        let c = cmd(0.0, 0.0, 0.0, 0.0, GuidanceMode::Hold);
        assert_eq!(
            setpoint(&c, 3, &l, 0).unwrap_err(),
            CommandError::WrongDrone { want: 3, got: 2 }
        );
    }

    #[test]
    fn yaw_quadrants_map_east_north_west_south_to_headings() {
        let deg = |d: f64| d.to_radians();
        for (enu, ned) in [
            (0.0, 90.0),    // facing east: heading 90
            (90.0, 0.0),    // north: heading 0
            (180.0, -90.0), // west: heading 270 = -90
            (-90.0, 180.0), // south: heading 180
            (45.0, 45.0),   // north-east
            (135.0, -45.0), // north-west: heading 315
            (-45.0, 135.0), // south-east
            (-135.0, -135.0),
        ] {
            let got = yaw_ned_from_enu(deg(enu));
            assert!(
                (wrap_pi(got - deg(ned))).abs() < 1e-12,
                "enu {enu} -> {} deg, want {ned}",
                got.to_degrees()
            );
            // And back.
            assert!((wrap_pi(yaw_ned_from_enu(got) - deg(enu))).abs() < 1e-12);
        }
    }

    #[test]
    fn wrap_pi_stays_in_the_half_open_interval() {
        for a in [-7.0, -PI, -1.0, 0.0, 1.0, PI, 3.5 * PI, 100.0] {
            let w = wrap_pi(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!(((w - a) / TAU - ((w - a) / TAU).round()).abs() < 1e-9);
        }
    }

    fn header(system_id: u32) -> MavHeader {
        MavHeader {
            system_id,
            component_id: 1,
            sequence: 0,
        }
    }

    #[test]
    fn local_position_is_turned_into_enu_and_shifted_by_the_local_origin() {
        let mut a = PoseAssembler::new(2, 1, [100.0, -50.0, 2.0]);
        let m = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: 5000,
            x: 10.0,  // north
            y: -4.0,  // west
            z: -25.0, // 25 m up
            vx: 1.0,
            vy: 2.0,
            vz: -0.5,
        });
        assert_eq!(a.apply(&header(1), &m, 77), Applied::Pose);
        let p = a.pose();
        assert_eq!((p.pose.x, p.pose.y, p.pose.z), (96.0, -40.0, 27.0));
        assert_eq!((p.vx, p.vy, p.vz), (2.0, 1.0, 0.5));
        assert_eq!(p.valid, pose_valid::POSITION);
        assert_eq!((p.position_ns, p.time_ns, p.boot_ms), (77, 77, 5000));
        assert_eq!(world_pose(p), None, "no attitude yet");
    }

    #[test]
    fn attitude_keeps_roll_and_pitch_and_turns_the_heading_into_enu_yaw() {
        let mut a = PoseAssembler::new(0, 1, [0.0; 3]);
        let m = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 10,
            roll: 0.1,
            pitch: -0.2,
            yaw: 0.5,
            ..Default::default()
        });
        assert_eq!(a.apply(&header(1), &m, 5), Applied::Pose);
        let p = a.pose();
        assert!((p.pose.roll - 0.1).abs() < 1e-7);
        assert!((p.pose.pitch + 0.2).abs() < 1e-7);
        assert!((p.pose.yaw - (FRAC_PI_2 - 0.5)).abs() < 1e-7);
        assert_eq!(p.valid, pose_valid::ATTITUDE);
    }

    /// Z-Y-X Euler angles as a rotation matrix.
    fn zyx(yaw: f64, pitch: f64, roll: f64) -> Matrix3<f64> {
        (Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), roll))
        .into_inner()
    }

    #[test]
    fn attitude_conversion_matches_the_rotation_matrices() {
        // NED <- FRD is the MAVLink attitude; ENU <- FLU is what Pose means (the camera
        // model builds it as Rz(yaw) Ry(-pitch) Rx(roll)). They describe one airframe when
        // ENU<-FLU = T * NED<-FRD * F, T swapping x/y and flipping z, F flipping y and z.
        let t = Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
        let f = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        for (roll, pitch, yaw) in [
            (0.1, -0.2, 0.5),
            (-0.3, 0.25, 2.8),
            (0.05, 0.4, -1.9),
            (0.0, 0.0, -3.0),
        ] {
            let m = ATTITUDE_DATA {
                roll,
                pitch,
                yaw,
                ..Default::default()
            };
            let (r, p, y) = attitude(&m).unwrap();
            let want = t * zyx(yaw as f64, pitch as f64, roll as f64) * f;
            let got = zyx(y, -p, r);
            assert!(
                (got - want).abs().max() < 1e-6,
                "({roll}, {pitch}, {yaw}): {got} vs {want}"
            );
        }
    }

    #[test]
    fn global_position_is_scaled_to_degrees_and_metres() {
        let mut a = PoseAssembler::new(0, 1, [0.0; 3]);
        let m = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 1,
            lat: 473_977_419,
            lon: -85_455_938,
            alt: 488_123,
            relative_alt: 25_000,
            ..Default::default()
        });
        assert_eq!(a.apply(&header(1), &m, 9), Applied::Pose);
        let p = a.pose();
        assert!((p.lat_deg - 47.3977419).abs() < 1e-9);
        assert!((p.lon_deg + 8.5455938).abs() < 1e-9);
        assert!((p.alt_m - 488.123).abs() < 1e-9 && (p.rel_alt_m - 25.0).abs() < 1e-9);
        assert_eq!(p.valid, pose_valid::GLOBAL);
    }

    #[test]
    fn other_systems_and_other_messages_do_not_touch_the_pose() {
        let mut a = PoseAssembler::new(0, 1, [0.0; 3]);
        let m = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: 5.0,
            ..Default::default()
        });
        assert_eq!(a.apply(&header(7), &m, 1), Applied::ForeignSystem);
        assert_eq!(
            a.apply(&header(1), &MavMessage::HEARTBEAT(heartbeat()), 1),
            Applied::Ignored
        );
        let bad = MavMessage::ATTITUDE(ATTITUDE_DATA {
            yaw: f32::NAN,
            ..Default::default()
        });
        assert_eq!(a.apply(&header(1), &bad, 1), Applied::NotFinite);
        assert_eq!(a.pose().valid, 0);
    }

    #[test]
    fn freshness_needs_position_and_attitude_both_recent() {
        let mut a = PoseAssembler::new(0, 1, [0.0; 3]);
        let pos = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA::default());
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA::default());
        a.apply(&header(1), &pos, 1_000);
        assert!(!a.pose().is_fresh(1_000, 10_000), "attitude missing");
        a.apply(&header(1), &att, 5_000);
        assert!(a.pose().is_fresh(5_000, 10_000));
        assert!(a.pose().is_fresh(11_000, 10_000));
        assert!(!a.pose().is_fresh(11_001, 10_000), "position too old");
    }

    #[test]
    fn encoded_frames_decode_back_with_our_ids() {
        let link = Link::default();
        let s = sp(&cmd(1.0, 2.0, 3.0, 0.5, GuidanceMode::Follow));
        let mut bytes = encode(
            &link,
            7,
            &MavMessage::SET_POSITION_TARGET_LOCAL_NED(s.clone()),
        );
        bytes.extend(encode(&link, 8, &MavMessage::HEARTBEAT(heartbeat())));
        assert_eq!(bytes[0], 0xFD, "MAVLink 2");
        let d = decode_datagram(&bytes).unwrap();
        assert_eq!(d.messages.len(), 2);
        let (h, m) = &d.messages[0];
        assert_eq!((h.system_id, h.component_id, h.sequence), (255, 190, 7));
        assert_eq!(m, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(s));
        assert!(matches!(d.messages[1].1, MavMessage::HEARTBEAT(_)));
    }

    #[test]
    fn garbage_is_refused_and_a_corrupted_frame_yields_nothing() {
        assert!(matches!(
            decode_datagram(b"hello, autopilot"),
            Err(DatagramError::NoFrame { len: 16, .. })
        ));
        assert!(decode_datagram(&[]).is_err());
        let mut bytes = encode(&Link::default(), 0, &MavMessage::HEARTBEAT(heartbeat()));
        let last = bytes.len() - 1;
        bytes[last] ^= 0xFF; // CRC broken
        assert!(decode_datagram(&bytes).is_err());
    }

    #[test]
    fn a_frame_of_another_dialect_is_not_garbage() {
        // A MAVLink 2 frame of id 11000 (ardupilotmega's DEVICE_OP_READ), unknown here.
        let mut bytes = vec![0xFD, 3, 0, 0, 0, 1, 1, 0xF8, 0x2A, 0x00, 1, 2, 3];
        bytes.extend([0xAB, 0xCD]);
        let d = decode_datagram(&bytes).unwrap();
        assert_eq!((d.messages.len(), d.other_dialect), (0, 1));
    }
}
