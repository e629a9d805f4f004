//! Time of one guidance step per followed target: [`Guidance::process`] over a `tracks`
//! message of 20 people, one followed (checks, eqs. 13-14, smoothing, limits, altitude
//! hold, the command written in place), and the same while searching (no target).
//!
//!     cargo bench -p guidance --bench per_target

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use guidance::{Guidance, GuidanceConfig};
use ipc_types::{
    BoxPx, CameraInfo, FollowState, FollowStatus, GuidanceCommand, Origin, Pose, Track, TrackState,
    Tracks,
};

fn message(status: FollowStatus) -> Box<Tracks> {
    let mut m = Box::new(Tracks {
        origin: Origin {
            drone: 0,
            seq: 1,
            capture_ns: 1_000_000_000,
            pose: Pose {
                x: 15.0,
                y: 15.0,
                z: 15.0,
                yaw: -2.356,
                ..Default::default()
            },
            camera: CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 53.2392f64.to_radians()),
            ..Default::default()
        },
        ..Default::default()
    });
    for k in 0..20u32 {
        let x = 20.0 + 30.0 * k as f32;
        let y = 150.0 + 8.0 * k as f32;
        m.tracks.push(Track {
            id: k as u64 + 1,
            bbox: BoxPx::new(x, y, x + 12.0, y + 30.0),
            state: TrackState::Confirmed as u32,
            ..Default::default()
        });
    }
    if status == FollowStatus::Following {
        m.follow = FollowState {
            status: status as u32,
            followed_id: 7,
            last_box: m.tracks.as_slice()[6].bbox,
            ..Default::default()
        };
    } else {
        m.tracks.clear();
    }
    m
}

fn bench(c: &mut Criterion) {
    let cfg = GuidanceConfig::default();
    let mut out = Box::<GuidanceCommand>::default();
    for (name, status) in [
        (
            "guidance step: follow 1 of 20 tracks",
            FollowStatus::Following,
        ),
        ("guidance step: search (no tracks)", FollowStatus::Idle),
    ] {
        let mut m = message(status);
        let mut g = Guidance::new(0, &cfg);
        c.bench_function(name, |b| {
            b.iter(|| {
                m.origin.capture_ns += 33_333_333;
                let step = g.process(black_box(&m), &mut out).expect("valid message");
                black_box(step);
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
