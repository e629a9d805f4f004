//! The one exit-code rule of every service: 0 a clean stop (SIGTERM, SIGINT, the end of its
//! input), 1 a failure while running, 2 cannot start (bad config, missing model or ONNX
//! Runtime, shared memory too small, a port that cannot be opened). A service that cannot
//! start prints one line naming the file or setting and the fix.

use std::fmt::Display;
use std::process::ExitCode;

use crate::service::RuntimeError;

/// Exit status of a service that cannot start.
pub const EXIT_CANNOT_START: u8 = 2;
/// Exit status of a service that failed while running.
pub const EXIT_FAILED: u8 = 1;

/// Why a service ended other than cleanly.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Exit 2.
    #[error("{0}")]
    CannotStart(String),
    /// Exit 1.
    #[error("{0}")]
    Failed(String),
}

impl Error {
    pub fn cannot_start(what: impl Display) -> Self {
        Error::CannotStart(what.to_string())
    }

    pub fn failed(what: impl Display) -> Self {
        Error::Failed(what.to_string())
    }

    pub fn code(&self) -> u8 {
        match self {
            Error::CannotStart(_) => EXIT_CANNOT_START,
            Error::Failed(_) => EXIT_FAILED,
        }
    }
}

/// A failure of the running loop.
impl From<RuntimeError> for Error {
    fn from(e: RuntimeError) -> Self {
        Error::Failed(e.to_string())
    }
}

/// The `main` of every service and file mode: sets up logging, runs `body`, and maps how it
/// ended to the exit status (see the module doc); the error is printed as one line.
pub fn main<T>(body: impl FnOnce() -> Result<T, Error>) -> ExitCode {
    crate::logging::init_logging();
    match body() {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.code())
        }
    }
}
