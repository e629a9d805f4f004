//! `skyweave replay FILE`: publishes a recording back into a fabric, every message as it
//! was recorded (origin, trace and all), on the topic it was recorded from.
//!
//! - `--speed 1.0` (the default) keeps the recorded pace, `--speed N` is N times faster,
//!   `--speed max` sends each message as soon as its consumers have taken the one before:
//!   a frame once every receiver acknowledged it, detections once the tracker and then the
//!   localizer published that frame's tracks and targets, tracks once the localizer
//!   published its targets (for at most `--answer-timeout` in all); other topics go as fast
//!   as they are read.
//! - `--topics GLOB,...` replays only those topics (`drone/*/detections`: the live
//!   trackers, localizers and global tracker run on the recorded detections).
//! - `--live` sends frames as a camera would now: paced by their capture times (the
//!   camera's clock, not when the recorder took them), each frame's capture time and trace
//!   stamps moved by the time from its recorded send to its replayed one (the recorded
//!   capture -> send gap is kept), so that the ground station's latency is measured from the
//!   replay (`cargo xtask soak --replay`).
//! - `--loops N` (frames only, as `--live`) replays the file N times (0: until stopped);
//!   each pass after the first adds (the largest recorded sequence number + 1) x pass to
//!   the frames' sequence numbers, so the consumers see one stream that goes on (other
//!   messages would repeat their sequence numbers and stamps).
//!
//! A recording that ends in a torn chunk (a recorder killed with SIGKILL) is replayed up to
//! it and the tear is reported. A message that does not decode is counted, named once in
//! the log and skipped; the rest goes on.

use std::any::Any;
use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use ipc_types::ports::{FrameSender, Receiver, Sender};
use ipc_types::{
    DeploymentConfig, Frame, Message, Targets, Topic, TopicId, TopicVisitor, Traced, Tracks, topic,
};
use runtime::ServiceRuntime;
use skyweave_cli::recording::{
    Codec, MESSAGE_ENCODING, Recording, SCHEMA_VERSION, TopicFilter, codec_of, decode_frame,
    schema_of,
};

/// `--speed`: a factor of the recorded pace, or as fast as the consumers take it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    Factor(f64),
    Max,
}

impl std::str::FromStr for Speed {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max" {
            return Ok(Self::Max);
        }
        match s.strip_suffix('x').unwrap_or(s).parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 => Ok(Self::Factor(f)),
            _ => Err(format!("{s:?}: want a factor above 0 (1.0, 4) or max")),
        }
    }
}

/// `skyweave replay`'s arguments.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The MCAP recording (from `skyweave record`).
    pub file: PathBuf,
    /// The fabric to publish into (its sizing must match the consumers').
    #[arg(
        long = "config",
        value_name = "CONFIG",
        default_value = "configs/default.toml"
    )]
    pub config_path: PathBuf,
    /// 1.0 = the recorded pace, N = N times faster, max = as fast as the consumers take it.
    #[arg(long, default_value = "1.0")]
    pub speed: Speed,
    /// Only these topics: comma-separated globs such as drone/*/detections.
    #[arg(long, value_parser = TopicFilter::parse)]
    pub topics: Option<TopicFilter>,
    /// Before the first message, wait this long at most for every replayed topic to have a
    /// subscriber.
    #[arg(long, default_value = "5s", value_parser = skyweave_cli::parse_duration)]
    pub wait: Duration,
    /// Under --speed max, how long to wait for a consumer's answer before going on.
    #[arg(long, default_value = "1s", value_parser = skyweave_cli::parse_duration)]
    pub answer_timeout: Duration,
    /// Unit name (node name and health topic).
    #[arg(long, default_value = "replay")]
    pub name: String,
    /// Frames as a camera's now: capture time and trace stamps moved to the replay's clock.
    #[arg(long)]
    pub live: bool,
    /// Replay the file this many times (0: until stopped); frames only.
    #[arg(long, default_value = "1")]
    pub loops: u64,
}

/// What publishing one recorded message did.
enum Sent {
    /// Sent; the consumers' answer to wait for under `--speed max`, if any (the seq).
    Ok(Option<u64>),
    /// The message did not decode (counted and skipped).
    Invalid(String),
}

/// One replayed topic, whatever it carries.
trait Output {
    fn publish(&self, data: &[u8]) -> Result<Sent>;
    fn subscribers(&self) -> usize;
    /// Under `--speed max`: waits until the consumers took the message of `seq`; false on
    /// timeout.
    fn await_answer(&self, seq: u64, timeout: Duration) -> bool;
    /// The time to pace this message by, when it is not its log time: a `--live` frame's
    /// capture time (the camera's clock, not when the recorder took it).
    fn pace_ns(&self, _data: &[u8]) -> Option<u64> {
        None
    }
    /// Whether `--live` and `--loops` apply (frames only).
    fn can_loop(&self) -> bool {
        false
    }
    /// Before pass `pass` (from 1) of `--loops`: frames move their sequence numbers on.
    fn next_pass(&self, _pass: u64) {}
}

struct FrameOutput {
    tx: FrameSender,
    /// The largest frame the fabric's camera of this drone takes.
    max_bytes: usize,
    /// `--live`: stamps moved to the replay's clock.
    live: bool,
    /// Added to every sequence number (`--loops`: the pass times the stream's span).
    seq_offset: std::cell::Cell<u64>,
    /// The largest recorded sequence number sent so far.
    max_seq: std::cell::Cell<u64>,
}

/// Moves a recorded frame's capture time and trace stamps to `now_ns`: the last stamp
/// (the recorded send) becomes `now_ns`, every other by the same shift, so the recorded
/// gaps between them are kept.
fn restamp(h: &mut ipc_types::FrameHeader, now_ns: u64) {
    let last = h
        .trace
        .stamps_ns
        .iter()
        .copied()
        .chain([h.origin.capture_ns])
        .max()
        .unwrap_or(0);
    let shift = |t: u64| {
        if t == 0 {
            0
        } else {
            now_ns.saturating_sub(last - t)
        }
    };
    h.origin.capture_ns = shift(h.origin.capture_ns);
    for t in &mut h.trace.stamps_ns {
        *t = shift(*t);
    }
}

impl Output for FrameOutput {
    fn publish(&self, data: &[u8]) -> Result<Sent> {
        let (mut h, px) = match decode_frame(data) {
            Ok(f) => f,
            Err(e) => return Ok(Sent::Invalid(e.to_string())),
        };
        if let Err(e) = h.validate(px.len()) {
            return Ok(Sent::Invalid(e.to_string()));
        }
        if px.len() > self.max_bytes {
            return Ok(Sent::Invalid(format!(
                "a frame of {} bytes is larger than this fabric's camera takes ({} bytes)",
                px.len(),
                self.max_bytes
            )));
        }
        self.max_seq.set(self.max_seq.get().max(h.origin.seq));
        h.origin.seq += self.seq_offset.get();
        let live = self.live;
        self.tx.publish(px.len(), |hdr, out| {
            out.copy_from_slice(px);
            if live {
                restamp(&mut h, ipc_types::monotonic_ns());
            }
            *hdr = h;
        })?;
        Ok(Sent::Ok(Some(h.origin.seq)))
    }

    fn subscribers(&self) -> usize {
        self.tx.subscribers()
    }

    fn await_answer(&self, _seq: u64, timeout: Duration) -> bool {
        let n = self.tx.subscribers();
        n == 0 || self.tx.wait_consumed(n, timeout) >= n
    }

    fn pace_ns(&self, data: &[u8]) -> Option<u64> {
        if !self.live {
            return None;
        }
        decode_frame(data)
            .ok()
            .map(|(h, _)| h.origin.capture_ns)
            .filter(|t| *t > 0)
    }

    fn can_loop(&self) -> bool {
        true
    }

    fn next_pass(&self, pass: u64) {
        self.seq_offset.set((self.max_seq.get() + 1) * pass);
    }
}

/// One stage that answers a replayed message: its output for the same frame.
enum Stage {
    Tracks(Receiver<Tracks>),
    Targets(Receiver<Targets>),
}

/// Where the consumers of a topic answer: each later stage's output for the same frame,
/// down to the localizer, so that a stage downstream of the first is not outrun (its buffer
/// would drop the oldest messages, and the global tracker would fuse fewer steps).
struct Answer(Vec<Stage>);

impl Answer {
    /// The answers to wait for after a message on `id`, up to the first stage whose topic is
    /// itself replayed (its messages come from the recording, not from a consumer).
    fn open(rt: &ServiceRuntime, id: TopicId, replayed: &HashSet<TopicId>) -> Result<Self> {
        let mut stages = Vec::new();
        if let TopicId::Detections(d) = id {
            if replayed.contains(&TopicId::Tracks(d)) {
                return Ok(Self(stages));
            }
            stages.push(Stage::Tracks(rt.fabric().receiver(topic::tracks(d))?));
        }
        if let TopicId::Detections(d) | TopicId::Tracks(d) = id
            && !replayed.contains(&TopicId::Targets(d))
        {
            stages.push(Stage::Targets(rt.fabric().receiver(topic::targets(d))?));
        }
        Ok(Self(stages))
    }

    fn none() -> Self {
        Self(Vec::new())
    }

    /// Waits until every stage with a publisher answered `seq`, within `timeout` in all.
    fn wait(&self, seq: u64, timeout: Duration) -> bool {
        fn wait_on<T: Message + Traced>(rx: &Receiver<T>, seq: u64, deadline: Instant) -> bool {
            if rx.publishers() == 0 {
                return true;
            }
            loop {
                while let Ok(Some(s)) = rx.receive() {
                    if s.payload().seq() >= seq {
                        return true;
                    }
                }
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return false;
                }
                let _ = rx.listener().timed_wait(|_| {}, left);
            }
        }
        let deadline = Instant::now() + timeout;
        self.0.iter().all(|stage| match stage {
            Stage::Tracks(rx) => wait_on(rx, seq, deadline),
            Stage::Targets(rx) => wait_on(rx, seq, deadline),
        })
    }
}

struct MessageOutput<T: Message> {
    tx: Sender<T>,
    codec: Codec,
    answer: Answer,
    seq_of: fn(&T) -> Option<u64>,
}

impl<T: Message> Output for MessageOutput<T> {
    fn publish(&self, data: &[u8]) -> Result<Sent> {
        let mut sample = self.tx.loan()?;
        let m: &mut T = sample.payload_mut();
        if let Err(e) = self.codec.decode(data, m as &mut dyn Any) {
            // The loan goes back unsent.
            return Ok(Sent::Invalid(e.to_string()));
        }
        let seq = (self.seq_of)(sample.payload());
        self.tx.send(sample)?;
        Ok(Sent::Ok(seq))
    }

    fn subscribers(&self) -> usize {
        self.tx.subscribers()
    }

    fn await_answer(&self, seq: u64, timeout: Duration) -> bool {
        self.answer.wait(seq, timeout)
    }
}

/// Opens a topic with the sender its type needs (the type comes from the topic).
struct Open<'a> {
    rt: &'a ServiceRuntime,
    cfg: &'a DeploymentConfig,
    max: bool,
    /// `--live`.
    live: bool,
    /// Every topic this replay publishes.
    replayed: &'a HashSet<TopicId>,
}

impl Open<'_> {
    fn codec<T: 'static>(topic: TopicId) -> Result<Codec> {
        codec_of::<T>()
            .with_context(|| format!("{topic}: no wire codec for {}", std::any::type_name::<T>()))
    }

    fn answer(&self, id: TopicId) -> Result<Answer> {
        if self.max {
            Answer::open(self.rt, id, self.replayed)
        } else {
            Ok(Answer::none())
        }
    }
}

impl TopicVisitor for Open<'_> {
    type Output = Result<Box<dyn Output>>;

    fn frame(self, topic: Topic<Frame>) -> Self::Output {
        let bytes = topic
            .drone()
            .and_then(|d| self.cfg.drone(d))
            .map(|d| self.cfg.camera_of(d).frame_bytes())
            .unwrap_or_else(|| self.cfg.camera.frame_bytes());
        Ok(Box::new(FrameOutput {
            tx: self.rt.fabric().frame_sender(topic, bytes)?,
            max_bytes: bytes,
            live: self.live,
            seq_offset: std::cell::Cell::new(0),
            max_seq: std::cell::Cell::new(0),
        }))
    }

    fn traced<T: Message + Traced>(self, topic: Topic<T>) -> Self::Output {
        Ok(Box::new(MessageOutput::<T> {
            tx: self.rt.fabric().sender(topic)?,
            codec: Self::codec::<T>(topic.id())?,
            answer: self.answer(topic.id())?,
            seq_of: |m| Some(m.seq()),
        }))
    }

    fn plain<T: Message>(self, topic: Topic<T>) -> Self::Output {
        Ok(Box::new(MessageOutput::<T> {
            tx: self.rt.fabric().sender(topic)?,
            codec: Self::codec::<T>(topic.id())?,
            answer: Answer::none(),
            seq_of: |_| None,
        }))
    }
}

/// A recorded channel to replay.
struct Channel {
    topic: TopicId,
    output: Box<dyn Output>,
    sent: u64,
    invalid: u64,
}

/// The channels of the recording (from its summary, or from a first pass over a file
/// without one), checked against this build's schemas.
fn channels_of(rec: &Recording) -> Result<BTreeMap<u16, std::sync::Arc<mcap::Channel<'static>>>> {
    if let Some(s) = rec.summary() {
        return Ok(s.channels.into_iter().collect());
    }
    let mut out = BTreeMap::new();
    rec.for_each(|m| {
        out.entry(m.channel.id).or_insert_with(|| m.channel.clone());
        true
    });
    Ok(out)
}

fn check_schema(file: &str, ch: &mcap::Channel<'_>, topic: TopicId) -> Result<()> {
    let (want, _) = schema_of(topic).with_context(|| format!("{topic}: no wire codec"))?;
    let got = ch.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("");
    let version = ch.metadata.get("schema_version").map(String::as_str);
    if ch.message_encoding != MESSAGE_ENCODING || got != want {
        bail!(
            "{file}: channel {} carries {:?} in {:?}; this build replays {want} in {MESSAGE_ENCODING}",
            ch.topic,
            got,
            ch.message_encoding
        );
    }
    if version != Some(SCHEMA_VERSION.to_string().as_str()) {
        bail!(
            "{file}: channel {} is schema version {}; this build reads version {SCHEMA_VERSION}",
            ch.topic,
            version.unwrap_or("(none)")
        );
    }
    Ok(())
}

/// Replays `args.file` into the fabric of `config`.
pub fn run(args: ReplayArgs, config: &DeploymentConfig) -> Result<()> {
    let rec = Recording::open(&args.file)?;
    let file = args.file.display().to_string();
    let filter = args.topics.clone().unwrap_or_else(TopicFilter::all);
    let mut rt = ServiceRuntime::join(&args.name, config).map_err(|e| anyhow::anyhow!("{e}"))?;
    let max = args.speed == Speed::Max;
    let mut chosen = Vec::new();
    for (id, ch) in channels_of(&rec)? {
        if !filter.matches(&ch.topic) {
            continue;
        }
        let Some(topic) = TopicId::parse(&ch.topic) else {
            tracing::warn!(
                "{file}: channel {} is no skyweave topic; left out",
                ch.topic
            );
            continue;
        };
        check_schema(&file, &ch, topic)?;
        chosen.push((id, topic));
    }
    let replayed: HashSet<TopicId> = chosen.iter().map(|(_, t)| *t).collect();
    let mut channels: BTreeMap<u16, Channel> = BTreeMap::new();
    for (id, topic) in chosen {
        let output = topic.visit(Open {
            rt: &rt,
            cfg: config,
            max,
            live: args.live,
            replayed: &replayed,
        })?;
        channels.insert(
            id,
            Channel {
                topic,
                output,
                sent: 0,
                invalid: 0,
            },
        );
    }
    if channels.is_empty() {
        bail!("{file}: no recorded channel matches --topics");
    }
    if (args.loops != 1 || args.live)
        && let Some(c) = channels.values().find(|c| !c.output.can_loop())
    {
        bail!(
            "{file}: --loops and --live replay frames only, and {} is no frame topic \
             (narrow --topics to drone/*/frame)",
            c.topic
        );
    }

    // Consumers first: a message sent before its subscriber exists is lost.
    let deadline = Instant::now() + args.wait;
    while channels.values().any(|c| c.output.subscribers() == 0) && Instant::now() < deadline {
        if rt.fabric().node().wait(Duration::from_millis(20)).is_err() {
            return Ok(());
        }
    }
    let lonely: Vec<String> = channels
        .values()
        .filter(|c| c.output.subscribers() == 0)
        .map(|c| c.topic.to_string())
        .collect();
    if !lonely.is_empty() {
        tracing::warn!(
            "no subscriber after {:?} on {}; replayed anyway",
            args.wait,
            lonely.join(", ")
        );
    }
    println!(
        "replaying {} topics from {file} at {}",
        channels.len(),
        match args.speed {
            Speed::Max => "the consumers' pace".to_string(),
            Speed::Factor(f) => format!("{f}x the recorded pace"),
        }
    );
    let ids = [
        rt.counters.register("messages"),
        rt.counters.register("invalid"),
        rt.counters.register("unanswered"),
    ];
    let health_every = Duration::from_millis(config.fabric.health_interval_ms.max(50));
    let mut last_health = Instant::now();
    let started = Instant::now();
    let (mut sent, mut invalid, mut unanswered) = (0u64, 0u64, 0u64);
    let mut stopped = false;
    let mut failed: Option<anyhow::Error> = None;
    let period = Duration::from_secs_f64(1.0 / config.fabric.rate_hz.max(1.0));
    let mut pass = 0u64;
    let mut tail;
    loop {
        let pass_started = Instant::now();
        let mut first_log: Option<u64> = None;
        tail = rec.for_each(|m| {
            let Some(c) = channels.get_mut(&m.channel.id) else {
                return true;
            };
            if let Speed::Factor(f) = args.speed {
                let at = c.output.pace_ns(&m.data).unwrap_or(m.log_time);
                let t0 = *first_log.get_or_insert(at);
                let due =
                    pass_started + Duration::from_secs_f64(at.saturating_sub(t0) as f64 / 1e9 / f);
                loop {
                    let left = due.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    // Sleeps through the node, so SIGTERM / SIGINT end the replay.
                    if rt.fabric().node().wait(left.min(health_every)).is_err() {
                        stopped = true;
                        return false;
                    }
                    if last_health.elapsed() >= health_every {
                        last_health = Instant::now();
                        rt.publish_health();
                    }
                }
            }
            match c.output.publish(&m.data) {
                Ok(Sent::Ok(answer)) => {
                    c.sent += 1;
                    sent += 1;
                    if let (true, Some(seq)) = (max, answer)
                        && !c.output.await_answer(seq, args.answer_timeout)
                    {
                        unanswered += 1;
                    }
                }
                Ok(Sent::Invalid(e)) => {
                    if c.invalid == 0 {
                        tracing::warn!(
                            "{file}: message {} on {} does not decode, skipped \
                             (and any more like it): {e}",
                            m.sequence,
                            c.topic
                        );
                    }
                    c.invalid += 1;
                    invalid += 1;
                }
                Err(e) => {
                    failed = Some(e.context(format!("publishing on {}", c.topic)));
                    return false;
                }
            }
            if last_health.elapsed() >= health_every {
                last_health = Instant::now();
                for (id, v) in ids.iter().zip([sent, invalid, unanswered]) {
                    rt.counters.set(*id, v);
                }
                rt.publish_health();
            }
            if max && rt.fabric().node().wait(Duration::ZERO).is_err() {
                stopped = true;
                return false;
            }
            true
        });
        pass += 1;
        if stopped
            || failed.is_some()
            || tail.torn.is_some()
            || (args.loops != 0 && pass >= args.loops)
        {
            break;
        }
        for c in channels.values() {
            c.output.next_pass(pass);
        }
        // One frame period between the last frame of a pass and the first of the next.
        if rt.fabric().node().wait(period).is_err() {
            stopped = true;
            break;
        }
    }
    if let Some(e) = failed {
        return Err(e);
    }
    for (id, v) in ids.iter().zip([sent, invalid, unanswered]) {
        rt.counters.set(*id, v);
    }
    rt.publish_health();
    for c in channels.values() {
        println!("  {}: {} sent, {} invalid", c.topic, c.sent, c.invalid);
    }
    println!(
        "replayed {sent} messages ({invalid} invalid, {unanswered} unanswered) in {:.2} s, {pass} pass{}{}",
        started.elapsed().as_secs_f64(),
        if pass == 1 { "" } else { "es" },
        if stopped {
            " (stopped by a signal)"
        } else {
            ""
        }
    );
    if let Some(t) = tail.torn {
        println!(
            "{file} ends in a torn chunk after {} messages: {t}",
            tail.messages
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speeds() {
        assert_eq!("1.0".parse(), Ok(Speed::Factor(1.0)));
        assert_eq!("4".parse(), Ok(Speed::Factor(4.0)));
        assert_eq!("2x".parse(), Ok(Speed::Factor(2.0)));
        assert_eq!("max".parse(), Ok(Speed::Max));
        assert!("0".parse::<Speed>().is_err());
        assert!("-1".parse::<Speed>().is_err());
        assert!("fast".parse::<Speed>().is_err());
    }
}
