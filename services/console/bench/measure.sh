#!/usr/bin/env bash
# Console cost and the fabric's latency with and without a watcher (README "Operator
# console"). Usage: services/console/bench/measure.sh [BIN_DIR] [SECONDS]
# Runs configs/default.toml (flip TTA off, console on a free port, no probe service) under
# `skyweave up` in a fabric of its own; for SECONDS without a page, then SECONDS with one
# headless chromium page watching all four feeds: the console's CPU (utime+stime from
# /proc) and VmRSS, the previews the page got, and `skyweave probe` on the tracks, targets
# and commands topics (latency since capture) in each half.
set -euo pipefail
REPO=$(cd "$(dirname "$0")/../../.." && pwd)
BIN=${1:-$REPO/target/release}
SECS=${2:-30}
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$REPO/target/onnxruntime/lib/libonnxruntime.so}
export SKYWEAVE_NAMESPACE=measure$$
TMP=$(mktemp -d)
PORT=$(python3 -c 'import socket;s=socket.socket();s.bind(("127.0.0.1",0));print(s.getsockname()[1])')
python3 - "$REPO/configs/default.toml" "$TMP/m.toml" "$PORT" <<'PY'
import sys
s = open(sys.argv[1]).read()
s = s.replace('flip_tta = true', 'flip_tta = false').replace('listen = "127.0.0.1:8080"', f'listen = "127.0.0.1:{sys.argv[3]}"')
s = s[:s.index('[[service]]\nname = "probe"')]
open(sys.argv[2], 'w').write(s)
PY
cd "$REPO"
"$BIN/skyweave" up "$TMP/m.toml" >"$TMP/up.log" 2>&1 &
UP=$!
trap 'kill -TERM $UP 2>/dev/null; wait $UP 2>/dev/null; rm -rf "$TMP"' EXIT
for _ in $(seq 1 120); do grep -q '\[detector\] detector ready' "$TMP/up.log" && grep -q '\[console\] console ready' "$TMP/up.log" && break; sleep 1; done
sleep 5
CPID=$(grep -o 'started unit=console pid=[0-9]*' "$TMP/up.log" | tail -1 | grep -o '[0-9]*$')
TICK=$(getconf CLK_TCK)
cpu() { awk '{print $14 + $15}' "/proc/$CPID/stat"; }
# Every chromium process's CPU (the watching page runs on the same machine here).
browser_cpu() { cat /proc/[0-9]*/stat 2>/dev/null | awk '$2 ~ /^\(chrom/ {t += $14 + $15} END {print t + 0}'; }
rss() { awk '/VmRSS/ {print $2}' "/proc/$CPID/status"; }
probe() {
    "$BIN/skyweave" probe --config "$TMP/m.toml" --name "probe-$1" --for "${SECS}s" --every "${SECS}s" \
        drone/0/frame drone/0/detections drone/0/tracks drone/0/targets drone/0/command \
        drone/1/frame drone/1/tracks drone/1/command global/tracks 2>/dev/null | sed -n '/-- totals --/,$p' 
}
half() {
    local c0 c1 b0 b1
    c0=$(cpu) b0=$(browser_cpu)
    probe "$1" >"$TMP/probe-$1.txt"
    c1=$(cpu) b1=$(browser_cpu)
    echo "== $1: load average $(cut -d' ' -f1-3 /proc/loadavg), console CPU $(python3 -c "print(round(($c1-$c0)/$TICK/$SECS*100,1))") % of one core, VmRSS $(rss) kB; chromium CPU $(python3 -c "print(round(($b1-$b0)/$TICK/$SECS*100,1))") % of one core"
    cat "$TMP/probe-$1.txt"
}
half no-watcher
cat >"$TMP/watch.mjs" <<'JS'
import { createRequire } from "node:module";
const require = createRequire(process.env.NODE_MODULES + "/");
const { chromium } = require("playwright-core");
const ctx = await chromium.launchPersistentContext(process.env.PROFILE, { executablePath: "/usr/bin/chromium", headless: true,
  args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"] });
const page = ctx.pages()[0];
await page.goto(process.env.CONSOLE_URL);
await new Promise((r) => setTimeout(r, 3000));
const f = () => page.evaluate(() => Object.fromEntries(skyweave.drones.map((d) => [d, skyweave.feeds[d].frames])));
const a = await f(), t0 = Date.now();
// Every 5 s a click on a confirmed box that its drone does not follow (click to command).
while (Date.now() - t0 < Number(process.env.SECS) * 1000 - 5000) {
  await new Promise((r) => setTimeout(r, 5000));
  const t = await page.evaluate(() => {
    for (const d of skyweave.drones) {
      const f = skyweave.feeds[d], fol = f.cmd ? f.cmd.target : 0;
      const k = (skyweave.drawn[d] || []).find((k) => k.s === "confirmed" && k.id !== fol);
      if (!k) continue;
      const c = document.querySelector(`#feed-${d} canvas`), r = c.getBoundingClientRect();
      return { x: r.left + ((k.b[0] + k.b[2]) / 2) * r.width / c.width, y: r.top + ((k.b[1] + k.b[3]) / 2) * r.height / c.height };
    }
    return null;
  });
  if (t) await page.mouse.click(t.x, t.y);
}
await new Promise((r) => setTimeout(r, Math.max(0, Number(process.env.SECS) * 1000 - (Date.now() - t0))));
const b = await f();
console.log("click to command, ms: " + JSON.stringify(await page.evaluate(() => skyweave.switches.map((s) => s.ms))));
console.log("previews per second per drone: " + JSON.stringify(Object.fromEntries(Object.keys(a).map((d) => [d, Math.round((b[d] - a[d]) / Number(process.env.SECS) * 10) / 10]))));
await ctx.close();
JS
CONSOLE_URL=http://127.0.0.1:$PORT/ NODE_MODULES=$REPO/target/browser/node_modules PROFILE=$TMP/profile SECS=$SECS \
    node "$TMP/watch.mjs" >"$TMP/watch.txt" &
WATCH=$!
sleep 3
half watched
wait $WATCH
cat "$TMP/watch.txt"
