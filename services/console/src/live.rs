//! The console's handler, free of IPC: `main.rs` drains its receivers into these methods.

use std::net::TcpListener;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};

use ipc_types::checks;
use ipc_types::health::Counters;
use ipc_types::messages::{
    FrameHeader, GlobalTracks, GuidanceCommand, Health, Stage, TargetSelection, Targets, Tracks,
};
use ipc_types::{DeploymentConfig, Rejected};
use serde_json::json;

use crate::model::{HealthBoard, Latency, Picture, command_json, tracks_json};
use crate::preview::{Shrinker, Shrunk};
use crate::security::{Access, read_token};
use crate::settings::ConsoleConfig;
use crate::web::{Hub, SelectRequest, spawn_encoder, spawn_server};

/// What became of one received frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameUse {
    /// Nobody watches this drone: not touched.
    Unwatched,
    /// Watched, but the previous preview is younger than the preview period.
    NotDue,
    /// Shrunk and handed to the encoder.
    Previewed,
    /// The encoder was still busy with the previous one: dropped.
    Dropped,
}

/// The console: the web side started, and what the event loop feeds it.
pub struct Console {
    hub: Arc<Hub>,
    drones: Vec<u32>,
    board: HealthBoard,
    latency: Latency,
    ground_z: f64,
    shrinker: Shrinker,
    encoder: SyncSender<Shrunk>,
    interval_ns: u64,
    next_due_ns: Vec<u64>,
}

/// Binds the page's address and reads the token the address calls for; the error is the
/// one line a console that cannot start prints.
pub fn bind(s: &ConsoleConfig, config_file: &str) -> Result<(TcpListener, Access), String> {
    let token = match (&s.token_file, s.loopback_only()) {
        (Some(p), _) => Some(read_token(p)?),
        (None, true) => None,
        (None, false) => {
            return Err(format!(
                "{config_file}: console.listen = {} is beyond loopback and no console.token_file \
                 is named: name one, or listen on 127.0.0.1",
                s.listen
            ));
        }
    };
    let l = TcpListener::bind(s.listen).map_err(|e| {
        format!(
            "cannot listen on {} (console.listen in {config_file}): {e}; choose a free port",
            s.listen
        )
    })?;
    Ok((l, Access::new(s.listen, token, s.allowed_origins.clone())))
}

impl Console {
    /// Starts the server on `listener`, the encoder, and returns the console and the
    /// selections the pages ask for. `units`: the services whose health it shows.
    pub fn start(
        cfg: &DeploymentConfig,
        s: &ConsoleConfig,
        ground_z: f64,
        units: Vec<String>,
        (listener, access): (TcpListener, Access),
    ) -> std::io::Result<(Self, Receiver<SelectRequest>)> {
        let drones: Vec<u32> = cfg.drones.iter().map(|d| d.id).collect();
        let board = HealthBoard::new(&units, s.down_after_ms);
        let (hub, selections) = Hub::new(
            drones.clone(),
            units,
            Picture::new(s.trail_len),
            access,
            s.selections_per_s,
        );
        let encoder = spawn_encoder(hub.clone(), s.jpeg_quality)?;
        spawn_server(hub.clone(), listener)?;
        let n = drones.len();
        Ok((
            Self {
                hub,
                drones,
                board,
                latency: Latency::default(),
                ground_z,
                shrinker: Shrinker::new(s.preview_width),
                encoder,
                interval_ns: (1e9 / s.preview_hz) as u64,
                next_due_ns: vec![0; n],
            },
            selections,
        ))
    }

    pub fn hub(&self) -> &Arc<Hub> {
        &self.hub
    }

    fn drone(&self, i: usize) -> u32 {
        self.drones.get(i).copied().unwrap_or(u32::MAX)
    }

    /// A checked frame of drone number `i` (pixels still in shared memory).
    pub fn frame(
        &mut self,
        i: usize,
        h: &FrameHeader,
        pixels: &[u8],
        now_ns: u64,
    ) -> Result<FrameUse, String> {
        self.latency
            .add(&h.trace, h.origin.capture_ns, &[Stage::IngestSend]);
        let d = self.drone(i);
        if !self.hub.watched(d) {
            return Ok(FrameUse::Unwatched);
        }
        // A quarter period of slack, so a 30 Hz source gives 10 Hz, not 7.5, at 10 Hz.
        let due = &mut self.next_due_ns[i];
        if now_ns + self.interval_ns / 4 < *due {
            return Ok(FrameUse::NotDue);
        }
        *due = (*due + self.interval_ns).max(now_ns);
        let (width, height, rgb) = self
            .shrinker
            .shrink(pixels, (h.width, h.height, h.stride))
            .map_err(|e| e.to_string())?;
        let s = Shrunk {
            drone: d,
            seq: h.origin.seq,
            capture_ns: h.origin.capture_ns,
            width,
            height,
            rgb,
        };
        match self.encoder.try_send(s) {
            Ok(()) => Ok(FrameUse::Previewed),
            Err(TrySendError::Full(_)) => Ok(FrameUse::Dropped),
            Err(TrySendError::Disconnected(_)) => Err("the preview encoder stopped".into()),
        }
    }

    pub fn tracks(&mut self, i: usize, t: &Tracks) -> Result<(), Rejected> {
        checks::drone("tracks", &t.origin, self.drone(i))?;
        checks::list("tracks", t.tracks.is_corrupt())?;
        let stages = [Stage::DetectorRecv, Stage::DetectorSend, Stage::TrackerSend];
        self.latency.add(&t.trace, t.origin.capture_ns, &stages);
        if let Ok(mut p) = self.hub.picture.lock() {
            p.tracks(t);
        }
        self.hub.publish(
            format!("tracks/{}", t.origin.drone),
            &tracks_json(t, self.ground_z),
        );
        Ok(())
    }

    pub fn targets(&mut self, i: usize, t: &Targets) -> Result<(), Rejected> {
        checks::drone("targets", &t.origin, self.drone(i))?;
        checks::list("targets", t.targets.is_corrupt())?;
        self.latency
            .add(&t.trace, t.origin.capture_ns, &[Stage::LocalizerSend]);
        let pts: Vec<_> = t
            .targets
            .iter()
            .filter(|k| k.x.is_finite() && k.y.is_finite())
            .filter(|k| {
                ipc_types::TrackState::from_wire(k.track_state) != Some(ipc_types::TrackState::Lost)
            })
            .map(|k| {
                json!([
                    (k.x * 100.0).round() / 100.0,
                    (k.y * 100.0).round() / 100.0,
                    k.track_id
                ])
            })
            .collect();
        self.hub.publish(
            format!("targets/{}", t.origin.drone),
            &json!({"t": "targets", "drone": t.origin.drone, "pts": pts}),
        );
        Ok(())
    }

    /// A command; `Some((track, ms))` when it is the first to follow the track a page asked
    /// for, `ms` after the ask (the click-to-command latency, also sent to the pages).
    pub fn command(
        &mut self,
        i: usize,
        c: &GuidanceCommand,
    ) -> Result<Option<(u64, f64)>, Rejected> {
        let d = self.drone(i);
        if c.origin.drone != d && c.origin.seq != 0 {
            checks::drone("commands", &c.origin, d)?;
        }
        self.latency
            .add(&c.trace, c.origin.capture_ns, &[Stage::GuidanceSend]);
        let operator = self.hub.picture.lock().ok().and_then(|p| p.operator(d));
        self.hub
            .publish(format!("cmd/{d}"), &command_json(d, c, operator));
        let switched = self.hub.command_seen(d, c.target_id);
        if let Some((track, ms)) = switched {
            tracing::info!(drone = d, track, ms, "click to command");
            self.hub.announce(&json!({"t": "switch", "drone": d, "track": track, "ms": (ms * 10.0).round() / 10.0}));
        }
        Ok(switched)
    }

    pub fn selection(&mut self, i: usize, s: &TargetSelection) -> Result<(), Rejected> {
        checks::selection(s, self.drone(i))?;
        if let Ok(mut p) = self.hub.picture.lock() {
            p.selection(s.drone, s.track_id);
        }
        Ok(())
    }

    pub fn global(&mut self, g: &GlobalTracks) -> Result<(), Rejected> {
        checks::list("global tracks", g.tracks.is_corrupt())?;
        self.latency.add(&g.trace, g.time_ns, &[Stage::GlobalSend]);
        let v = match self.hub.picture.lock() {
            Ok(mut p) => p.global(g),
            Err(_) => return Ok(()),
        };
        self.hub.publish("global", &v);
        Ok(())
    }

    /// A heartbeat of service number `i`.
    pub fn health(&mut self, i: usize, h: &Health, now_ns: u64) {
        self.board.heard(i, h, now_ns);
    }

    /// The periodic report: the health strip and latency to the pages, the web side's
    /// figures into `counters`. Fails when the web server has.
    pub fn tick(&mut self, now_ns: u64, counters: &mut Counters) -> Result<(), String> {
        let mut v = self.board.report(now_ns);
        v["latency"] = self.latency.take();
        self.hub.publish("health", &v);
        let st = &self.hub.stats;
        for (name, a) in [
            ("web_clients", &st.clients),
            ("ws_lagged", &st.ws_lagged),
            ("previews_encoded", &st.previews_encoded),
            ("preview_encode_us", &st.preview_encode_us),
            ("previews_dropped_ws", &st.previews_dropped),
            ("selections_sent", &st.selections),
            ("selections_refused", &st.selections_refused),
            ("requests_refused", &st.requests_refused),
        ] {
            counters.set_to(name, a.load(Ordering::Relaxed));
        }
        if self.hub.server_failed.load(Ordering::Relaxed) {
            return Err("the web server stopped (see the log above)".into());
        }
        Ok(())
    }
}
