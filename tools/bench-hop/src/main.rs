//! `skyweave-bench-hop`: latency of one frame hop between two processes, publisher
//! loan + write + send to subscriber woken by an event, over iceoryx2 shared memory and, side
//! by side in the same run, over a Unix domain socket with bincode (the baseline). Also the
//! CPU an idle subscriber burns (it must wait on events, not poll).

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, ValueEnum};
use ipc_types::config::FabricConfig;
use ipc_types::ports::{Fabric, FrameReceiver, FrameSender};
use ipc_types::topic;
use ipc_types::{DeploymentConfig, FrameHeader, Origin, monotonic_ns};
use runtime::{Event, Flow, ServiceRuntime};

const W: u32 = 640;
const H: u32 = 360;
const FRAME: usize = (W * H * 3) as usize;
/// Sequence number of the end marker.
const END: u64 = u64::MAX;
/// Sets sent before measuring (not counted).
const WARMUP: u64 = 20;

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
enum Transport {
    Shm,
    Uds,
}

#[derive(Parser)]
struct Args {
    /// Hops measured per case.
    #[arg(long, default_value_t = 2000)]
    samples: usize,
    /// Sets sent per second (low enough that nothing queues).
    #[arg(long, default_value_t = 250.0)]
    rate: f64,
    /// Write the results as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Internal: run as the receiving process.
    #[arg(long, hide = true)]
    role: Option<String>,
    #[arg(long, hide = true, value_enum)]
    transport: Option<Transport>,
    #[arg(long, hide = true, default_value_t = 1)]
    drones: u32,
    #[arg(long, hide = true)]
    socket: Option<PathBuf>,
}

/// The baseline's message: bincode's own derive, whose `Vec<u8>` is one length and a byte copy.
#[derive(bincode::Encode, bincode::Decode)]
struct UdsFrame {
    stamp_ns: u64,
    drone: u32,
    seq: u64,
    width: u32,
    height: u32,
    pixels: Vec<u8>,
}

fn fabric_cfg() -> FabricConfig {
    FabricConfig {
        frame_subscribers: 2,
        frame_buffer: 4,
        ..FabricConfig::default()
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    // The bench runs in a fabric of its own.
    if std::env::var(ipc_types::ports::NAMESPACE_ENV).is_err() {
        // SAFETY: set before any thread is started.
        unsafe {
            std::env::set_var(
                ipc_types::ports::NAMESPACE_ENV,
                format!("bench{}", std::process::id()),
            )
        };
    }
    match args.role.as_deref() {
        Some("sub") => subscriber(&args),
        Some("idle") => idle_subscriber(),
        _ => driver(&args),
    }
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let rank = ((p / 100.0) * v.len() as f64).ceil() as usize;
    v[rank.clamp(1, v.len()) - 1]
}

struct Case {
    name: String,
    p50_us: f64,
    p99_us: f64,
}

fn spawn_self(extra: &[String]) -> Result<(Child, BufReader<std::process::ChildStdout>)> {
    let mut child = Command::new(std::env::current_exe()?)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let out = BufReader::new(child.stdout.take().context("stdout")?);
    Ok((child, out))
}

fn expect(out: &mut BufReader<std::process::ChildStdout>, what: &str) -> Result<String> {
    let mut line = String::new();
    out.read_line(&mut line)?;
    // `ready` alone (a socket subscriber), or the runtime's `{unit} ready`.
    if !(line.starts_with(what) || line.trim_end().ends_with(&format!(" {what}"))) {
        bail!("expected {what:?} from the subscriber, got {line:?}");
    }
    Ok(line.trim().to_string())
}

fn driver(args: &Args) -> Result<()> {
    let mut src = vec![0u8; FRAME];
    for (i, b) in src.iter_mut().enumerate() {
        *b = (i * 7 % 251) as u8;
    }
    let mut cases = Vec::new();
    for drones in [1u32, 4] {
        for t in [Transport::Shm, Transport::Uds] {
            let c = run_case(args, t, drones, &src)?;
            println!(
                "{:<28} p50 {:>8.1} us   p99 {:>8.1} us",
                c.name, c.p50_us, c.p99_us
            );
            cases.push(c);
        }
    }
    let ratio = |d: usize| {
        (
            cases[d + 1].p50_us / cases[d].p50_us,
            cases[d + 1].p99_us / cases[d].p99_us,
        )
    };
    let (r1_50, r1_99) = ratio(0);
    let (r4_50, r4_99) = ratio(2);
    println!("ratio uds/shm, one frame:       p50 {r1_50:.2}x  p99 {r1_99:.2}x");
    println!("ratio uds/shm, four-drone set:  p50 {r4_50:.2}x  p99 {r4_99:.2}x");
    let idle = idle_cpu()?;
    println!(
        "idle subscriber CPU over 3 s: {:.3} % of one core",
        idle * 100.0
    );
    if let Some(path) = &args.json {
        let v = serde_json::json!({
            "cases": cases.iter().map(|c| serde_json::json!({"name": c.name, "p50_us": c.p50_us, "p99_us": c.p99_us})).collect::<Vec<_>>(),
            "ratio_one_frame_p50": r1_50, "ratio_one_frame_p99": r1_99,
            "ratio_four_p50": r4_50, "ratio_four_p99": r4_99,
            "idle_subscriber_cpu_fraction": idle,
        });
        std::fs::write(path, serde_json::to_string_pretty(&v)?)?;
    }
    Ok(())
}

fn run_case(args: &Args, t: Transport, drones: u32, src: &[u8]) -> Result<Case> {
    let name = format!(
        "{} {}",
        match t {
            Transport::Shm => "iceoryx2 shm",
            Transport::Uds => "uds+bincode",
        },
        if drones == 1 {
            "640x360 frame"
        } else {
            "4 x 640x360 set"
        }
    );
    let sock = std::env::temp_dir().join(format!("skyweave-bench-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&sock);
    let mut extra = vec![
        "--role".into(),
        "sub".into(),
        "--transport".into(),
        format!("{t:?}").to_lowercase(),
        "--drones".into(),
        drones.to_string(),
        "--samples".into(),
        args.samples.to_string(),
    ];
    let listener = if t == Transport::Uds {
        extra.push("--socket".into());
        extra.push(sock.display().to_string());
        Some(UnixListener::bind(&sock)?)
    } else {
        None
    };
    // Publisher side first for shm, so the subscriber finds the services.
    let fabric = Fabric::new(&format!("bench-pub-{}", std::process::id()), &fabric_cfg())?;
    let senders: Vec<FrameSender> = if t == Transport::Shm {
        (0..drones)
            .map(|d| fabric.frame_sender(topic::frame(d), FRAME))
            .collect::<Result<_, _>>()?
    } else {
        Vec::new()
    };
    let (mut child, mut out) = spawn_self(&extra)?;
    let mut stream = match &listener {
        Some(l) => Some(l.accept()?.0),
        None => None,
    };
    expect(&mut out, "ready")?;
    if t == Transport::Shm {
        // Wait until every sender sees the subscriber.
        let deadline = Instant::now() + Duration::from_secs(10);
        while senders.iter().any(|s| s.subscribers() == 0) {
            if Instant::now() > deadline {
                bail!("subscriber did not connect");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let mut next = Instant::now();
    // A few warm-up sets that are not counted (the subscriber skips seq 0).
    for seq in 0..(args.samples as u64 + WARMUP) {
        let t0 = monotonic_ns();
        match t {
            Transport::Shm => {
                for (d, s) in senders.iter().enumerate() {
                    s.publish(FRAME, |h, px| {
                        px.copy_from_slice(src);
                        let origin = Origin {
                            drone: d as u32,
                            seq,
                            capture_ns: t0,
                            ..Origin::default()
                        };
                        h.set_rgb8(origin, W, H);
                    })?;
                }
            }
            Transport::Uds => {
                let s = stream.as_mut().context("socket")?;
                for d in 0..drones {
                    let msg = UdsFrame {
                        stamp_ns: t0,
                        drone: d,
                        seq,
                        width: W,
                        height: H,
                        pixels: src.to_vec(),
                    };
                    let bytes = bincode::encode_to_vec(&msg, bincode::config::standard())?;
                    s.write_all(&(bytes.len() as u64).to_le_bytes())?;
                    s.write_all(&bytes)?;
                }
            }
        }
        next += period;
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    // End marker: the subscriber reports what it has.
    match t {
        Transport::Shm => {
            for s in &senders {
                s.publish(FRAME, |h, _| {
                    h.set_rgb8(
                        Origin {
                            seq: END,
                            ..Origin::default()
                        },
                        W,
                        H,
                    );
                })?;
            }
        }
        Transport::Uds => drop(stream),
    }
    let line = expect(&mut out, "result")?;
    let _ = child.wait();
    let _ = std::fs::remove_file(&sock);
    let nums: Vec<f64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    if nums.len() != 2 {
        bail!("bad result line {line:?}");
    }
    Ok(Case {
        name,
        p50_us: nums[0],
        p99_us: nums[1],
    })
}

fn subscriber(args: &Args) -> Result<()> {
    let t = args.transport.context("--transport")?;
    let drones = args.drones;
    let want = args.samples;
    let mut lat = Vec::with_capacity(want);
    match t {
        Transport::Shm => {
            let cfg =
                DeploymentConfig::parse("[[drone]]\nid = 0\nstart = [0.0, 0.0, 10.0]\n", "bench")?;
            let mut cfg = cfg;
            cfg.fabric = fabric_cfg();
            let mut rt = ServiceRuntime::new(&format!("bench-sub-{}", std::process::id()), &cfg)?;
            let rx: Vec<FrameReceiver> = (0..drones)
                .map(|d| rt.fabric().frame_receiver(topic::frame(d)))
                .collect::<Result<_, _>>()?;
            // The runtime prints `{unit} ready` once the loop waits.
            let listeners: Vec<_> = rx
                .iter()
                .enumerate()
                .map(|(i, r)| (i, r.listener()))
                .collect();
            let mut sets = SetTracker::new(drones);
            let mut checksum = 0u64;
            let mut ended = 0;
            rt.run(&listeners, None, |event, _| {
                if let Event::Input(i) = event {
                    while let Ok(Some(s)) = rx[i].receive() {
                        let h: FrameHeader = *s.user_header();
                        if h.origin.seq == END {
                            ended += 1;
                            continue;
                        }
                        let px = s.payload();
                        checksum = checksum.wrapping_add(px[0] as u64 + px[px.len() - 1] as u64);
                        if sets.arrived(h.origin.seq) && h.origin.seq >= WARMUP {
                            lat.push(
                                monotonic_ns().saturating_sub(h.origin.capture_ns) as f64 / 1e3,
                            );
                        }
                    }
                }
                if lat.len() >= want || ended == drones {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            })?;
            std::hint::black_box(checksum);
        }
        Transport::Uds => {
            let mut s = UnixStream::connect(args.socket.as_ref().context("--socket")?)?;
            println!("ready");
            std::io::stdout().flush()?;
            let mut sets = SetTracker::new(drones);
            let mut len = [0u8; 8];
            while lat.len() < want && s.read_exact(&mut len).is_ok() {
                let mut buf = vec![0u8; u64::from_le_bytes(len) as usize];
                s.read_exact(&mut buf)?;
                let (m, _): (UdsFrame, usize) =
                    bincode::decode_from_slice(&buf, bincode::config::standard())?;
                if sets.arrived(m.seq) && m.seq >= WARMUP {
                    lat.push(monotonic_ns().saturating_sub(m.stamp_ns) as f64 / 1e3);
                }
            }
        }
    }
    if lat.is_empty() {
        bail!("no samples");
    }
    let p50 = percentile(&mut lat, 50.0);
    let p99 = percentile(&mut lat, 99.0);
    println!("result {p50:.2} {p99:.2}");
    Ok(())
}

/// Counts the frames of each set; a set is complete when all drones' frames arrived.
struct SetTracker {
    drones: u32,
    pending: std::collections::HashMap<u64, u32>,
}

impl SetTracker {
    fn new(drones: u32) -> Self {
        Self {
            drones,
            pending: Default::default(),
        }
    }

    /// Records one frame of set `seq`; true when that completes the set.
    fn arrived(&mut self, seq: u64) -> bool {
        let n = self.pending.entry(seq).or_insert(0);
        *n += 1;
        if *n == self.drones {
            self.pending.remove(&seq);
            true
        } else {
            false
        }
    }
}

/// A frame subscriber with nothing to receive: how much CPU does waiting cost?
fn idle_subscriber() -> Result<()> {
    let mut cfg =
        DeploymentConfig::parse("[[drone]]\nid = 0\nstart = [0.0, 0.0, 10.0]\n", "bench")?;
    cfg.fabric = fabric_cfg();
    let mut rt = ServiceRuntime::new(&format!("bench-idle-{}", std::process::id()), &cfg)?;
    let rx = rt.fabric().frame_receiver(topic::frame(0))?;
    // The runtime prints `{unit} ready` once the loop waits.
    rt.run(&[((), rx.listener())], None, |_, _| Flow::Continue)?;
    Ok(())
}

fn cpu_ticks(pid: u32) -> Result<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    let after = stat.rsplit_once(')').context("stat")?.1;
    let f: Vec<&str> = after.split_whitespace().collect();
    Ok(f[11].parse::<u64>()? + f[12].parse::<u64>()?)
}

fn idle_cpu() -> Result<f64> {
    let (mut child, mut out) = spawn_self(&["--role".into(), "idle".into()])?;
    expect(&mut out, "ready")?;
    std::thread::sleep(Duration::from_millis(300));
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    let a = cpu_ticks(child.id())?;
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    let b = cpu_ticks(child.id())?;
    let secs = t0.elapsed().as_secs_f64();
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let _ = child.wait();
    Ok((b - a) as f64 / hz / secs)
}
