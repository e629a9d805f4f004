//! Prints what the detector publishes, for the detector process tests: one line per
//! detections message,
//! `det D seq=S n=N cap=C z=Z camw=W trace=ok|bad boxes=x1,y1,x2,y2,score,class;...`
//! (`trace=ok`: capture stamp = origin capture time, and detector recv <= infer <= send), and
//! every 200 ms `health detector pid=P k=v ...` with the counters of the detector's health
//! topic (see [`skyweave_tests::peer::listen`]). Ready (the runtime's line): `det-listen ready`.

use std::process::ExitCode;

use clap::Parser;
use ipc_types::{Detections, Stage, topic};
use runtime::ServiceArgs;
use skyweave_tests::peer::listen;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Health unit to report.
    #[arg(long, default_value = "detector")]
    health: String,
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

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("det-listen", &args.service)?;
        let health = [args.health.clone()];
        listen(&mut rt, &cfg, topic::detections, line, &health)
    })
}
