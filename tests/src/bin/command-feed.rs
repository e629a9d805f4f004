//! A scripted guidance for the MAVLink bridge's process tests: publishes the `--command`s on
//! `drone/{D}/command` in turn, one every `--period-ms` (round and round, as guidance
//! streams), and prints what comes back:
//!
//! - `ready` once a command subscriber (the bridge) is connected;
//! - `pose drone=D valid=V x=.. y=.. z=.. roll=.. pitch=.. yaw=.. vx=.. vy=.. vz=..
//!   lat=.. lon=.. alt=.. rel_alt=.. boot_ms=.. system=..` for each `drone/{D}/pose`;
//! - `health pid=P beat=N NAME=VALUE ...` for each heartbeat of `--health UNIT`.
//!
//! With `--pose x,y,z,roll,pitch,yaw` it publishes that `drone/{D}/pose` every period
//! instead of commands (a stand-in bridge for ingest's tests).

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use clap::Parser;
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{Flow, ServiceRuntime, init_logging, load_config_or_exit};
use ipc_types::*;

#[derive(Parser)]
struct Cli {
    #[arg(long)]
    config: PathBuf,
    #[arg(long, default_value_t = 0)]
    drone: u32,
    /// `vx,vy,vz,yaw_rate,MODE` (ENU m/s, rad/s CCW; MODE hold, follow, search or a number).
    #[arg(long, value_parser = command)]
    command: Vec<[f64; 5]>,
    /// Publish this pose (`x,y,z,roll,pitch,yaw`) instead of commands.
    #[arg(long, value_parser = pose)]
    pose: Option<Pose>,
    #[arg(long, default_value_t = 50)]
    period_ms: u64,
    /// Print the heartbeats of this unit.
    #[arg(long)]
    health: Option<String>,
    #[arg(long, default_value = "command-feed")]
    name: String,
}

fn numbers(s: &str) -> Vec<Result<f64, String>> {
    s.split(',')
        .map(|v| v.trim().parse::<f64>().map_err(|e| format!("{v:?}: {e}")))
        .collect()
}

fn command(s: &str) -> Result<[f64; 5], String> {
    let parts: Vec<&str> = s.split(',').collect();
    let [vx, vy, vz, yr, mode] = parts[..] else {
        return Err("want vx,vy,vz,yaw_rate,MODE".into());
    };
    let mode = match mode {
        "hold" => GuidanceMode::Hold as u32 as f64,
        "follow" => GuidanceMode::Follow as u32 as f64,
        "search" => GuidanceMode::Search as u32 as f64,
        n => n.parse::<f64>().map_err(|e| format!("mode {n:?}: {e}"))?,
    };
    let v = numbers(&[vx, vy, vz, yr].join(","))
        .into_iter()
        .collect::<Result<Vec<_>, _>>()?;
    Ok([v[0], v[1], v[2], v[3], mode])
}

fn pose(s: &str) -> Result<Pose, String> {
    let v = numbers(s).into_iter().collect::<Result<Vec<_>, _>>()?;
    let [x, y, z, roll, pitch, yaw] = v[..] else {
        return Err("want x,y,z,roll,pitch,yaw".into());
    };
    Ok(Pose {
        x,
        y,
        z,
        roll,
        pitch,
        yaw,
    })
}

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

fn pose_line(p: &DronePose) -> String {
    format!(
        "pose drone={} valid={} x={} y={} z={} roll={} pitch={} yaw={} vx={} vy={} vz={} \
         lat={} lon={} alt={} rel_alt={} boot_ms={} system={}",
        p.drone,
        p.valid,
        p.pose.x,
        p.pose.y,
        p.pose.z,
        p.pose.roll,
        p.pose.pitch,
        p.pose.yaw,
        p.vx,
        p.vy,
        p.vz,
        p.lat_deg,
        p.lon_deg,
        p.alt_m,
        p.rel_alt_m,
        p.boot_ms,
        p.system_id
    )
}

fn main() -> Result<()> {
    init_logging();
    let cli = Cli::parse();
    if cli.command.is_empty() && cli.pose.is_none() {
        bail!("give --command (one or more) or --pose");
    }
    let cfg = load_config_or_exit(&cli.config);
    let mut rt = ServiceRuntime::new(&cli.name, &cfg)?;
    let d = cli.drone;
    let cmd_tx: Sender<GuidanceCommand> = rt.fabric().sender(Topic::Command(d))?;
    let pose_tx: Option<Sender<DronePose>> = match cli.pose {
        Some(_) => Some(rt.fabric().sender(Topic::Pose(d))?),
        None => None,
    };
    let pose_rx: Option<Receiver<DronePose>> = match cli.pose {
        Some(_) => None,
        None => Some(rt.fabric().receiver(Topic::Pose(d))?),
    };
    let health_rx: Option<Receiver<Health>> = match &cli.health {
        Some(unit) => Some(rt.fabric().health_receiver(unit)?),
        None => None,
    };
    let mut listeners = Vec::new();
    if let Some(r) = &pose_rx {
        listeners.push(r.listener());
    }
    if let Some(h) = &health_rx {
        listeners.push(h.listener());
    }
    let mut ready = false;
    let mut next = 0usize;
    let mut seq = 0u64;
    let mut last_beat = 0u64;
    let mut failure = None;
    rt.run(
        &listeners,
        Some(Duration::from_millis(cli.period_ms)),
        |wake, _| {
            if let Some(r) = &pose_rx {
                while let Ok(Some(s)) = r.receive() {
                    say(&pose_line(s.payload()));
                }
            }
            if let Some(h) = &health_rx {
                while let Ok(Some(s)) = h.receive() {
                    let h = s.payload();
                    if h.heartbeat != last_beat {
                        last_beat = h.heartbeat;
                        let kv: Vec<String> = h
                            .counters
                            .iter()
                            .map(|c| format!("{}={}", c.name.as_str(), c.value))
                            .collect();
                        say(&format!(
                            "health pid={} beat={} {}",
                            h.pid,
                            h.heartbeat,
                            kv.join(" ")
                        ));
                    }
                }
            }
            if wake != ipc_types::runtime::Wake::Tick {
                return Flow::Continue;
            }
            if let (Some(tx), Some(p)) = (&pose_tx, cli.pose) {
                let now = monotonic_ns();
                let r = tx.publish(|m| {
                    *m = DronePose {
                        drone: d,
                        valid: pose_valid::POSITION | pose_valid::ATTITUDE,
                        time_ns: now,
                        position_ns: now,
                        attitude_ns: now,
                        pose: p,
                        ..Default::default()
                    }
                });
                if let Err(e) = r {
                    failure = Some(e);
                    return Flow::Stop;
                }
                return Flow::Continue;
            }
            if !ready {
                if cmd_tx.subscribers() == 0 {
                    return Flow::Continue;
                }
                ready = true;
                say("ready");
            }
            let [vx, vy, vz, yaw_rate, mode] = cli.command[next % cli.command.len()];
            next += 1;
            seq += 1;
            let now = monotonic_ns();
            let r = cmd_tx.publish(|c| {
                c.origin.drone = d;
                c.origin.seq = seq;
                c.origin.capture_ns = now;
                c.trace.stamp(Stage::GuidanceSend, now);
                (c.vx, c.vy, c.vz, c.yaw_rate) = (vx, vy, vz, yaw_rate);
                c.mode = mode as u32;
            });
            if let Err(e) = r {
                failure = Some(e);
                return Flow::Stop;
            }
            Flow::Continue
        },
    )?;
    if let Some(e) = failure {
        return Err(e.into());
    }
    Ok(())
}
