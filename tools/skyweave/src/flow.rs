//! `skyweave flow TOPIC... -- ACTION`: how long a topic's data takes to flow again after an
//! action (a kill, a restart). It waits until every topic flows, runs ACTION, and reports,
//! per topic, the time from ACTION's start until the first message from a publisher it had
//! not seen before the action (a restarted process opens a new publisher; a message the old
//! one sent before the kill landed does not count). For topics that carry ids (tracks,
//! targets, global tracks; tentative tracks left out) it also prints the ids before the
//! action and just after, so a caller sees whether tracks were kept across it; `--ids TOPIC`
//! watches a topic for its ids only (one whose publisher is not restarted, e.g. the tracks
//! while the detector restarts): its ids after are those of its first messages once every
//! waited-for topic is back.

use std::collections::BTreeSet;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use ipc_types::ports::{FrameReceiver, Receiver};
use ipc_types::{
    DeploymentConfig, Frame, GlobalTracks, Message, Targets, Topic, TopicId, TopicVisitor, Traced,
    TrackState, Tracks, monotonic_ns,
};
use runtime::{Event, Flow, ServiceRuntime};

/// Messages taken after the flow is back, for the ids printed as `ids_after`.
const AFTER_MESSAGES: usize = 10;

/// `skyweave flow`'s arguments.
#[derive(Debug, clap::Args)]
pub struct FlowArgs {
    /// Topics to watch, such as drone/2/tracks or global/tracks.
    #[arg(required = true)]
    pub topics: Vec<String>,
    #[arg(
        long = "config",
        value_name = "CONFIG",
        default_value = "configs/default.toml"
    )]
    pub config_path: std::path::PathBuf,
    /// Give up when a topic does not flow this long before the action, or this long after.
    #[arg(long, default_value = "30s", value_parser = skyweave_cli::parse_duration)]
    pub timeout: Duration,
    /// Also watch this topic's ids (not waited for); repeatable.
    #[arg(long = "ids", value_name = "TOPIC")]
    pub ids: Vec<String>,
    /// Unit name (node name and health topic).
    #[arg(long, default_value = "flow")]
    pub name: String,
    /// The command whose start is time zero (e.g. `systemctl kill -s KILL skyweave-detector`).
    #[arg(last = true, required = true)]
    pub action: Vec<String>,
}

/// One message as the watcher sees it.
struct Seen {
    publisher: UniquePublisherId,
    ids: Option<Vec<u64>>,
}

/// One watched topic, whatever it carries.
trait Input {
    fn listener(&self) -> &Listener<ipc::Service>;
    /// Everything queued, oldest first.
    fn drain(&self) -> Vec<Seen>;
}

struct FrameInput(FrameReceiver);
struct MessageInput<T: Message>(Receiver<T>);

impl Input for FrameInput {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self) -> Vec<Seen> {
        let mut out = Vec::new();
        while let Ok(Some(s)) = self.0.receive() {
            out.push(Seen {
                publisher: s.origin(),
                ids: None,
            });
        }
        out
    }
}

impl<T: Message + Traced> Input for MessageInput<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self) -> Vec<Seen> {
        let mut out = Vec::new();
        while let Ok(Some(s)) = self.0.receive() {
            out.push(Seen {
                publisher: s.origin(),
                ids: ids_of(s.payload()),
            });
        }
        out
    }
}

/// The ids a message reports: track ids of tracks and targets, global ids of global tracks.
/// A tentative track is left out: it is not an identity yet, and it ends at its first miss
/// whatever happens around it.
fn ids_of<T: Message>(m: &T) -> Option<Vec<u64>> {
    let any: &dyn std::any::Any = m;
    let identity = |state: u32| TrackState::from_wire(state) != Some(TrackState::Tentative);
    if let Some(t) = any.downcast_ref::<Tracks>() {
        let kept = t.tracks.iter().filter(|t| identity(t.state));
        return Some(kept.map(|t| t.id).collect());
    }
    if let Some(t) = any.downcast_ref::<Targets>() {
        let kept = t.targets.iter().filter(|t| identity(t.track_state));
        return Some(kept.map(|t| t.track_id).collect());
    }
    any.downcast_ref::<GlobalTracks>()
        .map(|g| g.tracks.iter().map(|t| t.global_id).collect())
}

struct Open<'a>(&'a ServiceRuntime);

impl TopicVisitor for Open<'_> {
    type Output = Result<Box<dyn Input>>;
    fn frame(self, topic: Topic<Frame>) -> Self::Output {
        Ok(Box::new(FrameInput(self.0.fabric().frame_receiver(topic)?)))
    }
    fn traced<T: Message + Traced>(self, topic: Topic<T>) -> Self::Output {
        Ok(Box::new(MessageInput(self.0.fabric().receiver(topic)?)))
    }
    fn plain<T: Message>(self, topic: Topic<T>) -> Self::Output {
        bail!("flow does not watch {topic} (its publisher runs on demand, not at the frame rate)")
    }
}

/// Where the watch is: before the action, after it (time zero), or every waited-for topic
/// back.
#[derive(Clone, Copy)]
enum Phase {
    Before,
    After(u64),
    Back,
}

/// What one topic did around the action.
#[derive(Default)]
struct Watch {
    /// Waited for (a positional topic), not only watched for ids.
    wait: bool,
    /// Publishers of the messages received before the action.
    before: Vec<UniquePublisherId>,
    ids_before: BTreeSet<u64>,
    /// Nanoseconds from the action's start to the first message of a new publisher.
    back_ns: Option<u64>,
    after: usize,
    ids_after: BTreeSet<u64>,
    /// The topic's messages carry ids.
    has_ids: bool,
}

impl Watch {
    fn take(&mut self, seen: Vec<Seen>, phase: Phase, now: u64) {
        for s in seen {
            self.has_ids |= s.ids.is_some();
            match phase {
                Phase::Before => {
                    if !self.before.contains(&s.publisher) {
                        self.before.push(s.publisher);
                    }
                    if let Some(ids) = s.ids {
                        self.ids_before = ids.into_iter().collect();
                    }
                    continue;
                }
                Phase::After(t0) if self.wait => {
                    if self.back_ns.is_none() && !self.before.contains(&s.publisher) {
                        self.back_ns = Some(now.saturating_sub(t0));
                    }
                }
                Phase::After(_) => continue,
                Phase::Back => {}
            }
            let counts = if self.wait {
                self.back_ns.is_some()
            } else {
                matches!(phase, Phase::Back)
            };
            if counts && self.after < AFTER_MESSAGES {
                self.after += 1;
                self.ids_after.extend(s.ids.into_iter().flatten());
            }
        }
    }

    fn done(&self) -> bool {
        self.after >= AFTER_MESSAGES
    }
}

fn id_list(ids: &BTreeSet<u64>) -> String {
    let v: Vec<String> = ids.iter().map(u64::to_string).collect();
    v.join(",")
}

/// Watches `args.topics` of `config` around `args.action`; exit code 0 when every topic came
/// back, 1 when one did not within the timeout.
pub fn run(args: FlowArgs, config: &DeploymentConfig) -> Result<i32> {
    let waited = args.topics.len();
    let topics: Vec<TopicId> = args
        .topics
        .iter()
        .chain(&args.ids)
        .map(|t| {
            TopicId::parse(t).with_context(|| {
                format!("unknown topic {t:?} (e.g. drone/0/tracks, global/tracks)")
            })
        })
        .collect::<Result<_>>()?;
    let mut rt = ServiceRuntime::new(&args.name, config)?;
    let inputs: Vec<Box<dyn Input>> = topics
        .iter()
        .map(|t| t.visit(Open(&rt)))
        .collect::<Result<_>>()?;
    let listeners: Vec<_> = inputs.iter().map(|i| i.listener()).enumerate().collect();
    let mut watches: Vec<Watch> = (0..topics.len())
        .map(|i| Watch {
            wait: i < waited,
            ..Watch::default()
        })
        .collect();
    let mut action_ns: Option<u64> = None;
    let mut child: Option<Child> = None;
    let mut deadline = Instant::now() + args.timeout;
    let mut failure: Option<String> = None;

    rt.run(&listeners, Some(Duration::from_millis(20)), |event, _rt| {
        let now = monotonic_ns();
        if let Event::Input(i) = event {
            let all_back = watches.iter().all(|w| !w.wait || w.back_ns.is_some());
            let phase = match action_ns {
                None => Phase::Before,
                Some(_) if all_back => Phase::Back,
                Some(t0) => Phase::After(t0),
            };
            watches[i].take(inputs[i].drain(), phase, now);
        }
        if let Some(c) = &mut child {
            match c.try_wait() {
                Ok(Some(s)) if !s.success() => {
                    failure = Some(format!("action {:?} failed: {s}", args.action));
                    return Flow::Stop;
                }
                Ok(Some(_)) => child = None,
                Ok(None) => {}
                Err(e) => {
                    failure = Some(format!("action {:?}: {e}", args.action));
                    return Flow::Stop;
                }
            }
        }
        if action_ns.is_none() && watches.iter().all(|w| !w.before.is_empty()) {
            action_ns = Some(monotonic_ns());
            match Command::new(&args.action[0])
                .args(&args.action[1..])
                .spawn()
            {
                Ok(c) => child = Some(c),
                Err(e) => {
                    failure = Some(format!("cannot run {:?}: {e}", args.action[0]));
                    return Flow::Stop;
                }
            }
            deadline = Instant::now() + args.timeout;
        }
        if action_ns.is_some() && child.is_none() && watches.iter().all(Watch::done) {
            return Flow::Stop;
        }
        if Instant::now() >= deadline {
            let quiet: Vec<String> = topics
                .iter()
                .zip(&watches)
                .filter(|(_, w)| match action_ns {
                    None => w.before.is_empty(),
                    Some(_) if w.wait => w.back_ns.is_none(),
                    Some(_) => w.after == 0,
                })
                .map(|(t, _)| t.to_string())
                .collect();
            let when = if action_ns.is_none() {
                "before the action"
            } else {
                "after the action"
            };
            if !quiet.is_empty() {
                failure = Some(format!(
                    "no flow on {} within {:?} {when}",
                    quiet.join(", "),
                    args.timeout
                ));
            }
            return Flow::Stop;
        }
        Flow::Continue
    })?;
    if let Some(mut c) = child {
        let _ = c.wait();
    }
    for (t, w) in topics.iter().zip(&watches) {
        let back = w
            .back_ns
            .map(|ns| format!("{:.1}", ns as f64 / 1e6))
            .unwrap_or_else(|| "-".into());
        let mut line = if w.wait {
            format!("flow {t} back_ms={back}")
        } else {
            format!("flow {t} watched")
        };
        if w.has_ids {
            let kept = w.ids_before.intersection(&w.ids_after).count();
            line += &format!(
                " ids_before={} ids_after={} ids_kept={kept}",
                id_list(&w.ids_before),
                id_list(&w.ids_after)
            );
        }
        println!("{line}");
    }
    match failure {
        Some(f) => {
            eprintln!("error: {f}");
            Ok(1)
        }
        None => Ok(0),
    }
}
