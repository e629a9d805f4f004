// skyweave operator console: feeds with tracks, click to follow, the map, the health strip.
// One WebSocket brings JSON updates and binary JPEG previews; it reconnects by itself.
// `window.skyweave` holds what the page shows (the browser tests read it).
"use strict";
const S = (window.skyweave = {
  connected: false, connects: 0, disconnects: 0,
  drones: [], services: [], feeds: {}, global: null, targets: {}, health: null,
  drawn: {}, map: { drones: 0, tracks: 0, count: null }, acks: [], switches: [], changes: [],
});
const COLORS = ["#4fc3f7", "#ff8a65", "#ba68c8", "#aed581", "#ffd54f", "#4db6ac", "#f06292", "#90a4ae"];
const $ = (id) => document.getElementById(id);
let ws = null;

function send(o) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(o)); }

function sendWatch() { send({ op: "watch", drones: document.hidden ? [] : S.drones }); }
document.addEventListener("visibilitychange", sendWatch);

function connect() {
  const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws";
  ws = new WebSocket(url);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { S.connected = true; S.connects++; link(); };
  ws.onclose = () => {
    if (S.connected) S.disconnects++;
    S.connected = false; link();
    setTimeout(connect, 500);
  };
  ws.onmessage = (e) => (typeof e.data === "string" ? onJson(JSON.parse(e.data)) : onPreview(e.data));
}

function link() {
  const l = $("link");
  l.className = "link " + (S.connected ? "up" : "down");
  l.dataset.state = S.connected ? "up" : "down";
  l.textContent = S.connected ? "live" : "console unreachable: reconnecting…";
}

function note(text) { $("note").textContent = text; }

function onJson(m) {
  switch (m.t) {
    case "hello": hello(m); break;
    case "tracks": feed(m.drone).tracks = m; feed(m.drone).tracksAt = performance.now(); dirty(m.drone); dirtyMap(); break;
    case "cmd": feed(m.drone).cmd = m; feed(m.drone).cmdAt = performance.now(); stateLabel(m.drone); dirty(m.drone); break;
    case "targets": S.targets[m.drone] = m; dirtyMap(); break;
    case "global": S.global = m; $("count").textContent = m.count; dirtyMap(); break;
    case "health": S.health = m; healthStrip(m); break;
    case "ack":
      S.acks.push(m);
      if (!m.ok) note("refused: " + m.why);
      else if (m.op !== "watch") note(m.track ? `drone ${m.drone}: follow #${m.track} asked` : `drone ${m.drone}: back to headless`);
      break;
    case "switch": S.switches.push(m); note(`drone ${m.drone} follows #${m.track} (${m.ms} ms after the click)`); break;
  }
}

function hello(m) {
  S.services = m.services; S.consolePid = m.pid;
  if (JSON.stringify(S.drones) !== JSON.stringify(m.drones)) {
    S.drones = m.drones;
    const box = $("feeds");
    box.innerHTML = "";
    for (const d of m.drones) box.appendChild(feedElement(d));
  }
  sendWatch();
}

function feed(d) {
  if (!S.feeds[d]) S.feeds[d] = { frames: 0, img: null, tracks: null, cmd: null, seq: 0, frameAt: 0, tracksAt: 0, cmdAt: 0 };
  return S.feeds[d];
}

function feedElement(d) {
  const el = document.createElement("div");
  el.className = "feed"; el.id = "feed-" + d; el.dataset.drone = d;
  el.innerHTML = `<div class="bar"><b style="color:${COLORS[d % COLORS.length]}">drone ${d}</b>
    <span class="state" data-state="">–</span><span class="target"></span><span class="stale"></span>
    <button type="button" title="follow the tracker's own pick again">headless</button></div>
    <canvas width="640" height="360"></canvas>`;
  el.querySelector("button").onclick = () => send({ op: "headless", drone: d });
  el.querySelector("canvas").addEventListener("click", (e) => clickFeed(d, e));
  return el;
}

function onPreview(buf) {
  const v = new DataView(buf);
  if (v.getUint8(0) !== 70) return; // 'F'
  const d = v.getUint32(1, true), seq = Number(v.getBigUint64(5, true));
  const blob = new Blob([new Uint8Array(buf, 25)], { type: "image/jpeg" });
  createImageBitmap(blob).then((img) => {
    const f = feed(d);
    if (f.img && f.img.close) f.img.close();
    f.img = img; f.seq = seq; f.frames++; f.frameAt = performance.now();
    dirty(d);
  }).catch(() => {});
}

// Drawing, coalesced to one per animation frame.
const dirtyFeeds = new Set();
let mapDirty = false, scheduled = false;
function schedule() { if (!scheduled) { scheduled = true; requestAnimationFrame(render); } }
function dirty(d) { dirtyFeeds.add(d); schedule(); }
function dirtyMap() { mapDirty = true; schedule(); }
function render() {
  scheduled = false;
  for (const d of dirtyFeeds) drawFeed(d);
  dirtyFeeds.clear();
  if (mapDirty) { mapDirty = false; drawMap(); }
}

function followed(f) {
  if (f.cmd && f.cmd.mode === "follow" && f.cmd.target) return f.cmd.target;
  return f.tracks && f.tracks.follow.status === "following" ? f.tracks.follow.followed : 0;
}

function drawFeed(d) {
  const el = $("feed-" + d), f = feed(d);
  if (!el) return;
  const c = el.querySelector("canvas"), g = c.getContext("2d");
  const t = f.tracks, w = (t && t.w) || (f.img && f.img.width) || 640, h = (t && t.h) || (f.img && f.img.height) || 360;
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
  if (f.img) g.drawImage(f.img, 0, 0, w, h); else { g.fillStyle = "#000"; g.fillRect(0, 0, w, h); }
  const drawn = [];
  if (t) {
    const fol = followed(f);
    g.font = "14px system-ui, sans-serif";
    for (const k of t.tracks) {
      const [x1, y1, x2, y2] = k.b, isFol = k.id === fol;
      if (k.s === "lost" && !isFol) continue; // coasting on its prediction: not seen now
      g.setLineDash(k.s === "tentative" ? [5, 4] : []);
      g.lineWidth = isFol ? 4 : 2;
      g.strokeStyle = isFol ? "#ffd23f" : k.s === "confirmed" ? "#39e75f" : k.s === "tentative" ? "#a0a0a0" : "#707070";
      g.strokeRect(x1, y1, x2 - x1, y2 - y1);
      g.setLineDash([]);
      g.fillStyle = g.strokeStyle;
      g.fillText((isFol ? "▶ #" : "#") + k.id, x1, Math.max(14, y1 - 4));
      drawn.push({ id: k.id, b: k.b, s: k.s, followed: isFol, seq: t.seq });
    }
  }
  S.drawn[d] = drawn;
  el.dataset.followed = followed(f);
  const stale = performance.now() - f.frameAt > 2000 ? "no video" : "";
  el.querySelector(".stale").textContent = stale;
}

function stateLabel(d) {
  const el = $("feed-" + d), f = feed(d);
  if (!el || !f.cmd) return;
  const s = el.querySelector(".state");
  if (s.dataset.state !== f.cmd.state || el.dataset.target !== String(f.cmd.target)) {
    S.changes.push({ drone: d, state: f.cmd.state, target: f.cmd.target, at: performance.now() });
    if (S.changes.length > 200) S.changes.shift();
  }
  el.dataset.target = f.cmd.target;
  s.textContent = f.cmd.state; s.className = "state " + f.cmd.state; s.dataset.state = f.cmd.state;
  el.dataset.state = f.cmd.state;
  el.querySelector(".target").textContent = f.cmd.mode === "follow" ? "#" + f.cmd.target : "";
}

function clickFeed(d, e) {
  const f = feed(d), c = e.currentTarget, r = c.getBoundingClientRect();
  const x = ((e.clientX - r.left) * c.width) / r.width, y = ((e.clientY - r.top) * c.height) / r.height;
  if (!f.tracks) return;
  const hit = f.tracks.tracks
    .filter((k) => x >= k.b[0] && x <= k.b[2] && y >= k.b[1] && y <= k.b[3])
    .sort((a, b) => (a.b[2] - a.b[0]) * (a.b[3] - a.b[1]) - (b.b[2] - b.b[0]) * (b.b[3] - b.b[1]))[0];
  if (hit) { S.lastClick = { drone: d, track: hit.id, at: performance.now() }; send({ op: "select", drone: d, track: hit.id }); }
}

// The map: ENU metres, north up, plain Canvas 2D.
let extent = 30;
function mapView() {
  const c = $("map"), n = Math.min(c.width, c.height);
  let need = 20;
  for (const d of S.drones) {
    const t = feed(d).tracks;
    if (t) need = Math.max(need, Math.abs(t.pose.x) + 8, Math.abs(t.pose.y) + 8);
  }
  if (S.global) for (const k of S.global.tracks) need = Math.max(need, Math.abs(k.x) + 5, Math.abs(k.y) + 5);
  extent = Math.max(need, extent * 0.995);
  const s = n / 2 / extent;
  return { c, s, px: (x) => c.width / 2 + x * s, py: (y) => c.height / 2 - y * s };
}

function drawMap() {
  const { c, s, px, py } = mapView(), g = c.getContext("2d");
  g.fillStyle = "#0d1013"; g.fillRect(0, 0, c.width, c.height);
  g.strokeStyle = "#1f262e"; g.lineWidth = 1; g.font = "11px system-ui, sans-serif"; g.fillStyle = "#5d6873";
  const step = extent > 60 ? 20 : 10;
  for (let m = -Math.floor(extent / step) * step; m <= extent; m += step) {
    g.beginPath(); g.moveTo(px(m), 0); g.lineTo(px(m), c.height); g.stroke();
    g.beginPath(); g.moveTo(0, py(m)); g.lineTo(c.width, py(m)); g.stroke();
    g.fillText(m + " m", px(m) + 2, c.height - 4);
  }
  g.fillText("N ↑  E →", 6, 14);
  let drones = 0;
  for (const d of S.drones) {
    const t = feed(d).tracks, col = COLORS[d % COLORS.length];
    if (!t) continue;
    if (t.footprint) {
      g.beginPath();
      t.footprint.forEach(([x, y], i) => (i ? g.lineTo(px(x), py(y)) : g.moveTo(px(x), py(y))));
      g.closePath(); g.fillStyle = col + "22"; g.fill(); g.strokeStyle = col + "88"; g.stroke();
    }
    const tg = S.targets[d];
    if (tg) { g.strokeStyle = col; for (const [x, y] of tg.pts) { g.beginPath(); g.moveTo(px(x) - 3, py(y) - 3); g.lineTo(px(x) + 3, py(y) + 3); g.moveTo(px(x) + 3, py(y) - 3); g.lineTo(px(x) - 3, py(y) + 3); g.stroke(); } }
    const x = px(t.pose.x), y = py(t.pose.y), a = -t.pose.yaw;
    g.save(); g.translate(x, y); g.rotate(a);
    g.beginPath(); g.moveTo(12, 0); g.lineTo(-8, 7); g.lineTo(-4, 0); g.lineTo(-8, -7); g.closePath();
    g.fillStyle = col; g.fill(); g.restore();
    g.fillStyle = col; g.fillText("drone " + d, x + 10, y - 8);
    drones++;
  }
  let tracks = 0;
  if (S.global) {
    for (const k of S.global.tracks) {
      const conf = k.s === "confirmed";
      g.strokeStyle = conf ? "#ffffff66" : "#ffffff22"; g.lineWidth = 1.5;
      g.beginPath(); k.trail.forEach(([x, y], i) => (i ? g.lineTo(px(x), py(y)) : g.moveTo(px(x), py(y)))); g.stroke();
      g.beginPath(); g.arc(px(k.x), py(k.y), conf ? 5 : 3, 0, 2 * Math.PI);
      g.fillStyle = conf ? "#ffffff" : "#888"; g.fill();
      g.fillText("#" + k.id, px(k.x) + 7, py(k.y) + 4);
      tracks++;
    }
    g.font = "bold 16px system-ui, sans-serif"; g.fillStyle = "#fff";
    g.fillText("people: " + S.global.count, c.width - 110, 20);
  }
  S.map = { drones, tracks, count: S.global ? S.global.count : null, extent, scale: s };
}

$("map").addEventListener("click", (e) => {
  if (!S.global) return;
  const { c, px, py } = mapView(), r = c.getBoundingClientRect();
  const x = ((e.clientX - r.left) * c.width) / r.width, y = ((e.clientY - r.top) * c.height) / r.height;
  let best = null, bd = 15;
  for (const k of S.global.tracks) {
    const dd = Math.hypot(px(k.x) - x, py(k.y) - y);
    if (dd < bd) { bd = dd; best = k; }
  }
  if (best) send({ op: "follow_global", id: best.id });
});

function healthStrip(m) {
  const box = $("health");
  box.innerHTML = "";
  for (const s of m.services) {
    const el = document.createElement("div");
    el.className = "svc " + (s.up ? "up" : "down");
    el.dataset.name = s.name; el.dataset.up = s.up; el.dataset.restarts = s.restarts; el.dataset.pid = s.pid || "";
    el.innerHTML = s.seen
      ? `<b>${s.name}</b> ${s.up ? "up" : "DOWN"} <span class="k">pid</span> ${s.pid} <span class="k">restarts</span> ${s.restarts}
         <span class="k">in</span> ${s.in_per_s}/s <span class="k">out</span> ${s.out_per_s}/s <span class="k">drops</span> ${s.drops}`
      : `<b>${s.name}</b> never heard`;
    box.appendChild(el);
  }
  $("latency").innerHTML = "since capture: " + (m.latency || []).map((l) => `${l.stage} <b>${l.ms} ms</b>`).join(" · ");
  for (const d of S.drones) drawFeedStale(d);
}

function drawFeedStale(d) {
  const el = $("feed-" + d), f = feed(d);
  if (el) el.querySelector(".stale").textContent = performance.now() - f.frameAt > 2000 ? "no video" : "";
}

link();
connect();
