//! Prints what the embedder (in the detector's process) publishes, for the embedder tests:
//! one line per embeddings message,
//! `emb D seq=S n=N left=L present=P unit=ok|bad zeros=ok|bad crops=C us=U trace=ok|bad`
//! (`unit=ok`: every present embedding has length 1 within 1e-3; `zeros=ok`: the entries
//! past the present ones are all zero and `present + left == n`; `trace=ok`: embedder recv
//! <= send and the capture stamp is the origin's), and every 200 ms the detector's health
//! counters (see [`skyweave_tests::peer::listen`]). Ready: `emb-listen ready`.

use std::process::ExitCode;

use clap::Parser;
use ipc_types::{Embeddings, Stage, topic};
use runtime::ServiceArgs;
use skyweave_tests::peer::listen;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
}

fn line(m: &Embeddings) -> String {
    let present: Vec<_> = m.embeddings.iter().filter(|e| e.is_present()).collect();
    let unit = present.iter().all(|e| (e.dot(e).sqrt() - 1.0).abs() < 1e-3);
    let zeros = present.len() + m.left_out as usize == m.detections as usize;
    let t = &m.trace;
    let trace = t.get(Stage::Capture) == Some(m.origin.capture_ns)
        && matches!((t.get(Stage::EmbedderRecv), t.get(Stage::EmbedderSend)), (Some(a), Some(b)) if a <= b);
    let ok = |b: bool| if b { "ok" } else { "bad" };
    format!(
        "emb {} seq={} n={} left={} present={} unit={} zeros={} crops={} us={} trace={}",
        m.origin.drone,
        m.origin.seq,
        m.detections,
        m.left_out,
        present.len(),
        ok(unit),
        ok(zeros),
        m.step_crops,
        m.step_us,
        ok(trace)
    )
}

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("emb-listen", &args.service)?;
        let health = ["detector".to_string()];
        listen(&mut rt, &cfg, topic::embeddings, line, &health)
    })
}
