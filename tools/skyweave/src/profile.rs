//! `skyweave profile`: subscribes to every traced topic of a running fabric (each drone's
//! detections, tracks, targets and commands, the global tracks; frames with `--frames`) and
//! every unit's health, joins the trace stamps by (drone, seq) ([`Profile`]), and reports per
//! stage p50 / p95 / p99 / max and throughput, end to end, and what was dropped where and
//! why. `--out DIR` writes `summary.json`, `trace.json` (Chrome trace events) and
//! `breakdown.png` (the paper's step beside ours).
//!
//! Frames are not subscribed by default: every frame stamp (capture, ingest.send) travels on
//! in the detections, a frame subscriber takes one of the fabric's `frame_subscribers` slots,
//! and the detector's health counts the frames it never inferred.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::status::HealthWatch;
use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use ipc_types::ports::{FrameReceiver, Receiver};
use ipc_types::{
    DeploymentConfig, Frame, GlobalTracks, Message, Topic, TopicId, TopicVisitor, Traced, topic,
};
use runtime::{Event, Flow, ServiceRuntime};
use skyweave_cli::profiling::{Breakdown, Carrier, GlobalStep, Profile};

/// `skyweave profile`'s arguments.
#[derive(Debug, clap::Args)]
pub struct ProfileArgs {
    #[arg(
        long = "config",
        value_name = "CONFIG",
        default_value = "configs/default.toml"
    )]
    pub config_path: PathBuf,
    /// Stop after this long (default: until SIGINT or SIGTERM).
    #[arg(long = "for", value_parser = skyweave_cli::parse_duration)]
    pub duration: Option<Duration>,
    /// Write summary.json, trace.json and breakdown.png into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Also subscribe to the frame topics (their sequence gaps as the profiler sees them).
    #[arg(long)]
    pub frames: bool,
    /// The summary.json of another profile (e.g. of a one-drone fabric), drawn beside this
    /// one in breakdown.png.
    #[arg(long, value_name = "SUMMARY")]
    pub beside: Option<PathBuf>,
    /// Frames the trace holds at most (the newest).
    #[arg(long, default_value_t = skyweave_cli::chrome_trace::DEFAULT_TRACE_FRAMES)]
    pub trace_frames: usize,
    /// Unit name (node name and health topic).
    #[arg(long, default_value = "profile")]
    pub name: String,
}

/// One subscribed topic.
trait Input {
    fn listener(&self) -> &Listener<ipc::Service>;
    /// Takes everything queued into `p`.
    fn drain(&self, p: &mut Profile);
}

struct FrameInput(FrameReceiver, u32);
struct MessageInput<T: Message>(Receiver<T>, Carrier, u32);
struct GlobalInput(Receiver<GlobalTracks>);

impl Input for FrameInput {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, p: &mut Profile) {
        while let Ok(Some(s)) = self.0.receive() {
            let h = s.user_header();
            p.add(Carrier::Frame, self.1, h.origin.seq, &h.trace);
        }
    }
}

impl<T: Message + Traced> Input for MessageInput<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, p: &mut Profile) {
        while let Ok(Some(s)) = self.0.receive() {
            let m = s.payload();
            p.add(self.1, self.2, m.seq(), m.trace());
        }
    }
}

impl Input for GlobalInput {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, p: &mut Profile) {
        while let Ok(Some(s)) = self.0.receive() {
            let g = s.payload();
            p.add_global(GlobalStep {
                step: g.step,
                time_ns: g.time_ns,
                drones_mask: g.drones_mask,
                count: g.count,
                trace: g.trace,
            });
        }
    }
}

/// Opens a drone's topic with the receiver its type needs.
struct Open<'a>(&'a ServiceRuntime, Carrier, u32);

impl TopicVisitor for Open<'_> {
    type Output = Result<Box<dyn Input>>;

    fn frame(self, topic: Topic<Frame>) -> Self::Output {
        Ok(Box::new(FrameInput(
            self.0.fabric().frame_receiver(topic)?,
            self.2,
        )))
    }

    fn traced<T: Message + Traced>(self, topic: Topic<T>) -> Self::Output {
        Ok(Box::new(MessageInput(
            self.0.fabric().receiver(topic)?,
            self.1,
            self.2,
        )))
    }

    fn plain<T: Message>(self, topic: Topic<T>) -> Self::Output {
        anyhow::bail!("{topic} carries no trace")
    }
}

/// The topics a profile subscribes to: each drone's traced topics, then global/tracks.
fn topics(config: &DeploymentConfig, frames: bool) -> Vec<(TopicId, Carrier, u32)> {
    let mut out = Vec::new();
    for d in config.drones.iter().map(|d| d.id) {
        if frames {
            out.push((TopicId::Frame(d), Carrier::Frame, d));
        }
        out.push((TopicId::Detections(d), Carrier::Detections, d));
        out.push((TopicId::Tracks(d), Carrier::Tracks, d));
        out.push((TopicId::Targets(d), Carrier::Targets, d));
        out.push((TopicId::Command(d), Carrier::Command, d));
    }
    out
}

/// CPU seconds this process has used (user and system).
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage fills the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return 0.0;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

pub fn run(args: ProfileArgs, config: &DeploymentConfig) -> Result<()> {
    let beside: Option<Breakdown> = match &args.beside {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let v: serde_json::Value = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a profile summary (JSON)", path.display()))?;
            let b = serde_json::from_value(v["breakdown"].clone()).with_context(|| {
                format!("{}: no \"breakdown\" of a profile summary", path.display())
            })?;
            Some(b)
        }
        None => None,
    };
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut rt = ServiceRuntime::new(&args.name, config)?;
    let mut inputs: Vec<Box<dyn Input>> = Vec::new();
    // A topic whose service is full (every subscriber place taken) is named and left out;
    // the stamps of its stages still come on the topics after it.
    let mut left_out = Vec::new();
    for (t, carrier, drone) in topics(config, args.frames) {
        match t.visit(Open(&rt, carrier, drone)) {
            Ok(input) => inputs.push(input),
            Err(e) => {
                eprintln!("profile: cannot subscribe to {t}, left out: {e:#}");
                left_out.push(t.to_string());
            }
        }
    }
    inputs.push(Box::new(GlobalInput(
        rt.fabric().receiver(topic::global_tracks())?,
    )));
    let listeners: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(i, input)| (i, input.listener()))
        .collect();
    let mut profile = Profile::default();
    let mut health = HealthWatch::new(Duration::from_secs(5), Some(rt.name()));
    let (started, cpu0) = (Instant::now(), cpu_seconds());
    let duration = args.duration;
    rt.run(&listeners, Some(Duration::from_millis(500)), |event, rt| {
        match event {
            Event::Input(i) => inputs[i].drain(&mut profile),
            Event::Tick => {
                health.poll(rt.fabric(), |unit, h| {
                    profile.add_health(
                        unit,
                        h.pid,
                        h.counters.iter().map(|c| (c.name.as_str(), c.value)),
                    )
                });
                if duration.is_some_and(|d| started.elapsed() >= d) {
                    return Flow::Stop;
                }
            }
        }
        Flow::Continue
    })?;
    let wall = started.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    let mut summary = profile.summary(wall, config.drones.len());
    summary.profiler_cpu_percent = Some(100.0 * cpu / wall.max(1e-9));
    print!("{}", summary.table());
    if !left_out.is_empty() {
        println!(
            "not subscribed (their services are full): {}",
            left_out.join(", ")
        );
    }
    if let Some(dir) = &args.out {
        let path = dir.join("summary.json");
        let json = serde_json::to_string_pretty(&summary)?;
        std::fs::write(&path, json).with_context(|| format!("cannot write {}", path.display()))?;
        let path = dir.join("trace.json");
        let file = std::fs::File::create(&path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let n = skyweave_cli::chrome_trace::write(&profile, args.trace_frames, file)
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {} ({n} trace events)", path.display());
        let path = dir.join("breakdown.png");
        let ours = summary.breakdown;
        let (mut one, mut several) = (None, None);
        for b in ours.iter().chain(beside.iter()) {
            match b.drones {
                1 => one = one.or(Some(*b)),
                _ => several = several.or(Some(*b)),
            }
        }
        skyweave_cli::breakdown_plot::write_png(one.as_ref(), several.as_ref(), &path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!(
            "wrote {} and {}",
            path.display(),
            dir.join("summary.json").display()
        );
    }
    Ok(())
}
