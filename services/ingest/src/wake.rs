//! Waking the event loop from GStreamer's threads (a module of the binary): an iceoryx2 event
//! service of this unit's own, whose listener the loop waits on like any input. Its notifier
//! lives on a small thread of its own (iceoryx2's `ipc` ports stay on the thread that made
//! them); the pipelines' callbacks only post to that thread.

use std::sync::Arc;
use std::sync::mpsc;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use ipc_types::ports::iceoryx_config;
use runtime::{Error, ServiceRuntime};

/// The loop's side of the wake-up: a listener to wait on, and the waker to hand the pipelines.
pub struct Wake {
    pub listener: Listener<ipc::Service>,
    pub waker: ingest::video::Waker,
}

fn err(what: &str, e: impl std::fmt::Debug) -> Error {
    Error::cannot_start(format!("video wake-up ({what}): {e:?}"))
}

/// Opens `skyweave/ingest/{unit}/video-wake` and starts its notifier thread.
pub fn open(rt: &ServiceRuntime) -> Result<Wake, Error> {
    let name = format!("skyweave/ingest/{}/video-wake", rt.name());
    let service_name = ServiceName::new(&name).map_err(|e| err("name", e))?;
    let service = rt
        .fabric()
        .node()
        .service_builder(&service_name)
        .event()
        .max_listeners(2)
        .max_notifiers(2)
        .max_nodes(2)
        .open_or_create()
        .map_err(|e| err("service", e))?;
    let listener = service
        .listener_builder()
        .create()
        .map_err(|e| err("listener", e))?;
    let (tx, rx) = mpsc::sync_channel::<()>(1);
    let node_name = format!("{}-video-wake", rt.name());
    let (ready_tx, ready_rx) = mpsc::channel::<Result<(), String>>();
    std::thread::Builder::new()
        .name("video-wake".into())
        .spawn(move || {
            let notifier = (|| {
                let node = NodeBuilder::new()
                    .name(&NodeName::new(&node_name).map_err(|e| format!("{e:?}"))?)
                    .config(&iceoryx_config())
                    .create::<ipc::Service>()
                    .map_err(|e| format!("node: {e:?}"))?;
                let service = node
                    .service_builder(&service_name)
                    .event()
                    .open()
                    .map_err(|e| format!("open: {e:?}"))?;
                let notifier = service
                    .notifier_builder()
                    .create()
                    .map_err(|e| format!("notifier: {e:?}"))?;
                Ok::<_, String>((node, service, notifier))
            })();
            let (_node, _service, notifier) = match notifier {
                Ok(n) => {
                    let _ = ready_tx.send(Ok(()));
                    n
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            // Ends when the last waker is dropped (the pipelines are gone).
            while rx.recv().is_ok() {
                if let Err(e) = notifier.notify() {
                    tracing::debug!("video wake-up notify failed: {e:?}");
                }
            }
        })
        .map_err(|e| err("thread", e))?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(err("notifier", e)),
        Err(e) => return Err(err("notifier thread", e)),
    }
    // A full channel means a wake-up is already pending: nothing is lost by not adding one.
    let waker: ingest::video::Waker = Arc::new(move || {
        let _ = tx.try_send(());
    });
    Ok(Wake { listener, waker })
}
