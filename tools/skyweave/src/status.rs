//! `skyweave status`: the fabric's live and dead nodes, and each service's latest health.

use std::time::{Duration, Instant};

use anyhow::Result;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use ipc_types::ports::{Fabric, iceoryx_config};
use ipc_types::{DeploymentConfig, Health, monotonic_ns};

/// One node as iceoryx2 lists it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NodeEntry {
    pub name: String,
    pub pid: Option<i32>,
    pub state: &'static str,
}

pub fn list_nodes() -> Result<Vec<NodeEntry>> {
    let mut out = Vec::new();
    Node::<ipc::Service>::list(&iceoryx_config(), |state| {
        fn seen(v: &impl NodeView, state: &'static str) -> NodeEntry {
            NodeEntry {
                name: v
                    .details()
                    .as_ref()
                    .map(|d| d.name().to_string())
                    .unwrap_or_default(),
                pid: v.id().pid::<ipc::Service>().ok().map(|p| p.value()),
                state,
            }
        }
        let unknown = |state| NodeEntry {
            name: String::new(),
            pid: None,
            state,
        };
        let entry = match &state {
            NodeState::Alive(v) => seen(v, "alive"),
            NodeState::Dead(v) => seen(v, "dead"),
            NodeState::Inaccessible(_) => unknown("inaccessible"),
            NodeState::Undefined(_) => unknown("undefined"),
        };
        out.push(entry);
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list iceoryx2 nodes: {e:?}"))?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// Unit names that have a health topic in the fabric now.
pub fn health_services() -> Result<Vec<String>> {
    Ok(ipc_types::ports::health_units()?)
}

/// The latest health of each unit, waiting up to `timeout` for a heartbeat.
pub fn read_health(
    fabric: &Fabric,
    units: &[String],
    timeout: Duration,
) -> Vec<(String, Option<Health>)> {
    let receivers: Vec<_> = units
        .iter()
        .map(|u| (u.clone(), fabric.health_receiver(u).ok()))
        .collect();
    let deadline = Instant::now() + timeout;
    let mut latest: Vec<Option<Health>> = vec![None; units.len()];
    while Instant::now() < deadline && latest.iter().any(|h| h.is_none()) {
        for (i, (_, r)) in receivers.iter().enumerate() {
            if let Some(r) = r {
                while let Ok(Some(s)) = r.receive() {
                    latest[i] = Some(*s.payload());
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    receivers.into_iter().map(|(u, _)| u).zip(latest).collect()
}

pub fn run(cfg: &DeploymentConfig) -> Result<()> {
    let nodes = list_nodes()?;
    println!("nodes:");
    for n in &nodes {
        if n.name.starts_with("skyweave-status") {
            continue;
        }
        let pid = n.pid.map(|p| p.to_string()).unwrap_or_else(|| "-".into());
        println!("  {:<24} pid {:<8} {}", n.name, pid, n.state);
    }
    let fabric = Fabric::new(
        &format!("skyweave-status-{}", std::process::id()),
        &cfg.fabric,
    )?;
    let units = health_services()?;
    let wait = Duration::from_millis(cfg.fabric.health_interval_ms * 3 / 2 + 100);
    println!("health:");
    for (unit, h) in read_health(&fabric, &units, wait) {
        match h {
            Some(h) => {
                let age_ms = monotonic_ns().saturating_sub(h.now_ns) as f64 / 1e6;
                let up_s = h.now_ns.saturating_sub(h.started_ns) as f64 / 1e9;
                println!(
                    "  {unit:<24} pid {:<8} up {up_s:.1} s, heartbeat {:.0} ms ago",
                    h.pid, age_ms
                );
                for c in h.counters.iter() {
                    println!("      {:<26} {}", c.name.as_str(), c.value);
                }
            }
            None => println!("  {unit:<24} no heartbeat (stopped?)"),
        }
    }
    Ok(())
}

/// Every unit's health topic, the fabric's services listed again every `rescan` (units come
/// and go), each drained on every poll: what `skyweave top` and `skyweave profile` read.
pub struct HealthWatch {
    rescan: Duration,
    /// A unit not to watch (the watcher's own).
    skip: Option<String>,
    receivers: Vec<(String, ipc_types::ports::Receiver<Health>)>,
    last_scan: Option<Instant>,
}

impl HealthWatch {
    pub fn new(rescan: Duration, skip: Option<&str>) -> Self {
        Self {
            rescan,
            skip: skip.map(str::to_string),
            receivers: Vec::new(),
            last_scan: None,
        }
    }

    /// Opens the health topics of units seen for the first time (when `rescan` has passed),
    /// then hands every heartbeat that arrived to `each(unit, health)`.
    pub fn poll(&mut self, fabric: &Fabric, mut each: impl FnMut(&str, &Health)) {
        if self.last_scan.is_none_or(|t| t.elapsed() >= self.rescan) {
            self.last_scan = Some(Instant::now());
            if let Ok(units) = health_services() {
                for u in units {
                    if self.skip.as_deref() == Some(u.as_str())
                        || self.receivers.iter().any(|(n, _)| *n == u)
                    {
                        continue;
                    }
                    if let Ok(r) = fabric.health_receiver(&u) {
                        self.receivers.push((u, r));
                    }
                }
            }
        }
        for (unit, r) in &self.receivers {
            while let Ok(Some(s)) = r.receive() {
                each(unit, s.payload());
            }
        }
    }
}
