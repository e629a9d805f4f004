//! `skyweave-detector`: one process for every drone of the config. Gathers the newest frame of
//! each drone into a batch (full, or partial after `detector.batch_timeout_ms`), writes the
//! frames from shared memory into the model input, runs it, and publishes
//! `drone/{d}/detections` for each drone of the batch (see [`detector::service`]).

use std::process::ExitCode;

use clap::Parser;
use detector::{Detector, DetectorConfig};
use ipc_types::ports::{FrameReceiver, FrameSample};
use ipc_types::{monotonic_ns, topic};
use runtime::{Counters, Error, Event, Flow, ServiceArgs};

#[derive(Parser)]
#[command(
    name = "skyweave-detector",
    about = "skyweave batched detector: every drone's frames through one ONNX model"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| serve(&cli.service))
}

fn serve(args: &ServiceArgs) -> Result<(), Error> {
    let (cfg, mut rt) = runtime::start("detector", args)?;
    let settings = cfg
        .section::<DetectorConfig>()
        .map_err(Error::cannot_start)?;
    let mut det = Detector::open(&cfg, &settings, &mut rt.counters)
        .map_err(|e| Error::cannot_start(format!("{}: detector: {e}", args.config.display())))?;
    let frames = det.drones().map(|d| rt.frame_receiver(topic::frame(d)));
    let frames: Vec<_> = frames.collect::<Result<_, _>>()?;
    let senders = det.drones().map(|d| rt.sender(topic::detections(d)));
    let senders: Vec<_> = senders.collect::<Result<_, _>>()?;
    tracing::info!("detector: {det}");
    // Named by slot: input `i` is the frames of the batch's slot `i`.
    let inputs: Vec<_> = frames.iter().map(|f| f.listener()).enumerate().collect();
    rt.run(&inputs, Some(det.tick()), |event, rt| {
        if let Event::Input(i) = event {
            take_frames(i, &frames[i], &mut det, &mut rt.counters);
        }
        for out in det.step(monotonic_ns(), |s| s.payload(), &mut rt.counters) {
            let n = out.detections.len() as u64;
            match senders[out.slot].publish(|m| out.fill(m)) {
                Ok(_) => rt.counters.add_to("detections_out", n),
                Err(e) => rt.counters.problem("detections_send_failed", e),
            }
        }
        Flow::Continue
    })?;
    Ok(())
}

/// Takes slot `i`'s newest frame into the batch (the sample stays in shared memory). When the
/// pending frame and the queued ones exceed the samples a receiver may hold (a frame_buffer
/// above 1), the pending one is given up (stale) and the receiver tried again.
fn take_frames(i: usize, rx: &FrameReceiver, det: &mut Detector<FrameSample>, c: &mut Counters) {
    let Ok(latest) = rx.latest().or_else(|e| {
        c.problem("frames_receive_failed", &e);
        det.give_up(i, c);
        rx.latest()
    }) else {
        return;
    };
    let frame = latest.frame.map(|s| (*s.user_header(), s));
    let stale = latest.skipped_stale + latest.missed;
    det.offer(i, stale, &latest.invalid, frame, monotonic_ns(), c);
}
