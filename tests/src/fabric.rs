//! What the integration tests in `tests/tests/*.rs` share: their configs, how they start a
//! program of the workspace in a test fabric, how they run one to its end, and the restart
//! check of a stage under a scripted feeder.

use std::process::Command;
use std::time::{Duration, Instant};

use crate::lines::parse_line;
use crate::proc::{Namespace, Proc, bin, repo};

/// The small one-drone deployment of most process tests.
pub const FABRIC: &str = "tests/configs/fabric.toml";
/// Four drones at the corners of a 30 m square (the global tracker's test).
pub const GLOBAL: &str = "tests/configs/global.toml";
/// The deployment the demo runs (four drones, 640x360).
pub const DEFAULT: &str = "configs/default.toml";

/// The config at `path` (relative to the repository) as a program is given it.
pub fn config(path: &str) -> String {
    repo().join(path).display().to_string()
}

/// The workspace binary `program` in fabric `ns` with `--config config` and `args`, not
/// started yet (to add to its environment).
pub fn command(ns: &Namespace, program: &str, config: &str, args: &[&str]) -> Command {
    let mut c = ns.command(bin(program));
    c.arg("--config").arg(config).args(args);
    c
}

/// Starts [`command`]; `name` names the process in a failing test's messages.
pub fn spawn_service(
    ns: &Namespace,
    name: &str,
    program: &str,
    config: &str,
    args: &[&str],
) -> Proc {
    Proc::spawn(name, command(ns, program, config, args))
}

/// How a program that ran to its end ended.
#[derive(Debug)]
pub struct Exit {
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
}

impl Exit {
    /// The one `error: ...` line of stderr (a program that cannot start prints exactly one);
    /// panics with the whole stderr otherwise.
    pub fn error_line(&self) -> &str {
        let errors: Vec<&str> = self
            .stderr
            .lines()
            .filter(|l| l.starts_with("error:"))
            .collect();
        assert_eq!(errors.len(), 1, "one error line expected: {}", self.stderr);
        errors[0]
    }
}

/// Runs `c` to its end, its output captured.
pub fn run_to_exit(mut c: Command) -> Exit {
    let out = c
        .output()
        .unwrap_or_else(|e| panic!("cannot run {:?}: {e}", c.get_program()));
    Exit {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).to_string(),
        stderr: String::from_utf8_lossy(&out.stderr).to_string(),
    }
}

/// What [`restart_under_feed`] saw.
pub struct Restarted {
    /// The new stage process.
    pub stage: Proc,
    /// Its first answer: the feeder's line for a step it left unanswered before.
    pub answer: String,
    /// From the restart to that answer.
    pub took: Duration,
}

/// The restart check of a stage under a scripted feeder (`det-feed`, `tracks-feed`, with a
/// short `--reply-timeout-ms`): once the feeder printed an answer (a `kind` line) to step
/// 10 or later, `stage` is SIGKILLed; the feeder goes on alone (`timeout S`); `restart`
/// starts a new stage, whose first answer, to a step after S, is returned.
pub fn restart_under_feed(
    feed: &mut Proc,
    mut stage: Proc,
    kind: &str,
    timeout: Duration,
    restart: impl FnOnce() -> Proc,
) -> Restarted {
    let seq = |l: &str| {
        let l = parse_line(l);
        (l.kind == kind).then(|| l.num::<u64>("seq")).flatten()
    };
    feed.expect_line(&format!("{kind} of frame 10"), timeout, |l| {
        seq(l).is_some_and(|s| s >= 10)
    });
    stage.signal(libc::SIGKILL);
    stage.wait(timeout);
    // The feeder goes on without it.
    let l = feed.expect_line("a frame without an answer", timeout, |l| {
        l.starts_with("timeout ")
    });
    let unanswered: u64 = l["timeout ".len()..].parse().expect("timeout SEQ");
    let started = Instant::now();
    let stage = restart();
    let answer = feed.expect_line(
        &format!("{kind} from the restarted {}", stage.name),
        timeout,
        |l| seq(l).is_some_and(|s| s > unanswered),
    );
    Restarted {
        stage,
        answer,
        took: started.elapsed(),
    }
}

/// The feeder's next `n` answers (`kind` lines), each to a later step than the one before,
/// the first to a step after `after`.
pub fn expect_answers(
    feed: &mut Proc,
    kind: &str,
    n: usize,
    after: u64,
    timeout: Duration,
) -> Vec<String> {
    let prefix = format!("{kind} ");
    let mut last = after;
    (0..n)
        .map(|_| {
            let l = feed.expect_line(&format!("more {kind}"), timeout, |l| l.starts_with(&prefix));
            let seq = parse_line(&l).num::<u64>("seq");
            assert!(seq.is_some_and(|s| s > last), "after step {last}: {l}");
            last = seq.unwrap_or(last);
            l
        })
        .collect()
}
