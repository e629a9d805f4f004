//! `skyweave-ingest`: publishes every drone's frames (simulated or from an image folder) and,
//! in simulation, the ground truth; applies guidance commands to the simulated drones.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use ingest::images::ImageFolder;
use ipc_types::config::{Pacing, SourceKind};
use ipc_types::ports::{FrameSender, Receiver, Sender};
use ipc_types::runtime::{
    Flow, ServiceRuntime, Wake, cannot_start, init_logging, load_config_or_exit,
};
use ipc_types::{
    DeploymentConfig, DronePose, GuidanceCommand, GuidanceMode, Origin, Pose, SimTruth, Stage,
    Topic, monotonic_ns,
};
use sim::Simulator;

#[derive(Parser)]
#[command(
    name = "skyweave-ingest",
    about = "skyweave frame source: simulator or image folder"
)]
struct Args {
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// Unit name (node name and health topic).
    #[arg(long, default_value = "ingest")]
    name: String,
    /// Render a dataset into DIR instead of publishing (images, YOLO labels, COCO JSON).
    #[arg(long, value_name = "DIR")]
    export_dataset: Option<PathBuf>,
    /// Steps to export.
    #[arg(long, default_value_t = 300)]
    steps: u64,
    /// Keep every n-th step when exporting.
    #[arg(long, default_value_t = 10)]
    every: u64,
    /// Override the config's `sim.seed`.
    #[arg(long)]
    seed: Option<u64>,
}

fn main() {
    init_logging();
    let args = Args::parse();
    let mut cfg = load_config_or_exit(&args.config);
    if let Some(seed) = args.seed {
        cfg.sim.seed = seed;
    }
    let result = if let Some(dir) = &args.export_dataset {
        sim::dataset::export_dataset(&cfg, dir, args.steps, args.every)
            .with_context(|| format!("exporting the dataset to {}", dir.display()))
            .map(|summary| tracing::info!("wrote {summary:?} to {}", dir.display()))
    } else {
        match cfg.ingest.source {
            SourceKind::Sim => run_sim(&args, &cfg),
            SourceKind::Images => run_images(&args, &cfg),
        }
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// Counters every ingest mode keeps.
struct Ids {
    steps: ipc_types::runtime::CounterId,
    frames_sent: ipc_types::runtime::CounterId,
    render_us: ipc_types::runtime::CounterId,
    no_consumer: ipc_types::runtime::CounterId,
    commands: ipc_types::runtime::CounterId,
    /// Capture of the frame a command reacts to -> the simulator applies it: the whole
    /// loop's latency (the last command's, microseconds).
    command_latency_us: ipc_types::runtime::CounterId,
}

fn register(rt: &mut ServiceRuntime) -> Ids {
    Ids {
        steps: rt.counters.register("steps"),
        frames_sent: rt.counters.register("frames_sent"),
        render_us: rt.counters.register("render_us"),
        no_consumer: rt.counters.register("consumer_timeouts"),
        commands: rt.counters.register("commands_applied"),
        command_latency_us: rt.counters.register("command_latency_us"),
    }
}

/// Publishes one frame: `write` fills the pixels in shared memory and gives the pose at
/// capture, or refuses (counted under `failed_kind`; the loan goes back unsent).
fn send_frame<E: std::fmt::Display>(
    tx: &FrameSender,
    rt: &mut ServiceRuntime,
    ids: &Ids,
    origin: Origin,
    (w, h): (u32, u32),
    failed_kind: &'static str,
    write: impl FnOnce(&mut [u8]) -> Result<Pose, E>,
) {
    let capture = monotonic_ns();
    let mut failed = None;
    let r = tx.publish_if(w as usize * h as usize * 3, |hdr, px| match write(px) {
        Ok(pose) => {
            hdr.set_rgb8(
                Origin {
                    capture_ns: capture,
                    pose,
                    ..origin
                },
                w,
                h,
            );
            hdr.trace.stamp(Stage::Capture, capture);
            hdr.trace.stamp(Stage::IngestSend, monotonic_ns());
            true
        }
        Err(e) => {
            failed = Some(e);
            false
        }
    });
    if let Some(e) = failed {
        rt.counters.problem(failed_kind, e);
    }
    match r {
        Ok(Some(_)) => rt.counters.inc(ids.frames_sent),
        Ok(None) => {}
        Err(e) => rt.counters.problem("frames_send_failed", e),
    }
}

/// In consumer pacing, waits until every connected frame receiver took the last frames.
fn wait_for_consumers(
    senders: &[FrameSender],
    timeout: Duration,
    rt: &mut ServiceRuntime,
    ids: &Ids,
) {
    for s in senders {
        let n = s.subscribers();
        if n == 0 {
            continue;
        }
        let got = s.wait_consumed(n, timeout);
        if got < n {
            rt.counters.inc(ids.no_consumer);
            tracing::warn!(
                frames = s.name(),
                subscribers = n,
                took = got,
                "a frame subscriber did not take the frame within {timeout:?}: going on without it"
            );
        }
    }
}

fn run_sim(args: &Args, cfg: &DeploymentConfig) -> Result<()> {
    let mut sim = Simulator::new(cfg)
        .unwrap_or_else(|e| cannot_start(format!("{}: {e}", args.config.display())));
    let mut rt = ServiceRuntime::new(&args.name, cfg)?;
    let senders: Vec<FrameSender> = (0..sim.drone_count())
        .map(|i| {
            let cam = sim.camera(i);
            let bytes = cam.width as usize * cam.height as usize * 3;
            rt.fabric().frame_sender(sim.drone_id(i), bytes)
        })
        .collect::<Result<_, _>>()?;
    let truth: Sender<SimTruth> = rt.fabric().sender(Topic::SimTruth)?;
    let commands: Vec<Receiver<GuidanceCommand>> = (0..sim.drone_count())
        .map(|i| rt.fabric().receiver(Topic::Command(sim.drone_id(i))))
        .collect::<Result<_, _>>()?;
    let ids = register(&mut rt);
    let dt = 1.0 / cfg.fabric.rate_hz;
    let pacing = cfg.ingest.pacing;
    let max_steps = cfg.ingest.max_steps;
    let consumer_timeout = Duration::from_millis(cfg.ingest.consumer_timeout_ms);
    let tick = match pacing {
        Pacing::Realtime => Duration::from_secs_f64(dt),
        // Paced by the consumers' acknowledgements; the tick only keeps the loop turning.
        Pacing::Consumers => Duration::from_millis(1),
    };
    let listeners: Vec<_> = commands.iter().map(|c| c.listener()).collect();
    let mut steps = 0u64;
    rt.run(&listeners, Some(tick), |wake, rt| {
        match wake {
            Wake::Input(i) => {
                while let Ok(Some(s)) = commands[i].receive() {
                    let c = s.payload();
                    let ok = [c.vx, c.vy, c.vz, c.yaw_rate].iter().all(|v| v.is_finite())
                        && GuidanceMode::from_wire(c.mode).is_some();
                    if !ok {
                        rt.counters.problem(
                            "commands_invalid",
                            format!("drone {}: {c:?}", sim.drone_id(i)),
                        );
                        continue;
                    }
                    let now = sim.sim_time();
                    match sim.apply_command(sim.drone_id(i), c.vx, c.vy, c.vz, c.yaw_rate, now) {
                        Ok(()) => {
                            rt.counters.inc(ids.commands);
                            // Hold commands sent without a frame carry no capture time.
                            if c.origin.capture_ns > 0 {
                                let age = monotonic_ns().saturating_sub(c.origin.capture_ns);
                                rt.counters.set(ids.command_latency_us, age / 1000);
                            }
                        }
                        Err(e) => rt.counters.problem("commands_invalid", e),
                    }
                }
            }
            Wake::Tick => {
                if pacing == Pacing::Consumers && senders.iter().all(|s| s.subscribers() == 0) {
                    return Flow::Continue;
                }
                sim.step(dt);
                let started = monotonic_ns();
                for (i, tx) in senders.iter().enumerate() {
                    let cam = sim.camera(i);
                    let (w, h) = (cam.width, cam.height);
                    let origin = Origin {
                        drone: sim.drone_id(i),
                        seq: sim.seq(),
                        camera: cam,
                        ..Origin::default()
                    };
                    send_frame(tx, rt, &ids, origin, (w, h), "render_failed", |px| {
                        sim.render_into(i, px, w as usize * 3)?;
                        Ok::<_, sim::SimError>(sim.drone_pose(i))
                    });
                }
                rt.counters
                    .set(ids.render_us, (monotonic_ns() - started) / 1000);
                if let Err(e) = truth.publish(|t| {
                    sim.fill_truth(t);
                    t.capture_ns = started;
                }) {
                    rt.counters.problem("truth_send_failed", e);
                }
                rt.counters.inc(ids.steps);
                steps += 1;
                if pacing == Pacing::Consumers {
                    wait_for_consumers(&senders, consumer_timeout, rt, &ids);
                }
                if max_steps > 0 && steps >= max_steps {
                    return Flow::Stop;
                }
            }
        }
        Flow::Continue
    })?;
    Ok(())
}

fn run_images(args: &Args, cfg: &DeploymentConfig) -> Result<()> {
    let dir = cfg.ingest.images_dir.clone().unwrap_or_default();
    let folder =
        ImageFolder::open(&dir, cfg.ingest.images_pose_csv.as_deref()).unwrap_or_else(|e| {
            cannot_start(format!("{}: ingest.images_dir: {e}", args.config.display()))
        });
    let drone_id = cfg.ingest.images_drone;
    let drone = cfg
        .drone(drone_id)
        .unwrap_or_else(|| cannot_start("ingest.images_drone: no such drone"));
    let mut cam = cfg.camera_of(drone).info();
    let (w, h) = folder.frame_size();
    cam.width = w;
    cam.height = h;
    let mut rt = ServiceRuntime::new(&args.name, cfg)?;
    let tx = rt
        .fabric()
        .frame_sender(drone_id, w as usize * h as usize * 3)?;
    // The autopilot's pose (MAVLink bridge), newer than `pose_max_age_ms`, replaces the CSV's.
    let pose_rx: Receiver<DronePose> = rt.fabric().receiver(Topic::Pose(drone_id))?;
    let pose_max_age_ns = cfg.ingest.pose_max_age_ms.saturating_mul(1_000_000);
    let pose_live = rt.counters.register("pose_live");
    let pose_stale = rt.counters.register("pose_stale");
    let mut live_pose: Option<DronePose> = None;
    let ids = register(&mut rt);
    let pacing = cfg.ingest.pacing;
    let tick = match pacing {
        Pacing::Realtime => Duration::from_secs_f64(1.0 / cfg.fabric.rate_hz),
        Pacing::Consumers => Duration::from_millis(1),
    };
    let (looping, max_steps) = (cfg.ingest.images_loop, cfg.ingest.max_steps);
    let consumer_timeout = Duration::from_millis(cfg.ingest.consumer_timeout_ms);
    let mut index = 0usize;
    let mut seq = 0u64;
    let senders = [tx];
    rt.run(&[pose_rx.listener()], Some(tick), |wake, rt| {
        while let Ok(Some(s)) = pose_rx.receive() {
            match s.payload() {
                p if p.drone == drone_id => live_pose = Some(*p),
                p => rt.counters.problem(
                    "pose_wrong_drone",
                    format_args!("pose of drone {} on {}", p.drone, Topic::Pose(drone_id)),
                ),
            }
        }
        if wake != Wake::Tick {
            return Flow::Continue;
        }
        if index >= folder.len() {
            if !looping {
                tracing::info!("end of {} after {seq} frames", dir.display());
                return Flow::Stop;
            }
            index = 0;
        }
        if pacing == Pacing::Consumers && senders[0].subscribers() == 0 {
            return Flow::Continue;
        }
        seq += 1;
        let origin = Origin {
            drone: drone_id,
            seq,
            camera: cam,
            ..Origin::default()
        };
        let live = live_pose
            .filter(|p| p.is_fresh(monotonic_ns(), pose_max_age_ns))
            .map(|p| p.pose);
        rt.counters.inc(if live.is_some() {
            pose_live
        } else {
            pose_stale
        });
        // A bad file is reported and skipped; the replay goes on.
        send_frame(
            &senders[0],
            rt,
            &ids,
            origin,
            (w, h),
            "images_unreadable",
            |px| {
                folder
                    .load_into(index, px, w as usize * 3)
                    .map(|csv_pose| live.unwrap_or(csv_pose))
            },
        );
        index += 1;
        rt.counters.inc(ids.steps);
        if pacing == Pacing::Consumers {
            wait_for_consumers(&senders, consumer_timeout, rt, &ids);
        }
        if max_steps > 0 && seq >= max_steps {
            return Flow::Stop;
        }
        Flow::Continue
    })?;
    Ok(())
}
