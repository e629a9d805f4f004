//! `skyweave-sim-camera`: the config's simulated drones as RTP/H.264 cameras on UDP (one
//! port a drone), their poses on `drone/{d}/pose`, guidance commands applied, sim truth.

use std::process::ExitCode;

use clap::Parser;
use ingest::modes;
use ipc_types::{DeploymentConfig, monotonic_ns, topic};
use runtime::{Error, Event, Flow, ServiceArgs, ServiceRuntime};
use sim::{SimConfig, Simulator};
use sim_camera::codec::EncoderSettings;
use sim_camera::rtp::{RtpSender, Sent};

#[derive(Parser)]
#[command(
    name = "skyweave-sim-camera",
    about = "the simulated drones as RTP/H.264 cameras"
)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Where the streams go.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// One UDP port a drone, in [[drone]] order (RTP; its sender reports go to each + 1).
    #[arg(long, value_delimiter = ',', default_value = "5600,5602,5604,5606")]
    ports: Vec<u16>,
    /// x264enc's target bitrate per stream, kbit/s.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u32).range(50..=100_000))]
    bitrate_kbps: u32,
    /// A key frame at least every this many frames.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=600))]
    key_int: u32,
    /// Stop after this many steps (0 = run until stopped).
    #[arg(long, default_value_t = 0)]
    max_steps: u64,
    /// Print each frame's capture time (`capture drone=D ns=CLOCK_MONOTONIC`) on stdout: the
    /// truth a receiver's capture times are checked against.
    #[arg(long)]
    print_captures: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("sim-camera", &args.service)?;
        let path = args.service.config.display();
        let world: SimConfig = cfg.section().map_err(Error::cannot_start)?;
        let mut sim = Simulator::with_settings(&cfg, &world)
            .map_err(|e| Error::cannot_start(format!("{path}: {e}")))?;
        let to = sim_camera::destinations(&args.host, &args.ports, sim.drone_count())
            .map_err(Error::cannot_start)?;
        let settings = EncoderSettings {
            bitrate_kbps: args.bitrate_kbps,
            key_int: args.key_int,
            ..EncoderSettings::default()
        };
        let rate = cfg.fabric.rate_hz;
        let mut streams = (0..sim.drone_count())
            .zip(to)
            .map(|(i, d)| {
                let c = sim.camera(i);
                RtpSender::new((c.width, c.height), rate, &settings, d, i)
                    .map_err(|e| Error::cannot_start(format!("drone {}: {e}", sim.drone_id(i))))
            })
            .collect::<Result<Vec<_>, _>>()?;
        run(
            &cfg,
            &mut sim,
            &mut streams,
            &mut rt,
            (args.max_steps, args.print_captures),
        )
    })
}

fn run(
    cfg: &DeploymentConfig,
    sim: &mut Simulator,
    streams: &mut [RtpSender],
    rt: &mut ServiceRuntime,
    (max_steps, print_captures): (u64, bool),
) -> Result<(), Error> {
    let ids: Vec<u32> = (0..sim.drone_count()).map(|i| sim.drone_id(i)).collect();
    let poses = ids
        .iter()
        .map(|&d| rt.sender(topic::pose(d)))
        .collect::<Result<Vec<_>, _>>()?;
    let commands = ids
        .iter()
        .map(|&d| rt.receiver(topic::command(d)))
        .collect::<Result<Vec<_>, _>>()?;
    let truth = rt.sender(topic::sim_truth())?;
    modes::register(&mut rt.counters);
    rt.counters.register_all(&[
        "poses_sent",
        "encoder_behind",
        "bytes_sent",
        "stream_problems",
    ]);
    let inputs: Vec<_> = commands
        .iter()
        .enumerate()
        .map(|(i, c)| (i, c.listener()))
        .collect();
    let (dt, mut steps) = (1.0 / cfg.fabric.rate_hz, 0u64);
    let tick = std::time::Duration::from_secs_f64(dt);
    rt.run(&inputs, Some(tick), |event, rt| {
        if let Event::Input(i) = event {
            while let Ok(Some(s)) = commands[i].receive() {
                modes::apply_command(sim, i, s.payload(), &mut rt.counters);
            }
            return Flow::Continue;
        }
        sim.step(dt);
        let started = monotonic_ns();
        for (i, stream) in streams.iter_mut().enumerate() {
            let capture = monotonic_ns();
            let pose = sim_camera::drone_pose(sim, i, capture);
            match poses[i].publish(|p| *p = pose) {
                Ok(_) => rt.counters.add_to("poses_sent", 1),
                Err(e) => rt.counters.problem("pose_send_failed", e),
            }
            let w = sim.camera(i).width as usize;
            match stream.send(capture, |px| sim.render_into(i, px, w * 3)) {
                Ok(Ok(Sent::Queued)) => {
                    rt.counters.add_to("frames_sent", 1);
                    if print_captures {
                        println!("capture drone={} ns={capture}", ids[i]);
                    }
                }
                Ok(Ok(Sent::EncoderBehind)) => rt.counters.add_to("encoder_behind", 1),
                Ok(Err(e)) => rt
                    .counters
                    .problem("render_failed", format!("drone {}: {e}", ids[i])),
                Err(e) => rt
                    .counters
                    .problem("stream_problems", format!("drone {}: {e}", ids[i])),
            }
            // The sender report maps this frame's RTP time to its capture time.
            match stream.report(capture) {
                Ok(true) => rt.counters.add_to("reports_sent", 1),
                Ok(false) => {}
                Err(e) => rt
                    .counters
                    .problem("report_send_failed", format!("drone {}: {e}", ids[i])),
            }
            for p in stream.problems() {
                rt.counters
                    .problem("stream_problems", format!("drone {}: {p}", ids[i]));
            }
        }
        rt.counters
            .set_to("render_us", (monotonic_ns() - started) / 1000);
        rt.counters.set_to(
            "bytes_sent",
            streams.iter().map(RtpSender::bytes_sent).sum(),
        );
        if let Err(e) = truth.publish(|t| {
            sim.fill_truth(t);
            t.capture_ns = started;
        }) {
            rt.counters.problem("truth_send_failed", e);
        }
        rt.counters.add_to("steps", 1);
        steps += 1;
        if max_steps > 0 && steps >= max_steps {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })?;
    // The run's totals, on stdout beside the readiness line (what a test or a script reads).
    println!(
        "{} done: {}",
        rt.name(),
        runtime::notify::status_line(&rt.counters)
    );
    Ok(())
}
