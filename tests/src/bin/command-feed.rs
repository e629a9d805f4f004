//! A scripted guidance for the MAVLink bridge's process tests: publishes the `--command`s on
//! `drone/{D}/command` in turn, one every `--period-ms` (round and round, as guidance
//! streams), and prints what comes back:
//!
//! - `pose drone=D valid=V x=.. y=.. z=.. roll=.. pitch=.. yaw=.. vx=.. vy=.. vz=..
//!   lat=.. lon=.. alt=.. rel_alt=.. boot_ms=.. system=..` for each `drone/{D}/pose`;
//! - and the lines of every feeder (`connected` once a command subscriber, the bridge, is
//!   there; `health ...`: see [`skyweave_tests::peer::feed`]). Ready (the runtime's line):
//!   `command-feed ready`.
//!
//! With `--pose x,y,z,roll,pitch,yaw` it publishes that `drone/{D}/pose` every period
//! instead of commands (a stand-in bridge for ingest's tests).

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use ipc_types::ports::Sender;
use ipc_types::*;
use runtime::Error;
use skyweave_tests::peer::PeerArgs;
use skyweave_tests::peer::feed::{self, Feed, Pacing, Script, Step};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    peer: PeerArgs,
    /// `vx,vy,vz,yaw_rate,MODE` (ENU m/s, rad/s CCW; MODE hold, follow, search or a number).
    #[arg(long, value_parser = command)]
    command: Vec<[f64; 5]>,
    /// Publish this pose (`x,y,z,roll,pitch,yaw`) instead of commands.
    #[arg(long, value_parser = pose)]
    pose: Option<Pose>,
    #[arg(long, default_value_t = 50)]
    period_ms: u64,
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

/// The script: the commands round and round, or the pose every period.
struct Guidance<'a> {
    cli: &'a Cli,
    cmd_tx: Sender<GuidanceCommand>,
    pose_tx: Option<Sender<DronePose>>,
}

impl Script for Guidance<'_> {
    type Answer = DronePose;

    fn connected(&self) -> bool {
        self.pose_tx.is_some() || self.cmd_tx.subscribers() > 0
    }

    fn step(&mut self, seq: u64) -> Result<Step> {
        let d = self.cli.peer.drone;
        let now = monotonic_ns();
        if let (Some(tx), Some(p)) = (&self.pose_tx, self.cli.pose) {
            tx.publish(|m| {
                *m = DronePose {
                    drone: d,
                    valid: pose_valid::POSITION | pose_valid::ATTITUDE,
                    time_ns: now,
                    position_ns: now,
                    attitude_ns: now,
                    pose: p,
                    ..Default::default()
                }
            })?;
            return Ok(Step::Sent);
        }
        let commands = &self.cli.command;
        let [vx, vy, vz, yaw_rate, mode] = commands[(seq - 1) as usize % commands.len()];
        self.cmd_tx.publish(|c| {
            c.origin.drone = d;
            c.origin.seq = seq;
            c.origin.capture_ns = now;
            c.trace.stamp(Stage::GuidanceSend, now);
            (c.vx, c.vy, c.vz, c.yaw_rate) = (vx, vy, vz, yaw_rate);
            c.mode = mode as u32;
        })?;
        Ok(Step::Sent)
    }

    fn answer(&mut self, p: &DronePose) -> (Option<u64>, String) {
        (None, pose_line(p))
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    runtime::main(|| {
        if cli.command.is_empty() && cli.pose.is_none() {
            return Err(Error::cannot_start(
                "give --command (one or more) or --pose",
            ));
        }
        let (_, mut rt) = runtime::start("command-feed", &cli.peer.service)?;
        let d = cli.peer.drone;
        let mut script = Guidance {
            cli: &cli,
            cmd_tx: rt.sender(topic::command(d))?,
            pose_tx: match cli.pose {
                Some(_) => Some(rt.sender(topic::pose(d))?),
                None => None,
            },
        };
        let poses = match cli.pose {
            Some(_) => None,
            None => Some(rt.receiver(topic::pose(d))?),
        };
        let health = cli.peer.health_receiver(&rt)?;
        let feed = Feed {
            answers: poses.as_ref(),
            health: health.as_ref(),
            steps: 0,
            pacing: Pacing::Tick,
            tick: Duration::from_millis(cli.period_ms),
        };
        feed::run(&mut rt, &mut script, &feed)
    })
}
