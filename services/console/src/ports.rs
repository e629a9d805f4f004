//! The console's ports: the receivers of every input, and the thread that publishes the
//! pages' selections.

use std::collections::HashMap;
use std::sync::mpsc::Receiver;

use ipc_types::config::FabricConfig;
use ipc_types::messages::{
    GlobalTracks, GuidanceCommand, Health, TargetSelection, Targets, Tracks,
};
use ipc_types::ports::{Fabric, FrameReceiver, Receiver as Rx};
use ipc_types::{monotonic_ns, topic};
use runtime::{Error, ServiceRuntime};
use skyweave_console::SelectRequest;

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
