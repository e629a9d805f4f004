//! `skyweave-gateway`: chosen topics between hosts over Zenoh, without IPC.
//!
//! - [`settings`]: the `[gateway]` section (site, endpoints, `out` / `in`, queues, frames,
//!   TLS and user/password files);
//! - [`topics`]: what crosses, its wire codes and Zenoh key expressions;
//! - [`wire`]: a message between sites, a versioned header before bincode 2;
//! - [`sites`]: the other sites, their drones, the drone-id clash, what is taken from whom;
//! - [`frames`]: frames out as paced, downscaled JPEGs, and back to RGB;
//! - [`fresh`]: what arrives too late (held back by a cut link) is dropped, clocks unsynced;
//! - [`link`] (feature `link`): the Zenoh session, its publishers, subscribers and token,
//!   with bounded queues both ways.
//!
//! The process shell (`main.rs` and its `local` module) holds the iceoryx2 side.

pub mod frames;
pub mod fresh;
#[cfg(feature = "link")]
pub mod link;
pub mod settings;
pub mod sites;
pub mod topics;
pub mod wire;

pub use settings::GatewayConfig;

/// The gateway's health counters, registered at start in this order (zero until counted).
pub const COUNTERS: [&str; 19] = [
    "out_msgs",
    "out_bytes",
    "out_dropped",
    "out_failed",
    "frames_out",
    "in_msgs",
    "in_bytes",
    "in_dropped",
    "in_gaps",
    "in_stale",
    "bad_magic",
    "bad_version",
    "bad_kind",
    "bad_message",
    "drone_clash",
    "drone_unknown",
    "site_refused",
    "sites",
    "peers",
];
