//! `skyweave record`: subscribes to every topic of a running fabric (or those `--topics`
//! names) and writes them to an MCAP file, one channel per topic, each message the bincode 2
//! encoding of its skyweave type (see `skyweave_cli::recording`). Frames are optional
//! (`--frames all|every:N|none`). Chunks are zstd-compressed and closed every
//! `--flush-every`, so a recorder killed with SIGKILL leaves a file that reads back up to
//! its last closed chunk; SIGTERM, SIGINT or the end of `--for` finish the file with its
//! summary and index.

use std::any::Any;
use std::cell::Cell;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use ipc_types::ports::{FrameReceiver, Receiver};
use ipc_types::{
    CounterId, DeploymentConfig, Frame, Message, Topic, TopicId, TopicVisitor, Traced, monotonic_ns,
};
use runtime::{Event, Flow, ServiceRuntime};
use skyweave_cli::recording::{
    Codec, FramePolicy, MESSAGE_ENCODING, METADATA_NAME, RecordingInfo, SCHEMA_ENCODING,
    SCHEMA_VERSION, TopicFilter, codec_of, encode_frame, fabric_topics, schema_of,
};

/// `skyweave record`'s arguments.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// The MCAP file to write (replaced if it exists).
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    #[arg(
        long = "config",
        value_name = "CONFIG",
        default_value = "configs/default.toml"
    )]
    pub config_path: PathBuf,
    /// Frames to keep: all, every:N (every Nth frame each drone's receiver takes) or none.
    #[arg(long, default_value = "none")]
    pub frames: FramePolicy,
    /// Only these topics: comma-separated globs such as drone/*/detections,global/tracks
    /// (default: every topic of the config's fabric).
    #[arg(long, value_parser = TopicFilter::parse)]
    pub topics: Option<TopicFilter>,
    /// Stop after this long (default: until SIGTERM or SIGINT).
    #[arg(long = "for", value_parser = skyweave_cli::parse_duration)]
    pub duration: Option<Duration>,
    /// Close the open chunk and write it out this often: what a SIGKILL may lose at most.
    #[arg(long, default_value = "1s", value_parser = skyweave_cli::parse_duration)]
    pub flush_every: Duration,
    /// Chunk size before compression, MiB (a chunk is also closed every --flush-every).
    #[arg(long, default_value_t = 4)]
    pub chunk_mib: u64,
    /// Unit name (node name and health topic).
    #[arg(long, default_value = "recorder")]
    pub name: String,
}

/// The MCAP file being written and what has gone into it.
struct Out {
    writer: mcap::Writer<BufWriter<File>>,
    buf: Vec<u8>,
    messages: u64,
    bytes: u64,
    frames: u64,
    frames_skipped: u64,
    frames_invalid: u64,
    encode_errors: u64,
}

impl Out {
    fn write(
        &mut self,
        channel: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
    ) -> Result<()> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time,
            publish_time,
        };
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .context("cannot write to the recording")?;
        self.messages += 1;
        self.bytes += self.buf.len() as u64;
        Ok(())
    }
}

/// One recorded topic, whatever it carries.
trait Input {
    fn listener(&self) -> &Listener<ipc::Service>;
    /// Takes everything queued and writes it.
    fn drain(&self, out: &mut Out) -> Result<()>;
}

struct MessageInput<T: Message> {
    rx: Receiver<T>,
    codec: Codec,
    channel: u16,
    seq: Cell<u32>,
    /// When the message left its publisher, if it says (its latest trace stamp).
    sent: fn(&T) -> Option<u64>,
}

impl<T: Message> Input for MessageInput<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.rx.listener()
    }

    fn drain(&self, out: &mut Out) -> Result<()> {
        while let Ok(Some(s)) = self.rx.receive() {
            let now = monotonic_ns();
            out.buf.clear();
            let m: &T = s.payload();
            if let Err(e) = self.codec.encode(m as &dyn Any, &mut out.buf) {
                out.encode_errors += 1;
                tracing::warn!(topic = self.rx.name(), "cannot encode a message: {e}");
                continue;
            }
            self.seq.set(self.seq.get().wrapping_add(1));
            out.write(
                self.channel,
                self.seq.get(),
                now,
                (self.sent)(m).unwrap_or(now),
            )?;
        }
        Ok(())
    }
}

struct FrameInput {
    rx: FrameReceiver,
    policy: FramePolicy,
    channel: u16,
    seq: Cell<u32>,
    /// Frames taken so far (what --frames every:N counts).
    taken: Cell<u64>,
}

impl Input for FrameInput {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.rx.listener()
    }

    fn drain(&self, out: &mut Out) -> Result<()> {
        while let Ok(Some(s)) = self.rx.receive() {
            let now = monotonic_ns();
            let h = *s.user_header();
            if let Err(e) = h.validate(s.payload().len()) {
                out.frames_invalid += 1;
                tracing::debug!(topic = self.rx.name(), "frame skipped: {e}");
                continue;
            }
            let keep = self.policy.keeps(self.taken.get());
            self.taken.set(self.taken.get() + 1);
            if !keep {
                out.frames_skipped += 1;
                continue;
            }
            out.buf.clear();
            if let Err(e) = encode_frame(&h, s.payload(), &mut out.buf) {
                out.encode_errors += 1;
                tracing::warn!(topic = self.rx.name(), "cannot encode a frame: {e}");
                continue;
            }
            self.seq.set(self.seq.get().wrapping_add(1));
            let sent = h.trace.get(ipc_types::Stage::IngestSend).unwrap_or(now);
            out.write(self.channel, self.seq.get(), now, sent)?;
            out.frames += 1;
        }
        Ok(())
    }
}

/// Opens a topic with the receiver its type needs (the type comes from the topic).
struct Open<'a> {
    rt: &'a ServiceRuntime,
    policy: FramePolicy,
    channel: u16,
}

impl Open<'_> {
    fn codec<T: 'static>(topic: TopicId) -> Result<Codec> {
        codec_of::<T>().with_context(|| {
            format!(
                "{topic}: no wire codec for {} (add it to skyweave_cli::recording)",
                std::any::type_name::<T>()
            )
        })
    }
}

impl TopicVisitor for Open<'_> {
    type Output = Result<Box<dyn Input>>;

    fn frame(self, topic: Topic<Frame>) -> Self::Output {
        Ok(Box::new(FrameInput {
            rx: self.rt.fabric().frame_receiver(topic)?,
            policy: self.policy,
            channel: self.channel,
            seq: Cell::new(0),
            taken: Cell::new(0),
        }))
    }

    fn traced<T: Message + Traced>(self, topic: Topic<T>) -> Self::Output {
        Ok(Box::new(MessageInput::<T> {
            rx: self.rt.fabric().receiver(topic)?,
            codec: Self::codec::<T>(topic.id())?,
            channel: self.channel,
            seq: Cell::new(0),
            sent: |m| m.trace().last_stamp(),
        }))
    }

    fn plain<T: Message>(self, topic: Topic<T>) -> Self::Output {
        Ok(Box::new(MessageInput::<T> {
            rx: self.rt.fabric().receiver(topic)?,
            codec: Self::codec::<T>(topic.id())?,
            channel: self.channel,
            seq: Cell::new(0),
            sent: |_| None,
        }))
    }
}

/// The topics to record: the fabric's, less those `--topics` leaves out, less frames under
/// `--frames none` (their receivers would take a frame subscriber's place for nothing).
fn chosen_topics(args: &RecordArgs, cfg: &DeploymentConfig) -> Vec<TopicId> {
    let filter = args.topics.clone().unwrap_or_else(TopicFilter::all);
    fabric_topics(cfg)
        .into_iter()
        .filter(|t| filter.matches(&t.to_string()))
        .filter(|t| !(matches!(t, TopicId::Frame(_)) && args.frames == FramePolicy::None))
        .collect()
}

fn create_writer(args: &RecordArgs) -> Result<mcap::Writer<BufWriter<File>>> {
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let file =
        File::create(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(args.chunk_mib.max(1) * 1024 * 1024))
        .profile("skyweave")
        .library(concat!("skyweave ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::with_capacity(1 << 20, file))
        .with_context(|| format!("cannot start the MCAP file {}", args.out.display()))
}

/// Records the fabric of `config`, the config loaded from `args.config_path`.
pub fn run(args: RecordArgs, config: &DeploymentConfig) -> Result<()> {
    let topics = chosen_topics(&args, config);
    anyhow::ensure!(
        !topics.is_empty(),
        "--topics matches none of the fabric's topics (e.g. drone/*/detections, global/tracks)"
    );
    let mut writer = create_writer(&args)?;
    let mut info = RecordingInfo {
        unix_offset_ns: unix_offset_ns(),
        ..Default::default()
    };
    info.entries
        .insert("config".into(), args.config_path.display().to_string());
    info.entries
        .insert("frames".into(), format!("{:?}", args.frames));
    info.entries.insert(
        "started".into(),
        humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string(),
    );
    info.entries
        .insert("clock".into(), "CLOCK_MONOTONIC ns".into());
    writer
        .write_metadata(&mcap::records::Metadata {
            name: METADATA_NAME.into(),
            metadata: info.to_metadata(),
        })
        .context("cannot write the recording's metadata")?;

    let mut rt = ServiceRuntime::join(&args.name, config).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut inputs: Vec<Box<dyn Input>> = Vec::new();
    // A topic whose receiver cannot be opened (every subscriber place of a full service is
    // taken) is named and left out; the others are recorded.
    let mut left_out = Vec::new();
    for &topic in &topics {
        let channel = inputs.len() as u16 + 1;
        let input = match topic.visit(Open {
            rt: &rt,
            policy: args.frames,
            channel,
        }) {
            Ok(i) => i,
            Err(e) => {
                tracing::warn!("{topic}: not recorded: {e:#}");
                left_out.push(topic.to_string());
                continue;
            }
        };
        let (schema, layout) = schema_of(topic)
            .with_context(|| format!("{topic}: no wire codec for its payload type"))?;
        let schema_id = writer.add_schema(schema, SCHEMA_ENCODING, layout.as_bytes())?;
        let mut meta = BTreeMap::from([("schema_version".into(), SCHEMA_VERSION.to_string())]);
        if let Some(d) = topic.drone() {
            meta.insert("drone".into(), d.to_string());
        }
        writer.add_channel_with_id(
            channel,
            schema_id,
            &topic.to_string(),
            MESSAGE_ENCODING,
            &meta,
        )?;
        inputs.push(input);
    }
    anyhow::ensure!(
        !inputs.is_empty(),
        "no topic could be subscribed to (left out: {})",
        left_out.join(", ")
    );
    let mut out = Out {
        writer,
        buf: Vec::with_capacity(1 << 20),
        messages: 0,
        bytes: 0,
        frames: 0,
        frames_skipped: 0,
        frames_invalid: 0,
        encode_errors: 0,
    };
    let ids: [CounterId; 6] = [
        rt.counters.register("messages"),
        rt.counters.register("bytes"),
        rt.counters.register("frames"),
        rt.counters.register("frames_skipped"),
        rt.counters.register("frames_invalid"),
        rt.counters.register("encode_errors"),
    ];
    let listeners: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(i, input)| (i, input.listener()))
        .collect();
    let started = Instant::now();
    let mut failed: Option<anyhow::Error> = None;
    let (flush_every, duration) = (args.flush_every, args.duration);
    let mut last_flush = Instant::now();
    // The tick closes chunks and checks --for; inputs wake the loop for everything else.
    let tick = flush_every.min(Duration::from_millis(500));
    let ended = rt.run(&listeners, Some(tick), |event, rt| {
        let r = match event {
            Event::Input(i) => inputs[i].drain(&mut out),
            Event::Tick => {
                for (id, v) in ids.iter().zip([
                    out.messages,
                    out.bytes,
                    out.frames,
                    out.frames_skipped,
                    out.frames_invalid,
                    out.encode_errors,
                ]) {
                    rt.counters.set(*id, v);
                }
                if duration.is_some_and(|d| started.elapsed() >= d) {
                    return Flow::Stop;
                }
                if last_flush.elapsed() >= flush_every {
                    last_flush = Instant::now();
                    out.writer.flush().context("cannot write to the recording")
                } else {
                    Ok(())
                }
            }
        };
        match r {
            Ok(()) => Flow::Continue,
            Err(e) => {
                failed = Some(e);
                Flow::Stop
            }
        }
    });
    // Whatever ended the loop, finish the file: what was written stays readable.
    let finish = out.writer.finish();
    let ended = ended?;
    if let Some(e) = failed {
        return Err(e.context(format!("recording {}", args.out.display())));
    }
    finish.with_context(|| format!("cannot finish {}", args.out.display()))?;
    std::io::Write::flush(&mut out.writer.into_inner())
        .with_context(|| format!("cannot finish {}", args.out.display()))?;
    let size = std::fs::metadata(&args.out).map(|m| m.len()).unwrap_or(0);
    println!(
        "recorded {} messages ({} frames, {} skipped by --frames) on {} topics in {:.1} s to {} ({:.1} MiB; {ended:?})",
        out.messages,
        out.frames,
        out.frames_skipped,
        inputs.len(),
        started.elapsed().as_secs_f64(),
        args.out.display(),
        size as f64 / (1024.0 * 1024.0),
    );
    if !left_out.is_empty() {
        println!(
            "not recorded (no subscriber place): {}",
            left_out.join(", ")
        );
    }
    Ok(())
}

/// `CLOCK_REALTIME - CLOCK_MONOTONIC` now, ns.
fn unix_offset_ns() -> i128 {
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i128)
        .unwrap_or(0);
    unix - monotonic_ns() as i128
}
