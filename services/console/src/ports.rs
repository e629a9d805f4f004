//! The console's ports: the receivers of every input, and the thread that publishes the
//! pages' selections.

use std::collections::HashMap;
use std::sync::mpsc::Receiver;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use ipc_types::DeploymentConfig;
use ipc_types::config::FabricConfig;
use ipc_types::messages::{
    GlobalTracks, GuidanceCommand, Health, TargetSelection, Targets, Tracks,
};
use ipc_types::ports::{Fabric, FrameReceiver, Receiver as Rx};
use ipc_types::{monotonic_ns, topic};
use runtime::{Error, ServiceArgs, ServiceRuntime};
use skyweave_console::security::Access;
use skyweave_console::{Console, FrameUse, SelectRequest};
use skyweave_console::{ConsoleConfig, bind};
use std::net::TcpListener;

/// What woke the console: an input of drone number `i`, the global tracks, or the health of
/// unit number `i`.
#[derive(Clone, Copy)]
pub enum Input {
    Frame(usize),
    Tracks(usize),
    Targets(usize),
    Command(usize),
    Select(usize),
    Global,
    Health(usize),
}

/// The `[console]` section, the ground plane of `[localizer]`, and the page's address bound
/// (with the token it needs): what the console cannot start without.
pub fn settings(
    cfg: &DeploymentConfig,
    args: &ServiceArgs,
) -> Result<(ConsoleConfig, f64, (TcpListener, Access)), Error> {
    let s: ConsoleConfig = cfg.section().map_err(Error::cannot_start)?;
    let ground = cfg
        .section::<localizer::Settings>()
        .map_err(Error::cannot_start)?;
    let web = bind(&s, &args.config.display().to_string()).map_err(Error::cannot_start)?;
    Ok((s, ground.ground_z, web))
}

/// Every receiver of the console, one per drone (in `[[drone]]` order) or per unit.
pub struct Ports {
    pub frames: Vec<FrameReceiver>,
    pub tracks: Vec<Rx<Tracks>>,
    pub targets: Vec<Rx<Targets>>,
    pub commands: Vec<Rx<GuidanceCommand>>,
    pub selects: Vec<Rx<TargetSelection>>,
    pub global: Rx<GlobalTracks>,
    pub health: Vec<Rx<Health>>,
}

impl Ports {
    /// Every listener with the input it stands for.
    pub fn inputs(&self) -> Vec<(Input, &Listener<ipc::Service>)> {
        let mut v = vec![(Input::Global, self.global.listener())];
        for i in 0..self.frames.len() {
            v.push((Input::Frame(i), self.frames[i].listener()));
            v.push((Input::Tracks(i), self.tracks[i].listener()));
            v.push((Input::Targets(i), self.targets[i].listener()));
            v.push((Input::Command(i), self.commands[i].listener()));
            v.push((Input::Select(i), self.selects[i].listener()));
        }
        let health = self.health.iter().enumerate();
        v.extend(health.map(|(i, h)| (Input::Health(i), h.listener())));
        v
    }

    pub fn open(rt: &ServiceRuntime, ids: &[u32], units: &[String]) -> Result<Self, Error> {
        let each = |f: &dyn Fn(u32) -> Result<_, Error>| {
            ids.iter().map(|&d| f(d)).collect::<Result<Vec<_>, _>>()
        };
        let open = |e| Error::cannot_start(format!("{}: {e}", rt.name()));
        Ok(Self {
            frames: ids
                .iter()
                .map(|&d| rt.frame_receiver(topic::frame(d)))
                .collect::<Result<_, _>>()?,
            tracks: each(&|d| rt.receiver(topic::tracks(d)))?,
            targets: ids
                .iter()
                .map(|&d| rt.receiver(topic::targets(d)))
                .collect::<Result<_, _>>()?,
            commands: ids
                .iter()
                .map(|&d| rt.receiver(topic::command(d)))
                .collect::<Result<_, _>>()?,
            selects: ids
                .iter()
                .map(|&d| rt.receiver(topic::select(d)))
                .collect::<Result<_, _>>()?,
            global: rt.receiver(topic::global_tracks())?,
            health: units
                .iter()
                .map(|u| rt.fabric().health_receiver(u).map_err(open))
                .collect::<Result<_, _>>()?,
        })
    }
}

/// The thread that publishes the pages' selections, on a node of its own (iceoryx2 ports
/// stay on the thread that made them); it ends when the console closes its selections.
pub fn selections(
    fabric: FabricConfig,
    node: String,
    ids: Vec<u32>,
    asks: Receiver<SelectRequest>,
) -> Result<std::thread::JoinHandle<()>, Error> {
    let (ready, opened) = std::sync::mpsc::sync_channel(1);
    let h = std::thread::Builder::new().name("console-select".into()).spawn(move || {
        let ports = Fabric::new(&node, &fabric).and_then(|f| {
            let tx = ids.iter().map(|&d| Ok((d, f.sender(topic::select(d))?))).collect::<Result<HashMap<_, _>, _>>()?;
            Ok((f, tx))
        });
        let (_fabric, tx) = match ports {
            Ok(p) => p,
            Err(e) => return drop(ready.send(Err(format!("{node}: {e}")))),
        };
        let _ = ready.send(Ok(()));
        for a in asks {
            let r = tx.get(&a.drone).map(|s| s.publish(|m| {
                m.drone = a.drone;
                m.track_id = a.track;
                m.time_ns = monotonic_ns();
            }));
            if let Some(Err(e)) = r {
                tracing::warn!(client = %a.client, drone = a.drone, "selection not published: {e}");
            }
        }
    }).map_err(Error::cannot_start)?;
    opened
        .recv()
        .map_err(Error::cannot_start)?
        .map_err(Error::cannot_start)?;
    Ok(h)
}

/// The newest frame of drone number `i` to the console (older queued ones skipped), every
/// skipped, missed, refused and previewed frame counted.
pub fn frame(c: &mut Console, i: usize, rx: &FrameReceiver, rt: &mut ServiceRuntime) {
    let l = match rx.latest() {
        Ok(l) => l,
        Err(e) => return rt.counters.problem("receive_failed", e),
    };
    rt.counters.add_to("frames_skipped", l.skipped_stale);
    rt.counters.add_to("frames_missed", l.missed);
    for e in &l.invalid {
        rt.counters.problem("invalid_frame", e);
    }
    match l
        .frame
        .map(|f| c.frame(i, f.user_header(), f.payload(), monotonic_ns()))
    {
        Some(Ok(FrameUse::Previewed)) => rt.counters.add_to("previews", 1),
        Some(Ok(FrameUse::Dropped)) => rt.counters.add_to("previews_dropped", 1),
        Some(Err(e)) => rt.counters.problem("preview_failed", e),
        _ => {}
    }
}
