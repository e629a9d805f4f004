//! Prints what guidance publishes, for the guidance process tests: `ready` once its ports
//! are open, then one line per command,
//! `cmd D seq=S mode=hold|follow|search target=T v=vx,vy,vz yaw_rate=R x=X y=Y trace=ok|bad`
//! (`x`, `y`: the drone's position in the frame the command reacts to; `trace=ok`: the
//! guidance stages stamped in order, after the tracker's for a command that reacts to a
//! frame), and every 200 ms `health NAME pid=P k=v ...` for each `--health` unit heard.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use ipc_types::ports::Receiver;
use ipc_types::runtime::{Flow, ServiceRuntime, Wake, init_logging, load_config_or_exit};
use ipc_types::{GuidanceCommand, GuidanceMode, Health, Stage, Topic};

#[derive(Parser)]
struct Args {
    #[arg(long)]
    config: PathBuf,
    /// Health units to report (repeatable).
    #[arg(long)]
    health: Vec<String>,
    #[arg(long, default_value = "cmd-listen")]
    name: String,
}

fn line(c: &GuidanceCommand) -> String {
    let t = &c.trace;
    let send = t.get(Stage::GuidanceSend);
    let ok = if c.origin.seq == 0 {
        send.is_some()
    } else {
        matches!(
            (t.get(Stage::TrackerSend), t.get(Stage::GuidanceRecv), send),
            (Some(a), Some(b), Some(s)) if a <= b && b <= s
        )
    };
    let mode = match GuidanceMode::from_wire(c.mode) {
        Some(GuidanceMode::Hold) => "hold",
        Some(GuidanceMode::Follow) => "follow",
        Some(GuidanceMode::Search) => "search",
        None => "invalid",
    };
    format!(
        "cmd {} seq={} mode={mode} target={} v={:.3},{:.3},{:.3} yaw_rate={:.3} x={:.2} y={:.2} trace={}",
        c.origin.drone,
        c.origin.seq,
        c.target_id,
        c.vx,
        c.vy,
        c.vz,
        c.yaw_rate,
        c.origin.pose.x,
        c.origin.pose.y,
        if ok { "ok" } else { "bad" }
    )
}

fn main() -> Result<()> {
    init_logging();
    let args = Args::parse();
    let cfg = load_config_or_exit(&args.config);
    let mut rt = ServiceRuntime::new(&args.name, &cfg)?;
    let rx: Vec<Receiver<GuidanceCommand>> = cfg
        .drones
        .iter()
        .map(|d| rt.fabric().receiver(Topic::Command(d.id)))
        .collect::<Result<_, _>>()?;
    let health: Vec<(String, Receiver<Health>)> = args
        .health
        .iter()
        .map(|h| Ok((h.clone(), rt.fabric().health_receiver(h)?)))
        .collect::<Result<_, ipc_types::ports::PortError>>()?;
    let listeners: Vec<_> = rx.iter().map(|r| r.listener()).collect();
    let mut last: BTreeMap<String, Health> = BTreeMap::new();
    println!("ready");
    std::io::stdout().flush()?;
    rt.run(&listeners, Some(Duration::from_millis(200)), |wake, _| {
        let mut out = std::io::stdout().lock();
        match wake {
            Wake::Input(i) => {
                while let Ok(Some(s)) = rx[i].receive() {
                    let _ = writeln!(out, "{}", line(s.payload()));
                }
            }
            Wake::Tick => {
                for (name, r) in &health {
                    while let Ok(Some(s)) = r.receive() {
                        last.insert(name.clone(), *s.payload());
                    }
                }
                for (name, h) in &last {
                    let kv: Vec<String> = h
                        .counters
                        .iter()
                        .map(|c| format!("{}={}", c.name.as_str(), c.value))
                        .collect();
                    let _ = writeln!(out, "health {name} pid={} {}", h.pid, kv.join(" "));
                }
            }
        }
        let _ = out.flush();
        Flow::Continue
    })?;
    Ok(())
}
