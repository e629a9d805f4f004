//! Prints every frame published on the config's drones' frame topics, for the video ingest
//! tests: one line per frame,
//! `frame D seq=S w=W h=H cap=C no_pose=0|1 z=Z mean=M first=R,G,B trace=ok|bad`
//! (`mean`: the mean of all its bytes; `trace=ok`: capture stamp = origin capture time <=
//! the ingest-send stamp), and every 200 ms `health UNIT pid=P k=v ...` with the counters of
//! the `--health` unit. Ready (the runtime's line): `frame-listen ready`.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ipc_types::{Health, Stage, topic};
use runtime::{Event, Flow, ServiceArgs};
use skyweave_tests::peer::{counters, health_receiver, say};

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Health unit to report.
    #[arg(long, default_value = "ingest")]
    health: String,
}

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("frame-listen", &args.service)?;
        let rx = cfg
            .drones
            .iter()
            .map(|d| rt.frame_receiver(topic::frame(d.id)))
            .collect::<Result<Vec<_>, _>>()?;
        let health = health_receiver(&rt, &args.health)?;
        let inputs: Vec<_> = rx
            .iter()
            .enumerate()
            .map(|(i, r)| (i, r.listener()))
            .collect();
        let mut last: Option<Health> = None;
        rt.run(&inputs, Some(Duration::from_millis(200)), |event, _| {
            match event {
                Event::Input(i) => {
                    while let Ok(Some(s)) = rx[i].receive() {
                        let h = s.user_header();
                        let px = s.payload();
                        let mean = if px.is_empty() {
                            0.0
                        } else {
                            px.iter().map(|&b| u64::from(b)).sum::<u64>() as f64 / px.len() as f64
                        };
                        let first = px.get(..3).unwrap_or(&[0, 0, 0]);
                        let cap = h.origin.capture_ns;
                        let ok = h.trace.get(Stage::Capture) == Some(cap)
                            && h.trace.get(Stage::IngestSend).is_some_and(|t| t >= cap);
                        say(&format!(
                            "frame {} seq={} w={} h={} cap={} no_pose={} z={:.3} mean={mean:.1} \
                             first={},{},{} trace={}",
                            h.origin.drone,
                            h.origin.seq,
                            h.width,
                            h.height,
                            cap,
                            u8::from(h.origin.no_pose()),
                            h.origin.pose.z,
                            first[0],
                            first[1],
                            first[2],
                            if ok { "ok" } else { "bad" }
                        ));
                    }
                }
                Event::Tick => {
                    while let Ok(Some(s)) = health.receive() {
                        last = Some(*s.payload());
                    }
                    if let Some(h) = &last {
                        say(&format!(
                            "health {} pid={} {}",
                            args.health,
                            h.pid,
                            counters(h)
                        ));
                    }
                }
            }
            Flow::Continue
        })?;
        Ok(())
    })
}
