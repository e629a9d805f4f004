//! Frame sources of the ingest service besides the simulator (the `sim` crate): the
//! recorded-image source. No IPC here; `main.rs` publishes what the sources produce.

pub mod images;
