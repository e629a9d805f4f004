//! The bridge's per-message work, without sockets: a guidance command to the bytes of one
//! `SET_POSITION_TARGET_LOCAL_NED` frame, and one autopilot datagram (LOCAL_POSITION_NED +
//! ATTITUDE) decoded and folded into the pose.
//!
//!     cargo bench -p mavlink-bridge --bench codec

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use ipc_types::{GuidanceCommand, GuidanceMode, Origin};
use mavlink::MavHeader;
use mavlink::dialects::common::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA, MavMessage};
use mavlink_bridge::{Link, PoseAssembler, decode_datagram, encode, setpoint};

fn codec(c: &mut Criterion) {
    let link = Link::default();
    let cmd = GuidanceCommand {
        origin: Origin {
            drone: 0,
            seq: 1,
            ..Default::default()
        },
        vx: 1.5,
        vy: -2.0,
        vz: 0.5,
        yaw_rate: 0.3,
        mode: GuidanceMode::Follow as u32,
        ..Default::default()
    };
    c.bench_function("command_to_setpoint_bytes", |b| {
        b.iter(|| {
            let sp = setpoint(black_box(&cmd), 0, &link, 1000).expect("a valid command");
            encode(&link, 7, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp))
        })
    });

    let autopilot = Link {
        system_id: 1,
        component_id: 1,
        ..Link::default()
    };
    let mut datagram = encode(
        &autopilot,
        0,
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: 1,
            x: 10.0,
            y: -4.0,
            z: -25.0,
            vx: 1.0,
            vy: 2.0,
            vz: -0.5,
        }),
    );
    datagram.extend(encode(
        &autopilot,
        1,
        &MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1,
            roll: 0.1,
            pitch: -0.2,
            yaw: 0.5,
            ..Default::default()
        }),
    ));
    let mut assembler = PoseAssembler::new(0, 1, [0.0; 3]);
    c.bench_function("pose_datagram_to_pose", |b| {
        b.iter(|| {
            let d = decode_datagram(black_box(&datagram)).expect("valid frames");
            for (h, m) in &d.messages {
                let h: &MavHeader = h;
                assembler.apply(h, m, 1);
            }
            assembler.pose().pose.yaw
        })
    });
}

criterion_group!(benches, codec);
criterion_main!(benches);
