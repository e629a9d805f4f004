//! Publishing frames, as every frame source does it (the simulator, image folders, video).

use std::fmt::Display;
use std::time::Duration;

use ipc_types::messages::{Origin, Stage};
use ipc_types::ports::FrameSender;
use ipc_types::{Pose, monotonic_ns};

use crate::service::ServiceRuntime;

/// Publishes one RGB8 frame of `w` x `h` on `tx`: `write` fills the pixels in shared memory
/// and gives the pose at capture, or refuses (counted under `failed_kind` with its reason;
/// the loan goes back unsent). The header gets `origin` with the capture time and pose, and
/// the capture and ingest-send stamps. Sent frames count as `frames_sent`.
pub fn publish_frame<E: Display>(
    tx: &FrameSender,
    rt: &mut ServiceRuntime,
    origin: Origin,
    (w, h): (u32, u32),
    failed_kind: &'static str,
    write: impl FnOnce(&mut [u8]) -> Result<Pose, E>,
) {
    let capture = monotonic_ns();
    let mut failed = None;
    let r = tx.publish_if(w as usize * h as usize * 3, |hdr, px| match write(px) {
        Ok(pose) => {
            let origin = Origin {
                capture_ns: capture,
                pose,
                ..origin
            };
            hdr.set_rgb8(origin, w, h);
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
        Ok(Some(_)) => rt.counters.add_to("frames_sent", 1),
        Ok(None) => {}
        Err(e) => rt.counters.problem("frames_send_failed", e),
    }
}

/// Consumer pacing: waits until every connected receiver of each sender took its last
/// frame, at most `timeout` each; one that did not is counted as `consumer_timeouts`,
/// logged, and not waited for again this step.
pub fn wait_for_consumers(senders: &[FrameSender], timeout: Duration, rt: &mut ServiceRuntime) {
    for s in senders {
        let n = s.subscribers();
        if n == 0 {
            continue;
        }
        let got = s.wait_consumed(n, timeout);
        if got < n {
            rt.counters.add_to("consumer_timeouts", 1);
            tracing::warn!(
                frames = s.name(),
                subscribers = n,
                took = got,
                "a frame subscriber did not take the frame within {timeout:?}: going on without it"
            );
        }
    }
}
