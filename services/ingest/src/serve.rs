//! The live modes of `skyweave-ingest` (a module of the binary): ports and handlers.

use std::path::Path;

use ingest::images::ImageFolder;
use ingest::modes::{self, LivePose};
use ingest::{IngestConfig, Pacing};
use ipc_types::messages::Origin;
use ipc_types::{DeploymentConfig, monotonic_ns, topic};
use runtime::frames::{publish_frame, wait_for_consumers};
use runtime::{Error, Event, Flow, ServiceRuntime};
use sim::{SimConfig, Simulator};

/// The simulator (in the world of `world`, the `[sim]` section): a step per tick, every
/// drone's frame and the truth published, guidance commands applied as they come.
pub fn sim(
    path: &Path,
    cfg: &DeploymentConfig,
    world: &SimConfig,
    settings: &IngestConfig,
    rt: &mut ServiceRuntime,
) -> Result<(), Error> {
    let mut sim = Simulator::with_settings(cfg, world)
        .map_err(|e| Error::cannot_start(format!("{}: {e}", path.display())))?;
    let drones = 0..sim.drone_count();
    let senders = drones
        .clone()
        .map(|i| {
            let (_, (w, h)) = modes::sim_origin(&sim, i);
            rt.frame_sender(topic::frame(sim.drone_id(i)), w as usize * h as usize * 3)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let truth = rt.sender(topic::sim_truth())?;
    let commands = drones
        .map(|i| rt.receiver(topic::command(sim.drone_id(i))))
        .collect::<Result<Vec<_>, _>>()?;
    modes::register(&mut rt.counters);
    let inputs: Vec<_> = commands
        .iter()
        .enumerate()
        .map(|(i, c)| (i, c.listener()))
        .collect();
    let dt = 1.0 / cfg.fabric.rate_hz;
    let (pacing, max_steps) = (settings.pacing, settings.max_steps);
    let mut steps = 0u64;
    rt.run(
        &inputs,
        Some(settings.tick(cfg.fabric.rate_hz)),
        |event, rt| {
            if let Event::Input(i) = event {
                while let Ok(Some(s)) = commands[i].receive() {
                    modes::apply_command(&mut sim, i, s.payload(), &mut rt.counters);
                }
                return Flow::Continue;
            }
            if pacing == Pacing::Consumers && senders.iter().all(|s| s.subscribers() == 0) {
                return Flow::Continue;
            }
            sim.step(dt);
            let started = monotonic_ns();
            for (i, tx) in senders.iter().enumerate() {
                let (origin, (w, h)) = modes::sim_origin(&sim, i);
                publish_frame(tx, rt, origin, (w, h), "render_failed", |px| {
                    sim.render_into(i, px, w as usize * 3)?;
                    Ok::<_, sim::SimError>(sim.drone_pose(i))
                });
            }
            rt.counters
                .set_to("render_us", (monotonic_ns() - started) / 1000);
            if let Err(e) = truth.publish(|t| {
                sim.fill_truth(t);
                t.capture_ns = started;
            }) {
                rt.counters.problem("truth_send_failed", e);
            }
            end_of_step(rt, &senders, settings, &mut steps, max_steps)
        },
    )?;
    Ok(())
}

/// An image folder replayed as one drone's frames, with the autopilot's pose when fresh.
pub fn images(
    path: &Path,
    cfg: &DeploymentConfig,
    settings: &IngestConfig,
    rt: &mut ServiceRuntime,
) -> Result<(), Error> {
    let dir = settings.images_dir.clone().unwrap_or_default();
    let folder = ImageFolder::open(&dir, settings.images_pose_csv.as_deref())
        .map_err(|e| Error::cannot_start(format!("{}: ingest.images_dir: {e}", path.display())))?;
    let drone = settings.images_drone;
    let drone_cfg = cfg
        .drone(drone)
        .ok_or_else(|| Error::cannot_start("ingest.images_drone: no such drone"))?;
    let (w, h) = folder.frame_size();
    let camera = ipc_types::CameraInfo {
        width: w,
        height: h,
        ..cfg.camera_of(drone_cfg).info()
    };
    let senders = [rt.frame_sender(topic::frame(drone), w as usize * h as usize * 3)?];
    let pose_rx = rt.receiver(topic::pose(drone))?;
    rt.counters.register("pose_live");
    rt.counters.register("pose_stale");
    modes::register(&mut rt.counters);
    let mut live = LivePose::new(drone, settings.pose_max_age_ms);
    let (mut index, mut sent) = (0usize, 0u64);
    let tick = settings.tick(cfg.fabric.rate_hz);
    rt.run(&[((), pose_rx.listener())], Some(tick), |event, rt| {
        while let Ok(Some(s)) = pose_rx.receive() {
            live.offer(s.payload(), &mut rt.counters);
        }
        if event != Event::Tick {
            return Flow::Continue;
        }
        if index >= folder.len() {
            if !settings.images_loop {
                tracing::info!("end of {} after {sent} frames", dir.display());
                return Flow::Stop;
            }
            index = 0;
        }
        if settings.pacing == Pacing::Consumers && senders[0].subscribers() == 0 {
            return Flow::Continue;
        }
        let seq = sent + 1;
        let origin = Origin {
            drone,
            seq,
            camera,
            ..Origin::default()
        };
        let pose = live.current(&mut rt.counters);
        // A bad file is reported and skipped; the replay goes on.
        publish_frame(&senders[0], rt, origin, (w, h), "images_unreadable", |px| {
            folder
                .load_into(index, px, w as usize * 3)
                .map(|csv| pose.unwrap_or(csv))
        });
        index += 1;
        end_of_step(rt, &senders, settings, &mut sent, settings.max_steps)
    })?;
    Ok(())
}

/// Counts the step, waits for the consumers in consumer pacing, and stops after
/// `max_steps` (0 = never).
fn end_of_step(
    rt: &mut ServiceRuntime,
    senders: &[ipc_types::ports::FrameSender],
    settings: &IngestConfig,
    steps: &mut u64,
    max_steps: u64,
) -> Flow {
    rt.counters.add_to("steps", 1);
    *steps += 1;
    if settings.pacing == Pacing::Consumers {
        wait_for_consumers(senders, settings.consumer_timeout(), rt);
    }
    if max_steps > 0 && *steps >= max_steps {
        Flow::Stop
    } else {
        Flow::Continue
    }
}
