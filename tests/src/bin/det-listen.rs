//! Prints what the detector publishes, for the detector process tests: one line per
//! detections message,
//! `det D seq=S n=N cap=C z=Z camw=W trace=ok|bad boxes=x1,y1,x2,y2,score,class;...`
//! (`trace=ok`: capture stamp = origin capture time, and detector recv <= infer <= send), and
//! every 200 ms `health k=v ...` with the counters of the detector's health topic.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use ipc_types::ports::Receiver;
use ipc_types::runtime::{Flow, ServiceRuntime, Wake, init_logging, load_config_or_exit};
use ipc_types::{Detections, Health, Stage, Topic};

#[derive(Parser)]
struct Args {
    #[arg(long)]
    config: PathBuf,
    /// Health unit to report.
    #[arg(long, default_value = "detector")]
    health: String,
    #[arg(long, default_value = "det-listen")]
    name: String,
}

fn line(m: &Detections) -> String {
    let t = &m.trace;
    let stamps = (
        t.get(Stage::DetectorRecv),
        t.get(Stage::DetectorInferDone),
        t.get(Stage::DetectorSend),
    );
    let ok = t.get(Stage::Capture) == Some(m.origin.capture_ns)
        && matches!(stamps, (Some(a), Some(b), Some(c)) if a <= b && b <= c);
    let boxes: Vec<String> = m
        .detections
        .iter()
        .map(|d| {
            format!(
                "{:.1},{:.1},{:.1},{:.1},{:.2},{}",
                d.bbox.x1, d.bbox.y1, d.bbox.x2, d.bbox.y2, d.score, d.class_id
            )
        })
        .collect();
    format!(
        "det {} seq={} n={} cap={} z={:.2} camw={} trace={} boxes={}",
        m.origin.drone,
        m.origin.seq,
        m.detections.len(),
        m.origin.capture_ns,
        m.origin.pose.z,
        m.origin.camera.width,
        if ok { "ok" } else { "bad" },
        boxes.join(";")
    )
}

fn main() -> Result<()> {
    init_logging();
    let args = Args::parse();
    let cfg = load_config_or_exit(&args.config);
    let mut rt = ServiceRuntime::new(&args.name, &cfg)?;
    let rx: Vec<Receiver<Detections>> = cfg
        .drones
        .iter()
        .map(|d| rt.fabric().receiver(Topic::Detections(d.id)))
        .collect::<Result<_, _>>()?;
    let health: Receiver<Health> = rt.fabric().health_receiver(&args.health)?;
    let listeners: Vec<_> = rx.iter().map(|r| r.listener()).collect();
    let mut last: Option<Health> = None;
    rt.run(&listeners, Some(Duration::from_millis(200)), |wake, _| {
        let mut out = std::io::stdout().lock();
        match wake {
            Wake::Input(i) => {
                while let Ok(Some(s)) = rx[i].receive() {
                    let _ = writeln!(out, "{}", line(s.payload()));
                }
            }
            Wake::Tick => {
                while let Ok(Some(s)) = health.receive() {
                    last = Some(*s.payload());
                }
                if let Some(h) = &last {
                    let kv: Vec<String> = h
                        .counters
                        .iter()
                        .map(|c| format!("{}={}", c.name.as_str(), c.value))
                        .collect();
                    let _ = writeln!(out, "health pid={} {}", h.pid, kv.join(" "));
                }
            }
        }
        let _ = out.flush();
        Flow::Continue
    })?;
    Ok(())
}
