//! The tracker service's process shell (what `main.rs` starts in service mode): its ports
//! and event loops around [`DroneTracker`], one per kind of preset.
//! - [`plain`] (sort, paper, byte): `drone/{d}/detections` and `drone/{d}/select` in,
//!   `drone/{d}/tracks` out, each frame relayed as it comes.
//! - [`deepsort`]: `drone/{d}/embeddings` in as well; each frame's detections wait for their
//!   embeddings ([`EmbeddingJoin`], at most `--embeddings-wait-ms`), and the tracks' appearance
//!   goes out beside the tracks on `drone/{d}/track_embeddings` (for the global tracker's
//!   `[global] appearance`).

use std::time::Duration;

use ipc_types::messages::{TrackEmbeddings, Tracks};
use ipc_types::ports::Sender;
use ipc_types::{Stage, monotonic_ns, topic};
use runtime::{Error, Event, Flow, ServiceRuntime, drain, relay};

use crate::appearance::{EmbeddingJoin, Missing, Ready};
use crate::service::{DroneTracker, FollowMode};

/// Service mode's options (flattened into the binary's command line).
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Service mode: whom to follow while the operator selected nobody: first (the oldest
    /// confirmed track) or none.
    #[arg(long, default_value = "first")]
    pub follow: FollowMode,
    /// Service mode, deepsort: how long after its capture a frame's detections wait for its
    /// embeddings before it is tracked without them (motion and IoU only, counted).
    #[arg(long, value_name = "MS", default_value_t = 100)]
    pub embeddings_wait_ms: u64,
}

#[derive(Clone, Copy)]
enum Input {
    Detections,
    Select,
    Embeddings,
}

/// Tracks drone `drone`'s detections frame by frame with `core` (a preset without
/// appearance) until the runtime stops.
pub fn plain(rt: &mut ServiceRuntime, mut core: DroneTracker, drone: u32) -> Result<(), Error> {
    let tx = rt.sender(topic::tracks(drone))?;
    let det = rt.receiver(topic::detections(drone))?;
    let sel = rt.receiver(topic::select(drone))?;
    rt.counters.register("selections");
    let (preset, follow) = (core.settings().preset.name(), core.settings().follow);
    tracing::info!(preset, ?follow, "{} -> {}", det.name(), tx.name());
    let inputs = [
        (Input::Detections, det.listener()),
        (Input::Select, sel.listener()),
    ];
    let stages = (Stage::TrackerRecv, Stage::TrackerSend);
    rt.run(&inputs, None, |_: Event<Input>, rt| {
        // Selections first: one published before a frame applies to that frame.
        let step = |input: &_, msg: &mut _, rt: &mut ServiceRuntime| {
            drain(&sel, rt, "selections", |s| core.select(s));
            core.process(input, msg)
        };
        relay(rt, &det, &tx, stages, "tracks_out", step, |p, _, rt| {
            p.count(&mut rt.counters)
        });
        Flow::Continue
    })?;
    Ok(())
}

/// The `deepsort` preset: detections wait for their frame's embeddings ([`EmbeddingJoin`],
/// at most `wait`), then go through `core` as in [`plain`]; each frame's tracks' appearance
/// is published beside its tracks.
pub fn deepsort(
    rt: &mut ServiceRuntime,
    mut core: DroneTracker,
    drone: u32,
    wait: Duration,
) -> Result<(), Error> {
    let tx = rt.sender(topic::tracks(drone))?;
    let app = rt.sender(topic::track_embeddings(drone))?;
    let det = rt.receiver(topic::detections(drone))?;
    let emb = rt.receiver(topic::embeddings(drone))?;
    let sel = rt.receiver(topic::select(drone))?;
    rt.counters.register("selections");
    let wait = wait.max(Duration::from_millis(1));
    let mut join = EmbeddingJoin::new(wait.as_nanos() as u64);
    tracing::info!(
        preset = "deepsort",
        follow = ?core.settings().follow,
        embeddings_wait_ms = wait.as_millis() as u64,
        "{} + {} -> {} + {}",
        det.name(),
        emb.name(),
        tx.name(),
        app.name()
    );
    let inputs = [
        (Input::Detections, det.listener()),
        (Input::Embeddings, emb.listener()),
        (Input::Select, sel.listener()),
    ];
    for c in [
        "messages_in",
        "tracks_out",
        "frames_with_embeddings",
        "frames_no_embeddings",
        "embeddings_left_out",
        "embeddings_skipped",
        "embeddings_timeout",
        "appearance_out",
    ] {
        rt.counters.register(c);
    }
    // Frames whose embeddings never come leave at most a tick after their deadline.
    let tick = (wait / 10).clamp(Duration::from_millis(1), Duration::from_millis(10));
    rt.run(&inputs, Some(tick), |_: Event<Input>, rt| {
        drain(&sel, rt, "selections", |s| core.select(s));
        drain(&det, rt, "messages_in", |d| {
            join.push_detections(monotonic_ns(), d);
            Ok(())
        });
        drain(&emb, rt, "embeddings_in", |e| {
            join.push_embeddings(e);
            Ok(())
        });
        while let Some(ready) = join.pop_ready(monotonic_ns()) {
            track_one(&mut core, (&tx, &app), rt, ready);
        }
        Flow::Continue
    })?;
    Ok(())
}

/// One frame through the Deep SORT tracker: its tracks, then their appearance.
fn track_one(
    core: &mut DroneTracker,
    (tx, app): (&Sender<Tracks>, &Sender<TrackEmbeddings>),
    rt: &mut ServiceRuntime,
    ready: Ready,
) {
    // What the tracker gave up on, by why: the embedder left the frame out (said so, or
    // a later frame's came), the deadline from its capture passed, the queue was full.
    match &ready.embeddings {
        Ok(_) => rt.counters.add_to("frames_with_embeddings", 1),
        Err(why) => {
            rt.counters.add_to("frames_no_embeddings", 1);
            match why {
                Missing::LeftOut => rt.counters.add_to("embeddings_left_out", 1),
                Missing::Skipped => rt.counters.add_to("embeddings_skipped", 1),
                Missing::Timeout => rt.counters.add_to("embeddings_timeout", 1),
                Missing::Overflow => rt.counters.problem(
                    "embeddings_overflow",
                    "frames waited for embeddings beyond the queue; tracked without",
                ),
            }
        }
    }
    let mut out = match tx.loan() {
        Ok(o) => o,
        Err(e) => return rt.counters.problem("send_failed", e),
    };
    let msg = out.payload_mut();
    let emb = ready.embeddings.as_deref().ok();
    let p = match core.process_with(&ready.detections, emb, msg) {
        Ok(p) => p,
        Err(r) => return rt.counters.problem(r.kind(), r),
    };
    msg.trace.stamp(Stage::TrackerRecv, ready.received_ns);
    msg.trace.stamp(Stage::TrackerSend, monotonic_ns());
    // The appearance, from the tracks just written (same origin and trace).
    match app.loan() {
        Ok(mut a) => {
            if core.write_track_embeddings(msg, a.payload_mut()) {
                match app.send(a) {
                    Ok(_) => rt.counters.add_to("appearance_out", 1),
                    Err(e) => rt.counters.problem("send_failed", e),
                }
            }
        }
        Err(e) => rt.counters.problem("send_failed", e),
    }
    match tx.send(out) {
        Ok(_) => rt.counters.add_to("tracks_out", 1),
        Err(e) => rt.counters.problem("send_failed", e),
    }
    p.count(&mut rt.counters);
}
