//! The two ends of the gateway's loopback test (tests/tests/gateway.rs), each on its own
//! site's fabric:
//! - `--feed`: every `--period-ms` publishes, for each drone `d` of the config, the test
//!   sample `Targets::make(seq)` from drone `d` (seq 1, 2, ...), as that drone's localizer
//!   would;
//!   with `--stamp-now`, its capture time is the feeder's clock at publishing;
//! - otherwise it listens: one line `targets drone=D seq=S ok=1|0 okp=1|0 age_ms=A` per
//!   message received on `drone/{d}/targets` (`ok=1`: the message is exactly the sample the
//!   feeder built for that drone and seq, i.e. it crossed unchanged, drone id kept; `okp=1`:
//!   the same but for its capture time and trace stamps; `age_ms`: this process's clock at
//!   receiving minus the capture time, signed), and every 200 ms
//!   `health UNIT pid=P beat=H NAME=VALUE ...` for each `--health UNIT` heard (a remote unit is
//!   `UNIT@SITE`).
//!
//! Ready (the runtime's line): `targets-peer ready`.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ipc_types::{Targets, monotonic_ns, topic};
use runtime::{Event, Flow, ServiceArgs};
use skyweave_tests::TestSample;
use skyweave_tests::peer::listen;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Publish instead of listening.
    #[arg(long)]
    feed: bool,
    #[arg(long, default_value_t = 20)]
    period_ms: u64,
    /// Feeding: the capture time of each message is the clock at publishing.
    #[arg(long)]
    stamp_now: bool,
    /// Health units to report (listening).
    #[arg(long)]
    health: Vec<String>,
}

/// The sample of drone `d` at `seq`.
fn sample(d: u32, seq: u64) -> Targets {
    let mut m = Targets::make(seq);
    m.origin.drone = d;
    m
}

fn main() -> ExitCode {
    let args = Args::parse();
    runtime::main(|| {
        let (cfg, mut rt) = runtime::start("targets-peer", &args.service)?;
        if !args.feed {
            let line = |m: &Targets| {
                let (d, seq) = (m.origin.drone, m.origin.seq);
                let want = sample(d, seq);
                let ok = *m == want;
                let mut times_as_sent = *m;
                times_as_sent.origin.capture_ns = want.origin.capture_ns;
                times_as_sent.trace = want.trace;
                let okp = times_as_sent == want;
                let age = (monotonic_ns() as i128 - m.origin.capture_ns as i128) / 1_000_000;
                format!(
                    "targets drone={d} seq={seq} ok={} okp={} age_ms={age}",
                    ok as u8, okp as u8
                )
            };
            return listen(&mut rt, &cfg, topic::targets, line, &args.health);
        }
        let txs = (cfg.drones.iter())
            .map(|d| Ok((d.id, rt.sender(topic::targets(d.id))?)))
            .collect::<Result<Vec<_>, runtime::Error>>()?;
        let mut seq = 0;
        let tick = Some(Duration::from_millis(args.period_ms));
        rt.run::<()>(&[], tick, |ev, rt| {
            if ev == Event::Tick {
                seq += 1;
                for (d, tx) in &txs {
                    let mut m = sample(*d, seq);
                    if args.stamp_now {
                        m.origin.capture_ns = monotonic_ns();
                    }
                    if let Err(e) = tx.publish(|out| *out = m) {
                        rt.counters.problem("send_failed", e);
                    }
                }
            }
            Flow::Continue
        })?;
        Ok(())
    })
}
