//! Time per target of the localizer: [`localize_pixel`] alone (ray, plane, covariance) and
//! [`Localizer::process`] over a `tracks` message of 20 people (the whole message: checks,
//! 20 ground points, the `targets` message written in place), on one core.
//!
//!     cargo bench -p localizer --bench per_target

use std::hint::black_box;
use std::time::Instant;

use ipc_types::{BoxPx, CameraInfo, Origin, Pose, Targets, Track, TrackState, Tracks};
use localizer::{Localizer, Settings, localize_pixel};

fn main() {
    let camera = CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 53.2392f64.to_radians());
    let pose = Pose {
        x: 15.0,
        y: 15.0,
        z: 15.0,
        yaw: -2.356,
        ..Default::default()
    };
    let s = Settings::default();

    let n = 2_000_000u32;
    let t = Instant::now();
    let mut acc = 0.0;
    for i in 0..n {
        let u = (i % 640) as f64;
        let v = 120.0 + (i % 240) as f64;
        if let Ok(f) = localize_pixel(black_box(&camera), black_box(&pose), u, v, &s) {
            acc += f.x + f.cov[0];
        }
    }
    let per = t.elapsed().as_secs_f64() / n as f64;
    black_box(acc);
    println!("localize_pixel: {:.1} ns per target ({n} calls)", per * 1e9);

    let mut m = Box::new(Tracks {
        origin: Origin {
            drone: 0,
            seq: 1,
            pose,
            camera,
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
    let loc = Localizer::new(0, s);
    let mut out = Box::<Targets>::default();
    let msgs = 100_000u32;
    let t = Instant::now();
    for _ in 0..msgs {
        let p = loc.process(black_box(&m), &mut out).unwrap();
        black_box(p);
    }
    let per_msg = t.elapsed().as_secs_f64() / msgs as f64;
    println!(
        "Localizer::process, 20 tracks: {:.2} us per message, {:.1} ns per target ({msgs} messages)",
        per_msg * 1e6,
        per_msg / 20.0 * 1e9
    );
}
