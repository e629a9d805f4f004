//! The one loop of the scripted feeders (`det-feed`, `tracks-feed`, `command-feed`): a
//! feeder's [`Script`] sends step 1, 2, ... of its script, once whoever the steps are for is
//! there, paced by the answers or by a period; [`run`] prints the answers, the heartbeats
//! of `--health UNIT` and where the script stands:
//!
//! - `connected` once the receiving side is there (nothing is sent before; not a readiness
//!   signal: that is the runtime's `{unit} ready`);
//! - the script's line for each answer;
//! - `timeout S` when no answer came for step S in time (the script goes on);
//! - `skip S` for a step the script leaves out;
//! - `done` after the last step (the feeder keeps printing answers and heartbeats);
//! - `health pid=P beat=N NAME=VALUE ...` for each new heartbeat.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use ipc_types::messages::{Health, Message};
use ipc_types::ports::Receiver;
use runtime::{Error, Event, Flow, ServiceRuntime};

use super::{counters, say};

/// `[--frames N] [--reply-timeout-ms MS]`: a feeder paced by the answers.
#[derive(Debug, Clone, clap::Args)]
pub struct AnsweredArgs {
    /// Frames to send (0 = until killed).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// How long to wait for the answer to a frame before sending the next one.
    #[arg(long, default_value_t = 2000)]
    pub reply_timeout_ms: u64,
}

impl AnsweredArgs {
    /// The feed of `--frames` steps, each once `answers` answered the one before (looked at
    /// every 10 ms), printing the heartbeats of `health`.
    pub fn feed<'a, A: Message>(
        &self,
        answers: &'a Receiver<A>,
        health: Option<&'a Receiver<Health>>,
    ) -> Feed<'a, A> {
        Feed {
            answers: Some(answers),
            health,
            steps: self.frames,
            pacing: Pacing::Answered {
                timeout: Duration::from_millis(self.reply_timeout_ms),
            },
            tick: Duration::from_millis(10),
        }
    }
}

/// The messages sent for the last [`Recent::KEEP`] steps, to check the answers against.
#[derive(Debug)]
pub struct Recent<T>(HashMap<u64, T>);

impl<T> Default for Recent<T> {
    fn default() -> Self {
        Self(HashMap::new())
    }
}

impl<T> Recent<T> {
    pub const KEEP: u64 = 64;

    /// Keeps `m`, sent for step `seq`, and forgets the one [`Self::KEEP`] steps before.
    pub fn keep(&mut self, seq: u64, m: T) {
        self.0.insert(seq, m);
        self.0.remove(&seq.saturating_sub(Self::KEEP));
    }

    pub fn get(&self, seq: u64) -> Option<&T> {
        self.0.get(&seq)
    }
}

/// When the next step is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Once the previous step was answered, or `timeout` after it was sent (the feeder
    /// goes on while the answering service is down).
    Answered { timeout: Duration },
    /// One step per tick.
    Tick,
}

/// What a script did with a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    Sent,
    /// Left out (a gap in the sequence numbers); the next step follows at once.
    Skipped,
}

/// A feeder's script.
pub trait Script {
    /// What comes back.
    type Answer: Message;
    /// Whether whoever the steps are for subscribes (when answers are awaited, their
    /// publisher must be there too).
    fn connected(&self) -> bool;
    /// Sends step `seq` (1, 2, ...), printing what else it does.
    fn step(&mut self, seq: u64) -> anyhow::Result<Step>;
    /// The line to print for an answer, and the step it answers (if any).
    fn answer(&mut self, answer: &Self::Answer) -> (Option<u64>, String);
}

/// The ports and pace of a feeder.
pub struct Feed<'a, A: Message> {
    pub answers: Option<&'a Receiver<A>>,
    /// Heartbeats to print.
    pub health: Option<&'a Receiver<Health>>,
    /// Steps to send; 0 = until stopped.
    pub steps: u64,
    pub pacing: Pacing,
    pub tick: Duration,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    Answers,
    Health,
}

/// Where the loop stands.
struct State {
    connected: bool,
    next: u64,
    awaiting: Option<(u64, Instant)>,
    done: bool,
    last_beat: u64,
}

/// Runs `script` until SIGTERM/SIGINT; a step that fails ends it as [`Error::Failed`].
pub fn run<S: Script>(
    rt: &mut ServiceRuntime,
    script: &mut S,
    feed: &Feed<'_, S::Answer>,
) -> Result<(), Error> {
    let mut inputs = Vec::new();
    if let Some(a) = feed.answers {
        inputs.push((Input::Answers, a.listener()));
    }
    if let Some(h) = feed.health {
        inputs.push((Input::Health, h.listener()));
    }
    let mut st = State {
        connected: false,
        next: 1,
        awaiting: None,
        done: false,
        last_beat: 0,
    };
    let mut failure = None;
    rt.run(&inputs, Some(feed.tick), |event, _| {
        match event {
            Event::Input(Input::Answers) => answers(feed, script, &mut st),
            Event::Input(Input::Health) => heartbeats(feed, &mut st),
            Event::Tick => {}
        }
        if feed.pacing == Pacing::Tick && event != Event::Tick {
            return Flow::Continue;
        }
        match next_step(feed, script, &mut st) {
            Ok(()) => Flow::Continue,
            Err(e) => {
                failure = Some(e);
                Flow::Stop
            }
        }
    })?;
    match failure {
        Some(e) => Err(Error::failed(format!("{}: {e:#}", rt.name()))),
        None => Ok(()),
    }
}

fn answers<S: Script>(feed: &Feed<'_, S::Answer>, script: &mut S, st: &mut State) {
    let Some(rx) = feed.answers else { return };
    while let Ok(Some(s)) = rx.receive() {
        let (seq, line) = script.answer(s.payload());
        say(&line);
        if st.awaiting.is_some_and(|(w, _)| Some(w) == seq) {
            st.awaiting = None;
        }
    }
}

fn heartbeats<A: Message>(feed: &Feed<'_, A>, st: &mut State) {
    let Some(rx) = feed.health else { return };
    while let Ok(Some(s)) = rx.receive() {
        let h = s.payload();
        if h.heartbeat != st.last_beat {
            st.last_beat = h.heartbeat;
            say(&format!(
                "health pid={} beat={} {}",
                h.pid,
                h.heartbeat,
                counters(h)
            ));
        }
    }
}

/// Sends the next step if it is time: connected, the previous one answered or timed out.
fn next_step<S: Script>(
    feed: &Feed<'_, S::Answer>,
    script: &mut S,
    st: &mut State,
) -> anyhow::Result<()> {
    if !st.connected {
        let awaited = matches!(feed.pacing, Pacing::Answered { .. });
        let answerer = !awaited || feed.answers.is_some_and(|a| a.publishers() > 0);
        if !(script.connected() && answerer) {
            return Ok(());
        }
        st.connected = true;
        say("connected");
    }
    if let Some((seq, deadline)) = st.awaiting {
        if Instant::now() < deadline {
            return Ok(());
        }
        say(&format!("timeout {seq}"));
        st.awaiting = None;
    }
    while !st.done {
        if feed.steps != 0 && st.next > feed.steps {
            st.done = true;
            say("done");
            break;
        }
        let seq = st.next;
        st.next += 1;
        match script.step(seq)? {
            Step::Skipped => say(&format!("skip {seq}")),
            Step::Sent => {
                if let Pacing::Answered { timeout } = feed.pacing {
                    st.awaiting = Some((seq, Instant::now() + timeout));
                }
                break;
            }
        }
    }
    Ok(())
}
