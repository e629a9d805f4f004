//! Prints what guidance publishes, for the guidance process tests: once its ports are open,
//! the runtime's `cmd-listen ready`, then one line per command,
//! `cmd D seq=S mode=hold|follow|search target=T v=vx,vy,vz yaw_rate=R x=X y=Y trace=ok|bad`
//! (`x`, `y`: the drone's position in the frame the command reacts to; `trace=ok`: the
//! guidance stages stamped in order, after the tracker's for a command that reacts to a
//! frame), and every 200 ms `health NAME pid=P k=v ...` for each `--health` unit heard.

use std::process::ExitCode;

use clap::Parser;
use ipc_types::{GuidanceCommand, GuidanceMode, Stage, topic};
use runtime::ServiceArgs;
use skyweave_tests::peer::listen;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Health units to report (repeatable).
    #[arg(long)]
    health: Vec<String>,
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

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("cmd-listen", &args.service)?;
        listen(&mut rt, &cfg, topic::command, line, &args.health)
    })
}
