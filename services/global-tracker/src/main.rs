//! `skyweave-global-tracker [--config FILE] [--name global-tracker]`: subscribes every
//! configured drone's `drone/{d}/targets`, forms timesteps from them and fuses each
//! (Algorithm 1, then SORT in world coordinates) through [`global_tracker::GlobalService`],
//! and publishes `global/tracks` with the live count (with `[global] appearance`, each
//! drone's `drone/{d}/track_embeddings` too). A drone that falls silent drops out of the
//! fusion after `[global] drone_timeout_ms` and is back with its next message.

use std::process::ExitCode;

use clap::Parser;
use global_tracker::{GlobalService, ServiceSettings, Step};
use ipc_types::{Stage, health::Counters, monotonic_ns, topic};
use runtime::{Error, Event, Flow, ServiceArgs, drain};

#[derive(Debug, Parser)]
#[command(name = "skyweave-global-tracker", about = "skyweave global tracker")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| serve(&cli))
}

fn serve(cli: &Cli) -> Result<(), Error> {
    let (cfg, mut rt) = runtime::start("global-tracker", &cli.service)?;
    let settings = ServiceSettings::from_config(&cfg).map_err(Error::cannot_start)?;
    let tx = rt.sender(topic::global_tracks())?;
    let rxs = (settings.drones.iter())
        .map(|&d| rt.receiver(topic::targets(d)))
        .collect::<Result<Vec<_>, _>>()?;
    let (g, n) = (&settings.global, rxs.len());
    let apps = (settings.drones.iter().filter(|_| g.appearance))
        .map(|&d| rt.receiver(topic::track_embeddings(d)))
        .collect::<Result<Vec<_>, _>>()?;
    tracing::info!(drones = ?settings.drones, global = ?g, "{n} drones' targets -> {}", tx.name());
    let mut core = GlobalService::new(settings, &mut rt.counters);
    // Loans the message in place, lets the step fill it, stamps the send and sends.
    let mut publish = |step: &Step, c: &mut Counters| match tx.loan() {
        Ok(mut out) => {
            let m = out.payload_mut();
            step.write(m, c);
            m.trace.stamp(Stage::GlobalSend, monotonic_ns());
            match tx.send(out) {
                Ok(_) => c.add_to("steps_out", 1),
                Err(e) => c.problem("send_failed", e),
            }
        }
        Err(e) => c.problem("send_failed", e),
    };
    // Inputs named by drone slot (the `[[drone]]`'s place in the config), then n + slot.
    let listeners = (rxs.iter().map(|r| r.listener())).chain(apps.iter().map(|r| r.listener()));
    let inputs: Vec<_> = listeners.enumerate().collect();
    let tick = Some(core.settings().tick());
    rt.run(&inputs, tick, |event: Event<usize>, rt| {
        match event {
            Event::Input(i) if i >= n => drain(&apps[i - n], rt, "appearance_in", |m| {
                core.on_track_embeddings(i - n, m)
            }),
            Event::Input(slot) => loop {
                let c = &mut rt.counters;
                match rxs[slot].receive() {
                    Ok(Some(s)) => {
                        let now = monotonic_ns();
                        if let Err(r) = core.on_targets(slot, s.payload(), now, c, &mut publish) {
                            c.problem(r.kind(), r);
                        }
                    }
                    Ok(None) => break,
                    Err(e) => break c.problem("receive_failed", e),
                }
            },
            Event::Tick => core.on_tick(monotonic_ns(), &mut rt.counters, &mut publish),
        }
        Flow::Continue
    })?;
    Ok(())
}
