//! `skyweave-gateway [--config FILE] [--name gateway]`: bridges the `[gateway]` section's
//! `out` topics from the local fabric to Zenoh (`skyweave/<site>/...`) and its `in` topics
//! from the other sites to the local fabric, under the same names (see the crate's doc).
//! A drone id another reachable site owns too is refused at start (exit 2).

mod local;

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use gateway::frames::FrameOut;
use gateway::link::{self, Link, SiteEvent};
use gateway::sites::Sites;
use gateway::{COUNTERS, GatewayConfig};
use runtime::{Error, Event, Flow, ServiceArgs};

#[derive(Debug, Parser)]
#[command(
    name = "skyweave-gateway",
    about = "skyweave gateway: topics between hosts over Zenoh"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| serve(&cli))
}

fn serve(cli: &Cli) -> Result<(), Error> {
    let (cfg, mut rt) = runtime::start("gateway", &cli.service)?;
    let s: GatewayConfig = cfg.section().map_err(Error::cannot_start)?;
    let file = cli.service.config.display();
    if s.site.is_empty() {
        return Err(Error::cannot_start(format!(
            "{file}: gateway.site: name this site"
        )));
    }
    rt.counters.register_all(&COUNTERS);
    let own = s.own_drones(&cfg);
    let out = local::Outbound::open(&rt, &cfg, &s)?;
    let (link, incoming, events) = Link::open(&s, &own, out.keys())
        .map_err(|e| Error::cannot_start(format!("{}: {e}", rt.name())))?;
    let local = cfg.drones.iter().map(|d| d.id).collect();
    let mut sites = Sites::new(&s.site, own.clone(), local, s.from.clone());
    for ev in link::discover(&events, Duration::from_millis(s.discover_ms)) {
        match ev {
            SiteEvent::Joined(site, drones) => (sites.joined(&site, &drones))
                .map_err(|e| Error::cannot_start(format!("{file}: gateway: {e}")))?,
            SiteEvent::Left(site) => sites.left(&site),
        }
    }
    rt.counters.set_to("sites", sites.count() as u64);
    let inbound = local::Inbound::spawn(&cfg, &s, rt.name(), sites, incoming, events)?;
    tracing::info!(site = s.site, ?own, out = ?out.keys(), r#in = ?s.inbound, "bridging");
    let (mut frames, mut health) = (FrameOut::new(&s), local::HealthOut::default());
    let tick = Duration::from_millis(cfg.fabric.health_interval_ms);
    let inputs = out.inputs();
    rt.run(&inputs, Some(tick), |event, rt| {
        match event {
            Event::Input(slot) => out.drain(slot, &link, &mut rt.counters, &mut frames),
            Event::Tick => {
                health.tick(&out, &link, rt);
                inbound.tally_into(&mut rt.counters);
                link.count(&mut rt.counters);
            }
        }
        Flow::Continue
    })?;
    inbound.join();
    if !link.close_within(Duration::from_secs(2)) {
        tracing::warn!("the zenoh session did not close within 2 s; exiting without it");
    }
    Ok(())
}
