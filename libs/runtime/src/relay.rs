//! The loop of a one-in, one-out stage (tracker, localizer, guidance).

use ipc_types::messages::{
    Detections, GuidanceCommand, Message, Origin, Stage, Targets, Trace, Tracks,
};
use ipc_types::ports::{Receiver, Sender};
use ipc_types::{Rejected, monotonic_ns};

use crate::service::ServiceRuntime;

/// Messages that carry the [`Origin`] of the frame they come from.
pub trait HasOrigin {
    fn origin(&self) -> &Origin;
}

macro_rules! has_origin {
    ($($t:ty),*) => {$(
        impl HasOrigin for $t {
            fn origin(&self) -> &Origin {
                &self.origin
            }
        }
    )*};
}
has_origin!(Detections, Tracks, Targets);

/// The loop of a one-in, one-out stage (tracker, localizer, guidance): for each queued
/// input, loans a zeroed output in place and lets `process` fill it from the input; a
/// refused input is counted under its kind and its loan goes back unsent. Otherwise the
/// output is stamped with `recv` (when the input was taken) and `send` and sent, and
/// `counted` records the stage's own figures (told whether the send succeeded). Inputs and
/// outputs are counted as `messages_in` and `out_counter`; inputs that never arrived (gaps
/// in their origin's sequence numbers: upstream drops, a full buffer) as `messages_gap`.
pub fn relay<I, O, P>(
    rt: &mut ServiceRuntime,
    rx: &Receiver<I>,
    tx: &Sender<O>,
    (recv, send): (Stage, Stage),
    out_counter: &'static str,
    mut process: impl FnMut(&I, &mut O, &mut ServiceRuntime) -> Result<P, Rejected>,
    mut counted: impl FnMut(&P, bool, &mut ServiceRuntime),
) where
    I: Message + HasOrigin,
    O: Message + TraceMut,
{
    let messages_in = rt.counters.register("messages_in");
    let messages_gap = rt.counters.register("messages_gap");
    let messages_out = rt.counters.register(out_counter);
    loop {
        let input = match rx.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => {
                rt.counters.problem("receive_failed", e);
                break;
            }
        };
        let recv_ns = monotonic_ns();
        rt.counters.inc(messages_in);
        let missed = rt.relay_input_seq.observe(input.payload().origin().seq);
        rt.counters.add(messages_gap, missed);
        let mut out = match tx.loan() {
            Ok(o) => o,
            Err(e) => {
                rt.counters.problem("send_failed", e);
                continue;
            }
        };
        let msg = out.payload_mut();
        let p = match process(input.payload(), msg, rt) {
            Ok(p) => p,
            Err(r) => {
                rt.counters.problem(r.kind(), r);
                continue;
            }
        };
        drop(input);
        msg.trace_mut().stamp(recv, recv_ns);
        msg.trace_mut().stamp(send, monotonic_ns());
        let sent = match tx.send(out) {
            Ok(_) => {
                rt.counters.inc(messages_out);
                true
            }
            Err(e) => {
                rt.counters.problem("send_failed", e);
                false
            }
        };
        counted(&p, sent, rt);
    }
}

/// Hands every queued message of `rx` to `handle`: one it takes is counted under `taken`,
/// one it refuses under the refusal's kind (logged once), a failed receive under
/// `receive_failed`.
pub fn drain<T: Message>(
    rx: &Receiver<T>,
    rt: &mut ServiceRuntime,
    taken: &'static str,
    mut handle: impl FnMut(&T) -> Result<(), Rejected>,
) {
    loop {
        match rx.receive() {
            Ok(Some(s)) => match handle(s.payload()) {
                Ok(()) => rt.counters.add_to(taken, 1),
                Err(r) => rt.counters.problem(r.kind(), r),
            },
            Ok(None) => break,
            Err(e) => {
                rt.counters.problem("receive_failed", e);
                break;
            }
        }
    }
}

/// Outputs of a relay stage carry a trace it stamps.
pub trait TraceMut {
    fn trace_mut(&mut self) -> &mut Trace;
}

impl TraceMut for Tracks {
    fn trace_mut(&mut self) -> &mut Trace {
        &mut self.trace
    }
}

impl TraceMut for Targets {
    fn trace_mut(&mut self) -> &mut Trace {
        &mut self.trace
    }
}

impl TraceMut for GuidanceCommand {
    fn trace_mut(&mut self) -> &mut Trace {
        &mut self.trace
    }
}
