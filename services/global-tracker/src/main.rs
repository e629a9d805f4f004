//! `skyweave-global-tracker [--config FILE] [--name global-tracker]`: subscribes every
//! configured drone's `drone/{d}/targets`, forms timesteps from them (see
//! [`global_tracker::timestep`]), fuses each with [`global_tracker::Fusion`] (Algorithm 1,
//! then SORT in world coordinates) and publishes `global/tracks` with the live count.
//! A drone that falls silent drops out of the fusion after `[global] drone_timeout_ms`
//! and is back with its next message.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use global_tracker::{Assembler, DroneInput, Fusion, FusionSettings, Pending};
use ipc_types::ports::{Receiver, Sender};
use ipc_types::runtime::{
    CounterId, Flow, SeqGaps, ServiceRuntime, Wake, cannot_start, init_logging, load_config_or_exit,
};
use ipc_types::{GlobalTracks, Stage, Targets, Topic, monotonic_ns};

#[derive(Debug, Parser)]
#[command(name = "skyweave-global-tracker", about = "skyweave global tracker")]
struct Cli {
    /// The deployment config (its drones and `[global]` section).
    #[arg(long, default_value = "configs/default.toml")]
    config: PathBuf,
    /// Unit name (node and health topic).
    #[arg(long, default_value = "global-tracker")]
    name: String,
}

/// Health counters of the service.
struct Ids {
    targets_in: CounterId,
    steps_out: CounterId,
    count: CounterId,
    live_drones: CounterId,
    timeouts: CounterId,
    out_of_order: CounterId,
    skipped: CounterId,
    overflow: CounterId,
    step_us: CounterId,
    messages_in: CounterId,
    messages_gap: CounterId,
}

/// The newest message of each drone, waiting for its timestep.
struct Slots {
    drones: Vec<u32>,
    msgs: Vec<Box<Targets>>,
    recv_ns: Vec<u64>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("skyweave-global-tracker: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    let cfg = load_config_or_exit(&cli.config);
    let name = cli.name.as_str();
    let mut rt = ServiceRuntime::new(name, &cfg)
        .unwrap_or_else(|e| cannot_start(format!("{name}: cannot join the fabric: {e}")));
    let tx: Sender<GlobalTracks> = rt.sender_or_exit(Topic::GlobalTracks);
    let drones: Vec<u32> = cfg.drones.iter().map(|d| d.id).collect();
    let rxs: Vec<Receiver<Targets>> = drones
        .iter()
        .map(|&d| rt.receiver_or_exit(Topic::Targets(d)))
        .collect();
    let ids = Ids {
        messages_in: rt.counters.register("messages_in"),
        messages_gap: rt.counters.register("messages_gap"),
        targets_in: rt.counters.register("targets_in"),
        steps_out: rt.counters.register("steps_out"),
        count: rt.counters.register("count"),
        live_drones: rt.counters.register("live_drones"),
        timeouts: rt.counters.register("step_timeouts"),
        out_of_order: rt.counters.register("out_of_order"),
        skipped: rt.counters.register("targets_skipped"),
        overflow: rt.counters.register("overflow"),
        step_us: rt.counters.register("step_us"),
    };
    let g = &cfg.global;
    let ms = 1_000_000u64;
    let mut asm = Assembler::new(
        drones.len(),
        g.step_timeout_ms * ms,
        g.drone_timeout_ms * ms,
    );
    let mut fusion = Fusion::new(FusionSettings::from(&cfg));
    let mut slots = Slots {
        drones: drones.clone(),
        msgs: drones.iter().map(|_| Box::<Targets>::default()).collect(),
        recv_ns: vec![0; drones.len()],
    };
    // Per drone: its targets messages that never arrived.
    let mut gaps = vec![SeqGaps::default(); drones.len()];
    let first_dt_s = 1.0 / cfg.fabric.rate_hz;
    let mut last_time_ns = 0u64;
    tracing::info!(
        drones = ?drones,
        cluster_radius_m = g.cluster_radius_m,
        gating = ?g.gating,
        fusion = ?g.fusion,
        count = ?g.count,
        keep_ids = g.keep_ids_by_drone_tracks,
        hold = g.hold_out_of_view,
        "fusing {} drones' targets into {}",
        drones.len(),
        Topic::GlobalTracks
    );
    let listeners: Vec<_> = rxs.iter().map(|r| r.listener()).collect();
    // The tick only closes a step whose late drones did not come in time.
    let tick = Duration::from_millis((g.step_timeout_ms / 2).max(5));
    let mut fuse = |asm: &mut Assembler, slots: &Slots, rt: &mut ServiceRuntime, timeout: bool| {
        let taken = asm.take();
        if taken.is_empty() {
            return;
        }
        if timeout {
            rt.counters.inc(ids.timeouts);
        }
        let time_ns = taken
            .iter()
            .map(|&i| slots.msgs[i].origin.capture_ns)
            .max()
            .unwrap_or(0);
        if time_ns < last_time_ns {
            rt.counters.problem(
                "out_of_order",
                "a timestep's capture time is older than the previous one's",
            );
            rt.counters.inc(ids.out_of_order);
        }
        last_time_ns = last_time_ns.max(time_ns);
        let inputs: Vec<DroneInput> = taken
            .iter()
            .map(|&i| {
                let m = &slots.msgs[i];
                DroneInput {
                    drone: slots.drones[i],
                    pose: m.origin.pose,
                    camera: m.origin.camera,
                    targets: m.targets.as_slice(),
                }
            })
            .collect();
        let started = monotonic_ns();
        let rep = fusion.step(time_ns, first_dt_s, &inputs);
        rt.counters
            .set(ids.step_us, (monotonic_ns() - started) / 1000);
        rt.counters.add(ids.skipped, rep.skipped as u64);
        rt.counters.set(ids.count, rep.count as u64);
        let now = monotonic_ns();
        rt.counters.set(ids.live_drones, asm.live_count(now) as u64);
        let mut out = match tx.loan() {
            Ok(o) => o,
            Err(e) => {
                rt.counters.problem("send_failed", e);
                return;
            }
        };
        let msg = out.payload_mut();
        let dropped = fusion.write(msg);
        rt.counters.add(ids.overflow, dropped as u64);
        // The earliest receive of the step's messages stands for its arrival.
        let recv = taken.iter().map(|&i| slots.recv_ns[i]).min().unwrap_or(now);
        // The step stands for its newest capture: the age a probe shows is from there.
        msg.trace.stamp(Stage::Capture, time_ns);
        msg.trace.stamp(Stage::GlobalRecv, recv);
        msg.trace.stamp(Stage::GlobalSend, monotonic_ns());
        match tx.send(out) {
            Ok(_) => rt.counters.inc(ids.steps_out),
            Err(e) => rt.counters.problem("send_failed", e),
        }
    };
    rt.run(&listeners, Some(tick), |wake, rt| {
        match wake {
            Wake::Input(i) => loop {
                let sample = match rxs[i].receive() {
                    Ok(Some(s)) => s,
                    Ok(None) => break,
                    Err(e) => {
                        rt.counters.problem("receive_failed", e);
                        break;
                    }
                };
                rt.counters.inc(ids.messages_in);
                let m = sample.payload();
                rt.counters
                    .add(ids.messages_gap, gaps[i].observe(m.origin.seq));
                if m.origin.drone != slots.drones[i] {
                    rt.counters.problem(
                        "wrong_drone",
                        format_args!(
                            "{} carried drone {}'s targets; skipped",
                            Topic::Targets(slots.drones[i]),
                            m.origin.drone
                        ),
                    );
                    continue;
                }
                if m.targets.is_corrupt() {
                    rt.counters
                        .problem("corrupt_message", "target list longer than its capacity");
                    continue;
                }
                let now = monotonic_ns();
                if asm.arrive(i, now) == Pending::FuseFirst {
                    fuse(&mut asm, &slots, rt, false);
                    asm.store(i, now);
                }
                rt.counters.add(ids.targets_in, m.targets.len() as u64);
                *slots.msgs[i] = *m;
                slots.recv_ns[i] = now;
                if asm.due(now) {
                    fuse(&mut asm, &slots, rt, false);
                }
            },
            Wake::Tick => {
                if asm.due(monotonic_ns()) {
                    fuse(&mut asm, &slots, rt, true);
                }
            }
        }
        Flow::Continue
    })?;
    Ok(())
}
