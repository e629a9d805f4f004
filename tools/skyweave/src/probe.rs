//! `skyweave probe`: subscribes to topics and reports rates, hop latency (the publisher's own
//! send stamp, e.g. `tracker.send` on `drone/{d}/tracks`, to the probe's receipt), age (the
//! capture stamp to receipt) and losses. Its figures are also published as health counters,
//! so `skyweave status` and `skyweave up --summary` see them.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use ipc_types::ports::{FrameReceiver, Receiver};
use ipc_types::{
    DeploymentConfig, Frame, Message, Stage, Topic, TopicId, TopicVisitor, Traced, monotonic_ns,
};
use runtime::{Event, Flow, ServiceRuntime};
use skyweave_cli::profiling::send_stage;
use skyweave_cli::stats::StreamStats;

/// One probed topic, whatever it carries.
trait Input {
    fn listener(&self) -> &Listener<ipc::Service>;
    /// Takes everything queued into `stats`; keeps a copy of the newest frame in `keep`
    /// when one is asked for (snapshots only, off the measured path).
    fn drain(&self, stats: &mut TotalAndWindow, keep: Option<&mut Option<Snapshot>>);
}

struct FrameInput(FrameReceiver);
/// A message topic and the stamp its publisher writes last, just before it sends.
struct MessageInput<T: Message>(Receiver<T>, Stage);

impl Input for FrameInput {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }

    fn drain(&self, stats: &mut TotalAndWindow, mut keep: Option<&mut Option<Snapshot>>) {
        // Every frame is measured, not only the newest: the probe reports what the fabric
        // delivers.
        while let Ok(Some(s)) = self.0.receive() {
            let h = *s.user_header();
            if h.validate(s.payload().len()).is_err() {
                stats.total.invalid += 1;
                stats.window.invalid += 1;
                continue;
            }
            record(stats, &h, Stage::IngestSend);
            if let Some(slot) = keep.as_deref_mut() {
                *slot = Some(Snapshot {
                    header: h,
                    pixels: s.payload().to_vec(),
                });
            }
        }
    }
}

impl<T: Message + Traced> Input for MessageInput<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }

    fn drain(&self, stats: &mut TotalAndWindow, _keep: Option<&mut Option<Snapshot>>) {
        while let Ok(Some(s)) = self.0.receive() {
            record(stats, s.payload(), self.1);
        }
    }
}

/// Opens a topic with the receiver its type needs (the type comes from the topic).
struct Open<'a>(&'a ServiceRuntime);

impl TopicVisitor for Open<'_> {
    type Output = Result<Box<dyn Input>>;

    fn frame(self, topic: Topic<Frame>) -> Self::Output {
        Ok(Box::new(FrameInput(self.0.fabric().frame_receiver(topic)?)))
    }

    fn traced<T: Message + Traced>(self, topic: Topic<T>) -> Self::Output {
        let send = send_stage(&topic.id())
            .with_context(|| format!("probe knows no send stamp of {topic}"))?;
        Ok(Box::new(MessageInput(
            self.0.fabric().receiver(topic)?,
            send,
        )))
    }

    fn plain<T: Message>(self, topic: Topic<T>) -> Self::Output {
        anyhow::bail!("probe does not measure {topic} (it carries no trace)")
    }
}

/// A copy of one frame, for a saved mosaic.
struct Snapshot {
    header: ipc_types::FrameHeader,
    pixels: Vec<u8>,
}

/// Saves 2x2 mosaics of the first four frame topics (drone order: top-left, top-right,
/// bottom-left, bottom-right), as the detector will see them.
struct Snapshotter {
    dir: std::path::PathBuf,
    every: Duration,
    last: Option<Instant>,
    armed: bool,
    slots: Vec<Option<Snapshot>>,
    saved: u32,
}

impl Snapshotter {
    fn due(&mut self) -> bool {
        if !self.armed && self.last.is_none_or(|t| t.elapsed() >= self.every) {
            self.armed = true;
            self.slots.iter_mut().for_each(|s| *s = None);
        }
        self.armed
    }

    fn try_save(&mut self) -> Result<Option<std::path::PathBuf>> {
        if !self.armed || self.slots.iter().any(|s| s.is_none()) {
            return Ok(None);
        }
        let (w, h) = self.slots.iter().flatten().fold((0, 0), |(w, h), s| {
            (w.max(s.header.width), h.max(s.header.height))
        });
        let mut img = image::RgbImage::new(w * 2, h * 2);
        for (q, s) in self.slots.iter().flatten().enumerate().take(4) {
            let (ox, oy) = ((q as u32 % 2) * w, (q as u32 / 2) * h);
            let stride = s.header.stride as usize;
            for y in 0..s.header.height {
                for x in 0..s.header.width {
                    let i = y as usize * stride + x as usize * 3;
                    img.put_pixel(
                        ox + x,
                        oy + y,
                        image::Rgb([s.pixels[i], s.pixels[i + 1], s.pixels[i + 2]]),
                    );
                }
            }
        }
        std::fs::create_dir_all(&self.dir)?;
        let seq = self.slots[0]
            .as_ref()
            .map(|s| s.header.origin.seq)
            .unwrap_or(0);
        let path = self
            .dir
            .join(format!("mosaic-{:02}-seq{seq}.png", self.saved));
        img.save(&path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        self.saved += 1;
        self.armed = false;
        self.last = Some(Instant::now());
        Ok(Some(path))
    }
}

/// The whole run's figures and the current reporting window's.
#[derive(Default)]
struct TotalAndWindow {
    total: StreamStats,
    window: StreamStats,
}

/// Records one message received now: its hop from the `send_stage` stamp (none when the
/// message lacks it: no other stamp stands in for it), its age from its capture.
fn record<T: Traced>(stats: &mut TotalAndWindow, m: &T, send_stage: Stage) {
    let now = monotonic_ns();
    let hop = m.trace().get(send_stage).and_then(|t| now.checked_sub(t));
    let age = (m.capture_ns() > 0).then(|| now.saturating_sub(m.capture_ns()));
    stats.total.record(m.seq(), now, hop, age);
    stats.window.record(m.seq(), now, hop, age);
    stats.total.items += m.items() as u64;
    stats.window.items += m.items() as u64;
}

/// The prefix of a topic's health counters.
fn short_name(topic: &TopicId) -> String {
    match topic {
        TopicId::Frame(d) => format!("d{d}.frame"),
        TopicId::Detections(d) => format!("d{d}.det"),
        TopicId::Embeddings(d) => format!("d{d}.emb"),
        TopicId::Tracks(d) => format!("d{d}.trk"),
        TopicId::TrackEmbeddings(d) => format!("d{d}.temb"),
        TopicId::Targets(d) => format!("d{d}.tgt"),
        TopicId::Command(d) => format!("d{d}.cmd"),
        TopicId::Select(d) => format!("d{d}.sel"),
        TopicId::Pose(d) => format!("d{d}.pose"),
        TopicId::GlobalTracks => "global".into(),
        TopicId::SimTruth => "truth".into(),
    }
}

/// `skyweave probe`'s arguments.
#[derive(Debug, clap::Args)]
pub struct ProbeArgs {
    /// Topics such as drone/0/frame, drone/1/detections, global/tracks (default: all frames).
    pub topics: Vec<String>,
    #[arg(
        long = "config",
        value_name = "CONFIG",
        default_value = "configs/default.toml"
    )]
    pub config_path: std::path::PathBuf,
    /// Stop after this long.
    #[arg(long = "for", value_parser = skyweave_cli::parse_duration)]
    pub duration: Option<Duration>,
    /// Print a report this often.
    #[arg(long, default_value = "5s", value_parser = skyweave_cli::parse_duration)]
    pub every: Duration,
    /// Unit name (node name and health topic).
    #[arg(long, default_value = "probe")]
    pub name: String,
    /// Save a 2x2 mosaic of the first four frame topics into DIR every report.
    #[arg(long, value_name = "DIR")]
    pub snapshot: Option<std::path::PathBuf>,
}

/// Probes the topics of `config`, the config loaded from `args.config_path`.
pub fn run(args: ProbeArgs, config: &DeploymentConfig) -> Result<()> {
    let topics: Vec<TopicId> = if args.topics.is_empty() {
        config.drones.iter().map(|d| TopicId::Frame(d.id)).collect()
    } else {
        args.topics
            .iter()
            .map(|t| {
                TopicId::parse(t).with_context(|| {
                    format!("unknown topic {t:?} (e.g. drone/0/frame, global/tracks)")
                })
            })
            .collect::<Result<_>>()?
    };
    let mut rt = ServiceRuntime::new(&args.name, config)?;
    let mut inputs = Vec::new();
    let mut ids = Vec::new();
    // Counter names must be 'static; a probe registers a handful once per process.
    let leak = |s: String| -> &'static str { Box::leak(s.into_boxed_str()) };
    for topic in &topics {
        inputs.push(topic.visit(Open(&rt))?);
        let n = short_name(topic);
        ids.push([
            rt.counters.register(leak(format!("{n}.msgs"))),
            rt.counters.register(leak(format!("{n}.missed"))),
            rt.counters.register(leak(format!("{n}.invalid"))),
            rt.counters.register(leak(format!("{n}.rate_mhz"))),
            rt.counters.register(leak(format!("{n}.hop_p50_us"))),
            rt.counters.register(leak(format!("{n}.hop_p99_us"))),
            rt.counters.register(leak(format!("{n}.items"))),
            rt.counters.register(leak(format!("{n}.age_p50_us"))),
        ]);
    }
    let listeners: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(i, input)| (i, input.listener()))
        .collect();
    let mut stats: Vec<TotalAndWindow> = topics.iter().map(|_| TotalAndWindow::default()).collect();
    let frame_topics: Vec<usize> = topics
        .iter()
        .enumerate()
        .filter(|(_, t)| matches!(t, TopicId::Frame(_)))
        .map(|(i, _)| i)
        .take(4)
        .collect();
    let mut snap = args.snapshot.clone().map(|dir| Snapshotter {
        dir,
        every: args.every,
        last: None,
        armed: false,
        slots: frame_topics.iter().map(|_| None).collect(),
        saved: 0,
    });

    let started = Instant::now();
    let mut last_report = Instant::now();
    let (every, duration) = (args.every, args.duration);
    rt.run(&listeners, Some(Duration::from_millis(100)), |event, rt| {
        match event {
            Event::Input(i) => {
                let slot = match (&mut snap, frame_topics.iter().position(|&t| t == i)) {
                    (Some(s), Some(q)) => s.due().then(|| &mut s.slots[q]),
                    _ => None,
                };
                inputs[i].drain(&mut stats[i], slot);
                if let Some(s) = &mut snap {
                    match s.try_save() {
                        Ok(Some(p)) => println!("saved {}", p.display()),
                        Ok(None) => {}
                        Err(e) => rt.counters.problem("snapshot_failed", format!("{e:#}")),
                    }
                }
            }
            Event::Tick => {
                for (s, ids) in stats.iter().zip(&ids) {
                    let t = &s.total;
                    rt.counters.set(ids[0], t.messages);
                    rt.counters.set(ids[1], t.missed);
                    rt.counters.set(ids[2], t.invalid);
                    rt.counters.set(ids[3], (t.rate_hz() * 1000.0) as u64);
                    rt.counters
                        .set(ids[4], t.hop_percentile_us(50.0).unwrap_or(0.0) as u64);
                    rt.counters
                        .set(ids[5], t.hop_percentile_us(99.0).unwrap_or(0.0) as u64);
                    rt.counters.set(ids[6], t.items);
                    rt.counters
                        .set(ids[7], t.age_percentile_us(50.0).unwrap_or(0.0) as u64);
                }
                if last_report.elapsed() >= every {
                    last_report = Instant::now();
                    for (s, topic) in stats.iter_mut().zip(&topics) {
                        println!("{}", report_line(topic, &s.window));
                        s.window.reset_window();
                    }
                }
                if duration.is_some_and(|d| started.elapsed() >= d) {
                    return Flow::Stop;
                }
            }
        }
        Flow::Continue
    })?;
    println!("-- totals --");
    for (s, topic) in stats.iter().zip(&topics) {
        println!("{}", report_line(topic, &s.total));
    }
    rt.publish_health();
    Ok(())
}

fn report_line(topic: &TopicId, s: &StreamStats) -> String {
    let f = |v: Option<f64>| v.map(|x| format!("{x:.0}")).unwrap_or_else(|| "-".into());
    let send = send_stage(topic).map(Stage::name).unwrap_or("?");
    format!(
        "{topic}: {} msgs, {} items, {:.1} Hz, hop ({send} .. probe) p50 {} us p99 {} us, age (capture .. probe) p50 {} us, missed {}, invalid {}",
        s.messages,
        s.items,
        s.rate_hz(),
        f(s.hop_percentile_us(50.0)),
        f(s.hop_percentile_us(99.0)),
        f(s.age_percentile_us(50.0)),
        s.missed,
        s.invalid
    )
}
