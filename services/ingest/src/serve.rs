//! The live modes of `skyweave-ingest` (a module of the binary): ports and handlers.

use std::path::Path;

use ingest::images::ImageFolder;
use ingest::modes::{self, LivePose};
use ingest::pose_interp::PoseHistory;
use ingest::video::{self, Decoded, VideoSource};
use ingest::{IngestConfig, Pacing};
use ipc_types::messages::{Origin, Stage};
use ipc_types::ports::FrameSender;
use ipc_types::{CameraInfo, DeploymentConfig, monotonic_ns, topic};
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

/// What wakes the video source's loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum VideoInput {
    /// A pipeline has a frame or a bus message.
    Wake,
    /// Stream `i`'s drone has a new pose.
    Pose(usize),
}

/// Live video, a GStreamer pipeline per `[[ingest.video]]`: each decoded frame published as
/// its drone's, with the pose interpolated at its capture time (or flagged "no pose").
pub fn video(
    path: &Path,
    cfg: &DeploymentConfig,
    settings: &IngestConfig,
    rt: &mut ServiceRuntime,
) -> Result<(), Error> {
    video::init().map_err(|e| Error::cannot_start(format!("{}: {e}", path.display())))?;
    let mut cameras: Vec<CameraInfo> = Vec::new();
    for s in &settings.video {
        let d = cfg.drone(s.drone).ok_or_else(|| {
            Error::cannot_start(format!(
                "{}: ingest.video: no drone {}",
                path.display(),
                s.drone
            ))
        })?;
        cameras.push(cfg.camera_of(d).info());
    }
    let senders = settings
        .video
        .iter()
        .zip(&cameras)
        .map(|(s, c)| {
            rt.frame_sender(
                topic::frame(s.drone),
                c.width as usize * c.height as usize * 3,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let poses = settings
        .video
        .iter()
        .map(|s| rt.receiver(topic::pose(s.drone)))
        .collect::<Result<Vec<_>, _>>()?;
    let wake = crate::wake::open(rt)?;
    modes::register(&mut rt.counters);
    rt.counters
        .register_all(&["pose_interpolated", "no_pose", "pose_refused"]);
    let sizes: Vec<_> = cameras.iter().map(|c| (c.width, c.height)).collect();
    let mut source = VideoSource::start(
        &settings.video,
        &sizes,
        settings.stream_timeout_ms,
        wake.waker.clone(),
        monotonic_ns(),
        &mut rt.counters,
    )
    .map_err(|e| Error::cannot_start(format!("{}: {e}", path.display())))?;
    drop(wake.waker);
    let mut histories: Vec<_> = settings
        .video
        .iter()
        .map(|s| PoseHistory::new(s.drone))
        .collect();
    let mut seqs = vec![0u64; senders.len()];
    let max_age_ns = settings.pose_max_age_ms * 1_000_000;
    let mut inputs = vec![(VideoInput::Wake, &wake.listener)];
    inputs.extend(
        poses
            .iter()
            .enumerate()
            .map(|(i, p)| (VideoInput::Pose(i), p.listener())),
    );
    let tick = source.tick();
    let take_poses = |histories: &mut [PoseHistory], rt: &mut ServiceRuntime| {
        for (h, rx) in histories.iter_mut().zip(&poses) {
            while let Ok(Some(s)) = rx.receive() {
                if let Err(e) = h.offer(s.payload()) {
                    rt.counters.problem("pose_refused", e);
                }
            }
        }
    };
    rt.run(&inputs, Some(tick), |event, rt| {
        take_poses(&mut histories, rt);
        if let Event::Input(VideoInput::Pose(_)) = event {
            return Flow::Continue;
        }
        let now = monotonic_ns();
        source.service(now, &mut rt.counters);
        for i in 0..senders.len() {
            while let Some(frame) = source.next(i, monotonic_ns(), &mut rt.counters) {
                seqs[i] += 1;
                let origin = Origin {
                    drone: settings.video[i].drone,
                    seq: seqs[i],
                    camera: cameras[i],
                    ..Origin::default()
                };
                publish_video(&senders[i], rt, origin, &frame, &histories[i], max_age_ns);
            }
        }
        if source.all_ended() {
            tracing::info!("every video stream has ended");
            return Flow::Stop;
        }
        Flow::Continue
    })?;
    Ok(())
}

/// Publishes one decoded frame: capture time from the stream, the pose at that time from
/// `poses` (none within `max_age_ns`: flagged "no pose", counted as `no_pose`), the pixels
/// copied from the appsink's buffer into the loaned frame.
fn publish_video(
    tx: &FrameSender,
    rt: &mut ServiceRuntime,
    mut origin: Origin,
    frame: &Decoded,
    poses: &PoseHistory,
    max_age_ns: u64,
) {
    let (w, h) = (origin.camera.width, origin.camera.height);
    origin.capture_ns = frame.capture_ns;
    match poses.at(frame.capture_ns, max_age_ns) {
        Some(p) => {
            origin.pose = p;
            rt.counters.add_to("pose_interpolated", 1);
        }
        None => {
            origin.set_no_pose(true);
            rt.counters.add_to("no_pose", 1);
        }
    }
    let mut failed = None;
    let r = tx.publish_if(w as usize * h as usize * 3, |hdr, px| {
        match frame.write_into(px, (w, h)) {
            Ok(()) => {
                hdr.set_rgb8(origin, w, h);
                hdr.trace.stamp(Stage::Capture, frame.capture_ns);
                hdr.trace.stamp(Stage::IngestSend, monotonic_ns());
                true
            }
            Err(e) => {
                failed = Some(e);
                false
            }
        }
    });
    if let Some(e) = failed {
        rt.counters.problem(
            "frames_unwritable",
            format_args!("drone {}: {e}", origin.drone),
        );
    }
    match r {
        Ok(Some(_)) => rt.counters.add_to("frames_sent", 1),
        Ok(None) => {}
        Err(e) => rt.counters.problem("frames_send_failed", e),
    }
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
