// The operator console in headless Debian chromium, driven by playwright-core, against a
// running fabric (tests/tests/console.rs starts it and reads what this prints).
//
// Env: CONSOLE_URL (http://127.0.0.1:PORT/), NODE_MODULES (where `cargo xtask setup` put
// playwright-core), CHROMIUM (the browser), SHOT (screenshot path), PROFILE (a fresh
// user-data-dir). Prints one line per step, `step NAME {json}`, the line
// `clicked {"drone":D,"track":T}` the moment it clicked a box (the Rust side then reads
// drone/D/command), and `done` at the end. Any failed expectation exits 1 with `fail ...`.
import { createRequire } from "node:module";

const require = createRequire(process.env.NODE_MODULES + "/");
const { chromium } = require("playwright-core");
const BASE = process.env.CONSOLE_URL;
const T = 60_000;

const say = (name, v) => console.log(`${name} ${JSON.stringify(v)}`);
function fail(what, v) {
  console.log(`fail ${what} ${JSON.stringify(v ?? null)}`);
  process.exit(1);
}
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

/// Polls `fn` in the page until it returns a truthy value; fails with `what` on timeout.
async function until(page, what, fn, arg, timeout = T) {
  const t0 = Date.now();
  for (;;) {
    const v = await page.evaluate(fn, arg);
    if (v) return v;
    if (Date.now() - t0 > timeout) fail(what, await page.evaluate(() => ({ connected: skyweave.connected, map: skyweave.map, frames: Object.fromEntries(Object.entries(skyweave.feeds).map(([d, f]) => [d, f.frames])) })));
    await sleep(100);
  }
}

const ctx = await chromium.launchPersistentContext(process.env.PROFILE, {
  executablePath: process.env.CHROMIUM,
  headless: true,
  viewport: { width: 1500, height: 950 },
  args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"],
});
const page = ctx.pages()[0] ?? (await ctx.newPage());
const consoleErrors = [];
page.on("pageerror", (e) => consoleErrors.push(String(e)));
await page.goto(BASE);

// 1. Four feeds that update, boxes where the tracks say, four drones and the count on the map.
await until(page, "four feeds with frames, four drones and a count on the map", () => {
  const S = skyweave;
  return S.connected && S.drones.length === 4 && S.drones.every((d) => S.feeds[d] && S.feeds[d].frames >= 3)
    && S.map.drones === 4 && S.map.count !== null && S.drones.some((d) => (S.drawn[d] || []).length > 0);
});
// Every feed updates: three new frames each (the rate itself, 10 Hz when the fabric keeps
// up, is measured for the README, not asserted on a shared machine).
const frames = () => page.evaluate(() => Object.fromEntries(skyweave.drones.map((d) => [d, skyweave.feeds[d].frames])));
const f0 = await frames(), t0 = Date.now();
await until(page, "every feed updates", (f) => skyweave.drones.every((d) => skyweave.feeds[d].frames >= f[d] + 3), f0, 45_000);
const f1 = await frames(), secs = (Date.now() - t0) / 1000;
const rates = Object.fromEntries(Object.keys(f0).map((d) => [d, Math.round(((f1[d] - f0[d]) / secs) * 10) / 10]));
// Redraw now and read the canvas back: each drawn box is the tracks message's box, and its
// top edge has the box colour in the canvas pixels.
const boxes = await page.evaluate(() => {
  const out = [];
  for (const d of skyweave.drones) {
    drawFeed(d);
    const t = skyweave.feeds[d].tracks, drawn = skyweave.drawn[d] || [];
    const c = document.querySelector(`#feed-${d} canvas`), g = c.getContext("2d");
    for (const k of drawn) {
      const src = t.tracks.find((x) => x.id === k.id);
      const x = Math.round((k.b[0] + k.b[2]) / 2), y = Math.round(k.b[1]);
      const px = Array.from(g.getImageData(x, Math.max(0, y), 1, 1).data.slice(0, 3));
      out.push({ drone: d, id: k.id, same: !!src && JSON.stringify(src.b) === JSON.stringify(k.b), s: k.s, followed: k.followed, px, canvas: [c.width, c.height], frame: [t.w, t.h] });
    }
  }
  return out;
});
const colours = { confirmed: [0x39, 0xe7, 0x5f], followed: [0xff, 0xd2, 0x3f] };
const near = (a, b) => a.every((v, i) => Math.abs(v - b[i]) <= 40);
const checked = boxes.filter((b) => b.s === "confirmed" && b.px.length === 3 && b.frame[1] - 2 > 0);
if (!boxes.length || !boxes.every((b) => b.same && b.canvas[0] === b.frame[0])) fail("drawn boxes are the tracks' boxes", boxes);
const coloured = checked.filter((b) => near(b.px, b.followed ? colours.followed : colours.confirmed));
if (checked.length && coloured.length < Math.ceil(checked.length / 2)) fail("box edges carry the box colour in the canvas", checked);
// Both in one evaluation (one turn of the page's event loop): read apart, a global tracks
// message in between made them disagree (seen once: count 0, shown 6). The count shown is
// the newest global tracks message's, set as it comes; the map's is the one it was last
// drawn with, at the next animation frame (seen once: map 11, shown 10).
const { map, global, shownCount } = await page.evaluate(() => ({
  map: skyweave.map,
  global: skyweave.global && skyweave.global.count,
  shownCount: document.getElementById("count").textContent,
}));
if (String(global) !== shownCount) fail("the count shown is the global tracks' count", { global, map, shownCount });
if (typeof map.count !== "number") fail("the map was drawn with a count", { map });
say("step feeds", { rates, boxes: boxes.length, coloured: coloured.length, of: checked.length, map });

// 2. Click a confirmed box that is not followed: guidance follows it, and the page shows it.
// A box can move or go between the frame it was found in and the click: up to five tries,
// each on a box found afresh.
let target, clicked;
for (let attempt = 0; attempt < 5 && !(clicked && clicked.drone !== undefined); attempt++) {
  target = await until(page, "a confirmed track that is not followed", () => {
    for (const d of skyweave.drones) {
      const f = skyweave.feeds[d], fol = f.cmd ? f.cmd.target : 0;
      const k = (skyweave.drawn[d] || []).find((k) => k.s === "confirmed" && k.id !== fol && (k.b[2] - k.b[0]) > 6);
      if (k) {
        const c = document.querySelector(`#feed-${d} canvas`), r = c.getBoundingClientRect();
        return { drone: d, track: k.id, x: r.left + ((k.b[0] + k.b[2]) / 2) * r.width / c.width, y: r.top + ((k.b[1] + k.b[3]) / 2) * r.height / c.height };
      }
    }
    return null;
  });
  await page.evaluate(() => { skyweave.lastClick = undefined; });
  await page.mouse.click(target.x, target.y);
  clicked = await page.evaluate(() => ({ ...skyweave.lastClick, now: performance.now() }));
}
if (clicked.drone === undefined) fail("the click hit a box (five tries)", target);
const tClick = Date.now();
say("clicked", { drone: clicked.drone, track: clicked.track });
const shown = await until(page, "the page shows the drone following the clicked track", (c) => {
  const el = document.getElementById("feed-" + c.drone);
  const sw = skyweave.switches.find((s) => s.drone === c.drone && s.track === c.track);
  return el.dataset.state === "following" && el.dataset.followed === String(c.track) && sw ? { ms: sw.ms } : null;
}, clicked, 45_000);
const changes = await page.evaluate((c) => skyweave.changes.filter((x) => x.drone === c.drone && x.at >= c.at).map((x) => ({ ...x, at: Math.round(x.at - c.at) })), clicked);
await page.screenshot({ path: process.env.SHOT });
say("step follow", { drone: clicked.drone, track: clicked.track, page_ms: Date.now() - tClick, console_ms: shown.ms, changes });

// The control that returns it to headless.
await page.click(`#feed-${clicked.drone} button`);
await until(page, "back to headless", (d) => {
  const s = document.getElementById("feed-" + d).dataset.state;
  return s === "headless" || s === "holding" || s === "searching";
}, clicked.drone, 20_000);
say("step headless", { drone: clicked.drone });

// A click on a global track asks the drone that sees it best to follow it.
const g = await until(page, "a global track to click on the map", () => {
  const S = skyweave, k = S.global && S.global.tracks.find((k) => k.s === "confirmed" && k.drones.length);
  if (!k) return null;
  const { c, px, py } = mapView(), r = c.getBoundingClientRect();
  return { id: k.id, x: r.left + px(k.x) * r.width / c.width, y: r.top + py(k.y) * r.height / c.height };
});
const acks = await page.evaluate(() => skyweave.acks.length);
await page.mouse.click(g.x, g.y);
const ack = await until(page, "an answer to the map click", (n) => skyweave.acks.slice(n).find((a) => a.op === "follow_global"), acks, 10_000);
if (!ack.ok && !/seen by no drone/.test(ack.why)) fail("the map click was taken", ack);
say("step map", { global: g.id, ack });

// A wrong origin is refused: a page of another origin (data:, origin "null") opens the socket.
const other = await ctx.newPage();
await other.goto("data:text/html,<title>other</title>");
const wsUrl = BASE.replace(/^http/, "ws") + "ws";
const foreign = await other.evaluate((u) => new Promise((res) => {
  const w = new WebSocket(u);
  w.onopen = () => res("open");
  w.onclose = () => res("refused");
  setTimeout(() => res("timeout"), 10_000);
}), wsUrl);
await other.close();
if (foreign !== "refused") fail("a WebSocket from another origin is refused", foreign);
say("step origin", { foreign });

// 3. A watched service killed: the strip shows it (down or a new pid and a restart), and
// it recovers.
const victim = "tracker-1";
const before = await until(page, `${victim} up in the health strip`, (n) => {
  const s = skyweave.health && skyweave.health.services.find((s) => s.name === n);
  return s && s.up && s.pid ? s : null;
}, victim);
process.kill(before.pid, "SIGKILL");
let sawDown = false;
const after = await until(page, `${victim} back with a new pid and a restart`, (a) => {
  const s = skyweave.health.services.find((s) => s.name === a.n);
  const el = document.querySelector(`.svc[data-name="${a.n}"]`);
  if (s && !s.up) window.__sawDown = true;
  return s && s.up && s.pid !== a.pid && s.restarts >= 1 && el && el.dataset.restarts === String(s.restarts) ? { ...s, sawDown: !!window.__sawDown } : null;
}, { n: victim, pid: before.pid }, 30_000);
sawDown = after.sawDown;
await until(page, `drone 1's tracks flow again after ${victim} restarted`, () => {
  const f = skyweave.feeds[1];
  return f && performance.now() - f.tracksAt < 1000;
}, null, 30_000);
say("step service_restart", { victim, old_pid: before.pid, new_pid: after.pid, restarts: after.restarts, saw_down: sawDown });

// 4. The console itself killed: the page says so, reconnects by itself, and updates again.
const cpid = await page.evaluate(() => skyweave.consolePid);
const d0 = await page.evaluate(() => skyweave.disconnects);
process.kill(cpid, "SIGKILL");
await until(page, "the page shows the console unreachable", (n) => skyweave.disconnects > n, d0, 10_000);
const back = await until(page, "the page reconnected to a new console", (p) =>
  skyweave.connected && skyweave.consolePid !== p && document.getElementById("link").dataset.state === "up" ? skyweave.consolePid : null, cpid, 30_000);
const fr = await page.evaluate(() => skyweave.feeds[0].frames);
await until(page, "frames again after the reconnect", (n) => skyweave.feeds[0].frames > n + 3, fr, 20_000);
say("step console_restart", { old_pid: cpid, new_pid: back, reloads: 0 });

if (consoleErrors.length) fail("no script errors on the page", consoleErrors);
await ctx.close();
console.log("done");
