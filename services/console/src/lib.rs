//! The operator console (`skyweave-console`): one web page with every drone's live feed and
//! its tracks, click to follow, the map of the global picture in ENU metres and the health
//! of the fabric.
//!
//! - [`settings`]: the `[console]` section;
//! - [`model`]: the picture of the fabric as the page shows it (JSON, guidance state,
//!   camera footprints, trails, health rates and restarts, latency, best view);
//! - [`preview`]: preview frames, shrunk in place and JPEG-encoded off the event loop;
//! - [`security`]: token, session cookie, Host and Origin checks, the rate limit;
//! - [`web`]: the axum server and its WebSocket, fed through the [`web::Hub`];
//! - [`live`]: the handler `main.rs` feeds from its receivers.
//!
//! None of it opens an iceoryx2 port: `main.rs` does, on the one runtime.

pub mod live;
pub mod model;
pub mod preview;
pub mod security;
pub mod settings;
pub mod web;

pub use live::{Console, FrameUse, bind};
pub use settings::ConsoleConfig;
pub use web::SelectRequest;
