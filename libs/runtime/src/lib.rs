//! What every skyweave service repeats, written once.
//!
//! A service's `main.rs` is its ports and its handler:
//!
//! ```text
//! fn main() -> ExitCode {
//!     let cli = Cli::parse();                       // flattens runtime::DroneArgs
//!     runtime::main(|| {
//!         let (cfg, drone_cfg, mut rt) = runtime::start_drone_args("tracker", &cli.service)?; // exit 2
//!         let rx = rt.receiver(topic::detections(d))?;                       // exit 2
//!         ...
//!         rt.run(&[(Input::Detections, rx.listener())], None, |event, rt| ...) // exit 1
//!     })
//! }
//! ```
//!
//! - [`args`]: the arguments every service takes (`--config`, `--drone`, `--name`);
//! - [`main`]: logging (ours and iceoryx2's), and the one exit-code rule: 0 clean stop,
//!   1 failure while running, 2 cannot start (bad config, missing model, shm too small);
//! - [`ServiceRuntime`]: the node, the health heartbeat, the WaitSet loop with named inputs,
//!   a periodic tick, SIGTERM/SIGINT, dead-peer cleanup and the readiness line;
//! - [`notify`]: the service manager's protocol (READY=1, WATCHDOG=1, STATUS=, STOPPING=1),
//!   spoken to systemd and to `skyweave up` alike;
//! - [`Counters`] (from `ipc_types::health`): health counters, problems counted always and
//!   logged once;
//! - [`relay`]: the loop of a one-in, one-out stage.

pub mod args;
mod exit;
pub mod frames;
mod logging;
pub mod notify;
mod relay;
mod service;

pub use args::{DroneArgs, ServiceArgs};
pub use exit::{EXIT_CANNOT_START, EXIT_FAILED, Error, main};
pub use ipc_types::health::{CounterId, Counters, SeqGaps};
pub use logging::{init_logging, init_logging_at};
pub use relay::{HasOrigin, TraceMut, drain, relay};
pub use service::{
    Ended, Event, Flow, RuntimeError, ServiceRuntime, start, start_drone, start_drone_args,
};
