//! Feeder and listener for the global tracker's appearance test
//! (`tests/tests/global_appearance.rs`): every 100 ms it publishes `drone/0/targets` and
//! `drone/1/targets` of `tests/configs/global-appearance.toml`, as two localizers would:
//! drone 0 sees person A at (0, 0) and person B at (1, 0) (its tracks 1 and 2), drone 1
//! sees person C at (0, 1.2) (its track 1), whom drone 0 misses. Algorithm 1 puts all three
//! in one cluster and keeps drone 0's two, so C is taken for a duplicate of A - unless
//! appearance says otherwise. With `--embeddings` it also publishes each drone's
//! `drone/{d}/track_embeddings` (A, B and C each a different unit vector), as the `deepsort`
//! tracker would. It prints every `global/tracks` message it receives:
//!
//! `global step=S count=C tracks=N`. Ready (the runtime's line): `appearance-feed ready`.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ipc_types::messages::EMBEDDING_DIM;
use ipc_types::*;
use runtime::{Event, Flow, ServiceArgs};
use skyweave_tests::peer::say;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// Publish the tracks' appearance too.
    #[arg(long)]
    embeddings: bool,
}

#[derive(Clone, Copy)]
enum Input {
    GlobalTracks,
}

fn pose(drone: u32) -> Pose {
    let (x, y): (f64, f64) = [(15.0, 15.0), (-15.0, 15.0)][drone as usize % 2];
    Pose {
        x,
        y,
        z: 15.0,
        yaw: (-y).atan2(-x),
        ..Default::default()
    }
}

/// `(track id, x, y, person)` of what drone `d` sees.
fn seen(d: u32) -> &'static [(u64, f64, f64, usize)] {
    match d {
        0 => &[(1, 0.0, 0.0, 0), (2, 1.0, 0.0, 1)],
        _ => &[(1, 0.0, 1.2, 2)],
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| {
        let (_, mut rt) = runtime::start("appearance-feed", &cli.service)?;
        let targets = [rt.sender(topic::targets(0))?, rt.sender(topic::targets(1))?];
        let apps = [
            rt.sender(topic::track_embeddings(0))?,
            rt.sender(topic::track_embeddings(1))?,
        ];
        let rx = rt.receiver(topic::global_tracks())?;
        let mut seq = 0u64;
        let tick = Some(Duration::from_millis(100));
        rt.run(&[(Input::GlobalTracks, rx.listener())], tick, |event, _| {
            match event {
                Event::Input(Input::GlobalTracks) => {
                    while let Ok(Some(s)) = rx.receive() {
                        let m = s.payload();
                        say(&format!(
                            "global step={} count={} tracks={}",
                            m.step,
                            m.count,
                            m.tracks.len()
                        ));
                    }
                }
                Event::Tick => {
                    seq += 1;
                    let capture = monotonic_ns();
                    for d in 0..2u32 {
                        let origin = Origin {
                            drone: d,
                            _reserved: 0,
                            seq,
                            capture_ns: capture,
                            pose: pose(d),
                            camera: CameraInfo::from_hfov(
                                640,
                                360,
                                90f64.to_radians(),
                                57f64.to_radians(),
                            ),
                        };
                        if cli.embeddings {
                            let mut a = TrackEmbeddings {
                                origin,
                                ..Default::default()
                            };
                            for &(id, _, _, person) in seen(d) {
                                let mut v = [0.0f32; EMBEDDING_DIM];
                                v[person] = 1.0;
                                if let Some(e) = TrackEmbedding::quantise(id, &v) {
                                    a.tracks.push(e);
                                }
                            }
                            let _ = apps[d as usize].publish(|slot| *slot = a);
                        }
                        let mut m = Targets {
                            origin,
                            ..Default::default()
                        };
                        for &(id, x, y, _) in seen(d) {
                            m.targets.push(Target {
                                track_id: id,
                                x,
                                y,
                                cov: [0.01, 0.0, 0.0, 0.01],
                                track_state: TrackState::Confirmed as u32,
                                ..Default::default()
                            });
                        }
                        m.trace.stamp(Stage::LocalizerSend, monotonic_ns());
                        let _ = targets[d as usize].publish(|slot| *slot = m);
                    }
                }
            }
            Flow::Continue
        })?;
        Ok(())
    })
}
