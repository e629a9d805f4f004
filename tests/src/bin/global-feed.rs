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
//! (contributors of all tracks, sorted), and `sent K` every 10 frames.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{Flow, ServiceRuntime, Wake, init_logging, load_config_or_exit};
use ipc_types::*;
use nalgebra::Point3;

#[derive(Parser)]
struct Cli {
    #[arg(long)]
    config: PathBuf,
    #[arg(long, default_value = "global-feed")]
    name: String,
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

fn main() -> Result<()> {
    init_logging();
    let cli = Cli::parse();
    let cfg = load_config_or_exit(&cli.config);
    let mut rt = ServiceRuntime::new(&cli.name, &cfg)?;
    let drones: Vec<u32> = cfg.drones.iter().map(|d| d.id).collect();
    let txs: Vec<Sender<Tracks>> = drones
        .iter()
        .map(|&d| rt.fabric().sender(Topic::Tracks(d)))
        .collect::<Result<_, _>>()?;
    let rx: Receiver<GlobalTracks> = rt.fabric().receiver(Topic::GlobalTracks)?;
    let camera = CameraInfo::from_hfov(640, 360, 90f64.to_radians(), 57f64.to_radians());
    let mut seq = 0u64;
    let started = monotonic_ns();
    rt.run(
        &[rx.listener()],
        Some(Duration::from_millis(100)),
        |wake, _| {
            let mut out = std::io::stdout().lock();
            match wake {
                Wake::Input(_) => {
                    while let Ok(Some(s)) = rx.receive() {
                        let m = s.payload();
                        let mut c: Vec<String> = m
                            .tracks
                            .iter()
                            .flat_map(|t| t.contributors.iter())
                            .map(|c| format!("{}:{}", c.drone, c.track_id))
                            .collect();
                        c.sort();
                        let _ = writeln!(
                            out,
                            "global step={} count={} drones={:#b} tracks={} contributors={}",
                            m.step,
                            m.count,
                            m.drones_mask,
                            m.tracks.len(),
                            c.join(",")
                        );
                    }
                }
                Wake::Tick => {
                    seq += 1;
                    let capture = monotonic_ns();
                    let t = (capture - started) as f64 * 1e-9;
                    for (k, &d) in drones.iter().enumerate() {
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
                        let _ = txs[k].publish(|slot| *slot = m);
                    }
                    if seq.is_multiple_of(10) {
                        let _ = writeln!(out, "sent {seq}");
                    }
                }
            }
            let _ = out.flush();
            Flow::Continue
        },
    )?;
    Ok(())
}
