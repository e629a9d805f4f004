//! The web side: the [`Hub`] the event loop feeds, and the axum server of the page, its
//! WebSocket and the login.
//!
//! From the fabric to the browsers: every JSON update goes through one broadcast channel
//! and every preview through another; a client that falls behind loses the oldest (counted
//! as `ws_lagged`), nothing queues without bound. The latest update of each kind is kept so a
//! new or reconnected page shows everything at once. From the browsers to the fabric:
//! selections, checked and rate-limited here, go to the selection thread, which publishes
//! them on `drone/{d}/select`.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{ConnectInfo, Form, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{Html, IntoResponse, Redirect, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{Value, json};
use tokio::sync::broadcast;

use crate::model::{Picture, best_view};
use crate::preview::{Shrunk, encode_jpeg, preview_message};
use crate::security::{Access, RateLimit, Refusal, SESSION_COOKIE};

const INDEX: &str = include_str!("../page/index.html");
const APP_JS: &str = include_str!("../page/app.js");
const STYLE: &str = include_str!("../page/style.css");
const LOGIN: &str = include_str!("../page/login.html");

/// A selection asked for by a page, on its way to `drone/{d}/select`.
#[derive(Debug, Clone, Copy)]
pub struct SelectRequest {
    pub drone: u32,
    /// 0 = back to headless.
    pub track: u64,
    pub client: SocketAddr,
}

/// What the web side counts (copied into the console's health counters).
#[derive(Debug, Default)]
pub struct Stats {
    pub clients: AtomicU64,
    pub ws_lagged: AtomicU64,
    pub previews_encoded: AtomicU64,
    pub preview_encode_us: AtomicU64,
    pub previews_dropped: AtomicU64,
    pub selections: AtomicU64,
    pub selections_refused: AtomicU64,
    pub requests_refused: AtomicU64,
}

/// Shared by the event loop, the encoder, the selection thread and the server.
pub struct Hub {
    pub drones: Vec<u32>,
    pub units: Vec<String>,
    events: broadcast::Sender<Arc<str>>,
    previews: broadcast::Sender<(u32, Bytes)>,
    watchers: HashMap<u32, AtomicUsize>,
    latest: Mutex<BTreeMap<String, Arc<str>>>,
    pub picture: Mutex<Picture>,
    selections: Mutex<Option<SyncSender<SelectRequest>>>,
    /// Drone -> (track asked for, when), until the first command that follows it.
    pending: Mutex<HashMap<u32, (u64, Instant)>>,
    access: Access,
    limit: RateLimit,
    pub stats: Stats,
    pub server_failed: AtomicBool,
}

impl Hub {
    /// The hub, and the receiving end of its selections.
    pub fn new(
        drones: Vec<u32>,
        units: Vec<String>,
        picture: Picture,
        access: Access,
        selections_per_s: f64,
    ) -> (Arc<Self>, Receiver<SelectRequest>) {
        let (tx, rx) = std::sync::mpsc::sync_channel(64);
        let hub = Hub {
            watchers: drones.iter().map(|&d| (d, AtomicUsize::new(0))).collect(),
            drones,
            units,
            events: broadcast::channel(512).0,
            previews: broadcast::channel(8).0,
            latest: Mutex::new(BTreeMap::new()),
            picture: Mutex::new(picture),
            selections: Mutex::new(Some(tx)),
            pending: Mutex::new(HashMap::new()),
            access,
            limit: RateLimit::new(selections_per_s),
            stats: Stats::default(),
            server_failed: AtomicBool::new(false),
        };
        (Arc::new(hub), rx)
    }

    /// No more selections: the selection thread ends once it has published what it has.
    pub fn close_selections(&self) {
        if let Ok(mut s) = self.selections.lock() {
            s.take();
        }
    }

    /// Sends `v` to every page and keeps it as the latest of `key` for pages that join.
    pub fn publish(&self, key: impl Into<String>, v: &Value) {
        let text: Arc<str> = Arc::from(v.to_string());
        if let Ok(mut l) = self.latest.lock() {
            l.insert(key.into(), text.clone());
        }
        let _ = self.events.send(text);
    }

    /// Sends `v` to every page now, not kept.
    pub fn announce(&self, v: &Value) {
        let _ = self.events.send(Arc::from(v.to_string()));
    }

    /// Whether any page shows drone `d`'s feed now.
    pub fn watched(&self, d: u32) -> bool {
        self.watchers
            .get(&d)
            .is_some_and(|w| w.load(Ordering::Relaxed) > 0)
    }

    fn watch(&self, d: u32, on: bool) {
        if let Some(w) = self.watchers.get(&d) {
            if on {
                w.fetch_add(1, Ordering::Relaxed);
            } else {
                let _ = w.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
            }
        }
    }

    /// The first command of drone `d` after a selection: the click-to-command latency when
    /// it follows the track asked for.
    pub fn command_seen(&self, d: u32, target: u64) -> Option<(u64, f64)> {
        let mut p = self.pending.lock().ok()?;
        match p.get(&d) {
            Some(&(track, at)) if track == target => {
                p.remove(&d);
                Some((track, at.elapsed().as_secs_f64() * 1e3))
            }
            _ => None,
        }
    }

    fn request(&self, drone: u32, track: u64, client: SocketAddr) -> Result<(), String> {
        if !self.drones.contains(&drone) {
            return Err(format!("no drone {drone} in this deployment"));
        }
        if !self.limit.allow(client.ip(), Instant::now()) {
            self.stats
                .selections_refused
                .fetch_add(1, Ordering::Relaxed);
            tracing::warn!(%client, drone, track, "selection refused: rate limit");
            return Err("too many selections: wait a moment".into());
        }
        tracing::info!(%client, drone, track, "selection");
        // The page shows the operator's choice from the command that follows it, before
        // the selection comes back on drone/{d}/select.
        if let Ok(mut p) = self.picture.lock() {
            p.selection(drone, track);
        }
        if track != 0
            && let Ok(mut p) = self.pending.lock()
        {
            p.insert(drone, (track, Instant::now()));
        }
        let sent = match self
            .selections
            .lock()
            .ok()
            .as_ref()
            .and_then(|s| s.as_ref())
        {
            Some(tx) => tx.try_send(SelectRequest {
                drone,
                track,
                client,
            }),
            None => Err(TrySendError::Disconnected(SelectRequest {
                drone,
                track,
                client,
            })),
        };
        match sent {
            Ok(()) => {
                self.stats.selections.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
            Err(TrySendError::Full(_)) => Err("selections are backed up: try again".into()),
            Err(TrySendError::Disconnected(_)) => Err("the console is stopping".into()),
        }
    }
}

/// The encoder thread: JPEGs of the shrunk frames it is handed, to the pages. Returns the
/// one-slot channel to hand it frames through (`try_send`: a full slot drops the frame).
pub fn spawn_encoder(hub: Arc<Hub>, quality: u8) -> std::io::Result<SyncSender<Shrunk>> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<Shrunk>(1);
    std::thread::Builder::new()
        .name("console-jpeg".into())
        .spawn(move || {
            for s in rx {
                let t0 = Instant::now();
                match encode_jpeg(&s, quality) {
                    Ok(jpeg) => {
                        let us = t0.elapsed().as_micros() as u64;
                        hub.stats.previews_encoded.fetch_add(1, Ordering::Relaxed);
                        hub.stats.preview_encode_us.fetch_add(us, Ordering::Relaxed);
                        let _ = hub
                            .previews
                            .send((s.drone, Bytes::from(preview_message(&s, &jpeg))));
                    }
                    Err(e) => tracing::warn!(drone = s.drone, "preview: {e}"),
                }
            }
        })?;
    Ok(tx)
}

/// The server on `listener` (already bound), on a runtime of its own thread. A server that
/// fails sets [`Hub::server_failed`].
pub fn spawn_server(
    hub: Arc<Hub>,
    listener: std::net::TcpListener,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    listener.set_nonblocking(true)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("console-web")
        .enable_all()
        .build()?;
    std::thread::Builder::new()
        .name("console-server".into())
        .spawn(move || {
            let r = rt.block_on(async {
                let l = tokio::net::TcpListener::from_std(listener)?;
                axum::serve(
                    l,
                    router(hub.clone()).into_make_service_with_connect_info::<SocketAddr>(),
                )
                .await
            });
            if let Err(e) = r {
                tracing::error!("web server failed: {e}");
                hub.server_failed.store(true, Ordering::Relaxed);
            }
        })
}

/// The page, its assets, the WebSocket, the state as JSON and the login.
pub fn router(hub: Arc<Hub>) -> Router {
    Router::new()
        .route("/", get(|| async { Html(INDEX) }))
        .route(
            "/app.js",
            get(|| async { asset("text/javascript", APP_JS) }),
        )
        .route("/style.css", get(|| async { asset("text/css", STYLE) }))
        .route("/ws", get(ws))
        .route("/api/state", get(state))
        .route_layer(middleware::from_fn_with_state(hub.clone(), guard))
        .route("/login", get(login_page).post(login))
        .with_state(hub)
}

fn asset(kind: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, kind)], body).into_response()
}

fn refused(r: Refusal) -> Response {
    match r {
        Refusal::Unauthorized => {
            (StatusCode::UNAUTHORIZED, "log in first: /login\n").into_response()
        }
        Refusal::Forbidden => (StatusCode::FORBIDDEN, "forbidden\n").into_response(),
    }
}

async fn guard(
    State(hub): State<Arc<Hub>>,
    ConnectInfo(client): ConnectInfo<SocketAddr>,
    req: Request,
    next: Next,
) -> Response {
    let path = req.uri().path().to_string();
    let check = if path == "/ws" {
        hub.access.check_ws(req.headers())
    } else {
        hub.access.check(req.headers())
    };
    match check {
        Ok(()) => next.run(req).await,
        Err(r) => {
            hub.stats.requests_refused.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(%client, path, refusal = ?r, "request refused");
            if r == Refusal::Unauthorized && path == "/" {
                Redirect::to("/login").into_response()
            } else {
                refused(r)
            }
        }
    }
}

async fn login_page(State(hub): State<Arc<Hub>>) -> Response {
    if !hub.access.needs_token() {
        return Redirect::to("/").into_response();
    }
    Html(LOGIN.replace("{message}", "")).into_response()
}

#[derive(Deserialize)]
struct LoginForm {
    token: String,
}

async fn login(
    State(hub): State<Arc<Hub>>,
    ConnectInfo(client): ConnectInfo<SocketAddr>,
    Form(f): Form<LoginForm>,
) -> Response {
    if !hub.access.needs_token() {
        return Redirect::to("/").into_response();
    }
    if !hub.limit.allow(client.ip(), Instant::now()) {
        tracing::warn!(%client, "login refused: rate limit");
        return (StatusCode::TOO_MANY_REQUESTS, "too many attempts\n").into_response();
    }
    if !hub.access.token_ok(f.token.trim()) {
        tracing::warn!(%client, "login with a wrong token");
        let page = LOGIN.replace("{message}", "<p class=error>Wrong token.</p>");
        return (StatusCode::UNAUTHORIZED, Html(page)).into_response();
    }
    tracing::info!(%client, "login");
    let c = cookie::Cookie::build((SESSION_COOKIE, hub.access.new_session()))
        .http_only(true)
        .same_site(cookie::SameSite::Strict)
        .path("/")
        .build();
    let mut r = Redirect::to("/").into_response();
    if let Ok(v) = HeaderValue::from_str(&c.to_string()) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
    r
}

async fn state(State(hub): State<Arc<Hub>>) -> Json<Value> {
    let latest: BTreeMap<String, Value> = hub
        .latest
        .lock()
        .map(|l| {
            l.iter()
                .filter_map(|(k, v)| serde_json::from_str(v).ok().map(|v| (k.clone(), v)))
                .collect()
        })
        .unwrap_or_default();
    Json(json!({"drones": hub.drones, "services": hub.units, "latest": latest}))
}

async fn ws(
    State(hub): State<Arc<Hub>>,
    ConnectInfo(client): ConnectInfo<SocketAddr>,
    up: WebSocketUpgrade,
) -> Response {
    up.on_upgrade(move |socket| page_client(hub, socket, client))
}

/// What a page may ask.
#[derive(Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
enum Ask {
    /// The feeds it shows (previews are encoded only for watched drones).
    Watch {
        drones: Vec<u32>,
    },
    Select {
        drone: u32,
        track: u64,
    },
    Headless {
        drone: u32,
    },
    FollowGlobal {
        id: u64,
    },
}

fn answer(hub: &Hub, text: &str, client: SocketAddr, watching: &mut HashSet<u32>) -> Value {
    let ask: Ask = match serde_json::from_str(text) {
        Ok(a) => a,
        Err(e) => return json!({"t": "ack", "ok": false, "why": format!("bad request: {e}")}),
    };
    let (op, r) = match ask {
        Ask::Watch { drones } => {
            let want: HashSet<u32> = drones
                .into_iter()
                .filter(|d| hub.drones.contains(d))
                .collect();
            for d in watching.difference(&want) {
                hub.watch(*d, false);
            }
            for d in want.difference(watching) {
                hub.watch(*d, true);
            }
            *watching = want;
            return json!({"t": "ack", "op": "watch", "ok": true, "drones": watching.iter().collect::<Vec<_>>()});
        }
        Ask::Select { drone, track } if track == 0 => (
            "select",
            Err("track 0 is not a track".into()).map(|()| (drone, track)),
        ),
        Ask::Select { drone, track } => (
            "select",
            hub.request(drone, track, client).map(|()| (drone, track)),
        ),
        Ask::Headless { drone } => (
            "headless",
            hub.request(drone, 0, client).map(|()| (drone, 0)),
        ),
        Ask::FollowGlobal { id } => {
            let best = hub
                .picture
                .lock()
                .ok()
                .and_then(|p| p.contributors.get(&id).and_then(|c| best_view(c, &p.boxes)));
            let r = match best {
                Some((d, t)) => hub.request(d, t, client).map(|()| (d, t)),
                None => Err(format!("global track {id} is seen by no drone now")),
            };
            ("follow_global", r)
        }
    };
    match r {
        Ok((drone, track)) => {
            json!({"t": "ack", "op": op, "ok": true, "drone": drone, "track": track})
        }
        Err(why) => json!({"t": "ack", "op": op, "ok": false, "why": why}),
    }
}

async fn page_client(hub: Arc<Hub>, mut socket: WebSocket, client: SocketAddr) {
    hub.stats.clients.fetch_add(1, Ordering::Relaxed);
    tracing::info!(%client, "page connected");
    let mut events = hub.events.subscribe();
    let mut previews = hub.previews.subscribe();
    let mut watching = HashSet::new();
    let hello = json!({"t": "hello", "pid": std::process::id(), "drones": hub.drones, "services": hub.units});
    let mut first = vec![hello.to_string()];
    if let Ok(l) = hub.latest.lock() {
        first.extend(l.values().map(|v| v.to_string()));
    }
    for m in first {
        if socket.send(Message::Text(m.into())).await.is_err() {
            hub.stats.clients.fetch_sub(1, Ordering::Relaxed);
            return;
        }
    }
    loop {
        tokio::select! {
            e = events.recv() => match e {
                Ok(text) => {
                    if socket.send(Message::Text(text.as_ref().into())).await.is_err() {
                        break;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    hub.stats.ws_lagged.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            p = previews.recv() => match p {
                Ok((d, bytes)) if watching.contains(&d) => {
                    if socket.send(Message::Binary(bytes)).await.is_err() {
                        break;
                    }
                }
                Ok(_) => {}
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    hub.stats.previews_dropped.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            m = socket.recv() => match m {
                Some(Ok(Message::Text(t))) => {
                    let a = answer(&hub, t.as_str(), client, &mut watching);
                    if socket.send(Message::Text(a.to_string().into())).await.is_err() {
                        break;
                    }
                }
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {}
            },
        }
    }
    for d in &watching {
        hub.watch(*d, false);
    }
    hub.stats.clients.fetch_sub(1, Ordering::Relaxed);
    tracing::info!(%client, "page left");
}
