//! One logging set-up for every process: `tracing` to stderr, filtered by `RUST_LOG`
//! (default `info`), and iceoryx2's own log forwarded into it (target `iceoryx2`), so the
//! same filter decides both.

use std::io::IsTerminal;

use iceoryx2_log::{Log, LogLevel};

/// Sets up logging once, at `info` unless `RUST_LOG` says otherwise; later calls do nothing.
pub fn init_logging() {
    init_logging_at("info");
}

/// [`init_logging`] with another default filter (a tool that should stay quiet: `warn`).
pub fn init_logging_at(default_filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .try_init();
    static FORWARD: Forward = Forward;
    if iceoryx2_log::set_logger(&FORWARD) {
        // iceoryx2 checks its own level before it formats; the filter above decides the rest.
        iceoryx2_log::set_log_level(LogLevel::Warn);
    }
}

/// iceoryx2's messages as `tracing` events.
struct Forward;

/// What iceoryx2 warns about although skyweave means it: every process of a fabric runs on
/// iceoryx2's defaults on purpose (see `ipc_types::ports::iceoryx_config`), not on a file.
const EXPECTED: &[&str] = &["No config file was loaded"];

impl Log for Forward {
    fn log(&self, level: LogLevel, origin: std::fmt::Arguments, message: std::fmt::Arguments) {
        let text = message.to_string();
        if EXPECTED.iter().any(|e| text.starts_with(e)) {
            tracing::debug!(target: "iceoryx2", "{origin}: {text}");
            return;
        }
        match level {
            LogLevel::Trace => tracing::trace!(target: "iceoryx2", "{origin}: {text}"),
            LogLevel::Debug => tracing::debug!(target: "iceoryx2", "{origin}: {text}"),
            LogLevel::Info => tracing::info!(target: "iceoryx2", "{origin}: {text}"),
            LogLevel::Warn => tracing::warn!(target: "iceoryx2", "{origin}: {text}"),
            LogLevel::Error | LogLevel::Fatal => {
                tracing::error!(target: "iceoryx2", "{origin}: {text}")
            }
        }
    }
}
