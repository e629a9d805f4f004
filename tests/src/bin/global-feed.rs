//! Feeder and listener for the global tracker's process test: every 100 ms it publishes
//! `drone/{d}/tracks` for the four drones of `tests/configs/global.toml` (corners of a
//! 30 m square, 15 m up, facing the centre, camera 57 degrees off nadir), as a per-drone
//! tracker would, for six people walking slowly round a circle of 6 m; drone d sees people
//! d, d+1 and d+2 (mod 6), so person 0 is seen by drone 0 alone. Each box's bottom-centre
//! is the person's exact projected foot point; its track id is the person's id + 1. The
//! localizers turn them into targets, the global tracker fuses them. It prints every
//! `global/tracks` message it receives:
//!
//! `global step=S count=C drones=MASK tracks=N contributors=D:T,...`
//! (contributors of all tracks, sorted), and `sent K` every 10 frames. Ready (the runtime's
//! line): `global-feed ready`.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ipc_types::ports::Sender;
use ipc_types::*;
use nalgebra::Point3;
use runtime::{Event, Flow, ServiceArgs};
use skyweave_tests::peer::say;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

#[derive(Clone, Copy)]
enum Input {
    GlobalTracks,
}

const PEOPLE: usize = 6;

fn pose(drone: u32) -> Pose {
    let (x, y): (f64, f64) =
        [(15.0, 15.0), (-15.0, 15.0), (-15.0, -15.0), (15.0, -15.0)][drone as usize % 4];
    Pose {
        x,
        y,
        z: 15.0,
        yaw: (-y).atan2(-x),
        ..Default::default()
    }
}

fn person(i: usize, t: f64) -> Point3<f64> {
    let a = std::f64::consts::TAU * i as f64 / PEOPLE as f64 + 0.05 * t;
    Point3::new(6.0 * a.cos(), 6.0 * a.sin(), 0.0)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("global-feed", &cli.service)?;
        let txs = cfg
            .drones
            .iter()
            .map(|d| Ok((d.id, rt.sender(topic::tracks(d.id))?)))
            .collect::<Result<Vec<_>, runtime::Error>>()?;
        let rx = rt.receiver(topic::global_tracks())?;
        let mut seq = 0u64;
        let started = monotonic_ns();
        let tick = Some(Duration::from_millis(100));
        rt.run(&[(Input::GlobalTracks, rx.listener())], tick, |event, _| {
            match event {
                Event::Input(Input::GlobalTracks) => {
                    while let Ok(Some(s)) = rx.receive() {
                        say(&global_line(s.payload()));
                    }
                }
                Event::Tick => {
                    seq += 1;
                    let capture = monotonic_ns();
                    let t = (capture - started) as f64 * 1e-9;
                    for (d, tx) in &txs {
                        send(tx, *d, seq, capture, t);
                    }
                    if seq.is_multiple_of(10) {
                        say(&format!("sent {seq}"));
                    }
                }
            }
            Flow::Continue
        })?;
        Ok(())
    })
}

fn global_line(m: &GlobalTracks) -> String {
    let mut c: Vec<String> = m
        .tracks
        .iter()
        .flat_map(|t| t.contributors.iter())
        .map(|c| format!("{}:{}", c.drone, c.track_id))
        .collect();
    c.sort();
    format!(
        "global step={} count={} drones={:#b} tracks={} contributors={}",
        m.step,
        m.count,
        m.drones_mask,
        m.tracks.len(),
        c.join(",")
    )
}

/// Drone `d`'s tracks of frame `seq`, captured at `capture` (`t` s after the start), as its
/// tracker would publish them.
fn send(tx: &Sender<Tracks>, d: u32, seq: u64, capture: u64, t: f64) {
    let camera = CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 57f64.to_radians());
    let p = pose(d);
    let mut m = Tracks {
        origin: Origin {
            drone: d,
            _reserved: 0,
            seq,
            capture_ns: capture,
            pose: p,
            camera,
        },
        ..Default::default()
    };
    m.trace.stamp(Stage::Capture, capture);
    for j in 0..3 {
        let i = (d as usize + j) % PEOPLE;
        if let Some((u, v, _)) = camera.project(&p, &person(i, t)) {
            let (u, v) = (u as f32, v as f32);
            m.tracks.push(Track {
                id: i as u64 + 1,
                bbox: BoxPx::new(u - 8.0, v - 40.0, u + 8.0, v),
                score: 0.9,
                state: TrackState::Confirmed as u32,
                hits: 10,
                ..Default::default()
            });
        }
    }
    m.trace.stamp(Stage::TrackerSend, monotonic_ns());
    let _ = tx.publish(|slot| *slot = m);
}
