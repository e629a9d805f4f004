#!/usr/bin/env python3
"""The gateway's figures on two hosts made as network namespaces (as tests/tests/gateway_netns.rs
makes them): host A runs the simulated drones up to the localizers and the gateway (out:
drone/*/targets, health/*), host B the global tracker and the gateway (in: the same), TLS and
passwords on, at [fabric] rate_hz = 30, for each drone count of DRONES (default "4 8 16").

Per drone count, over a window of WINDOW seconds (default 20) after WARM seconds (default 12):
- added latency of the targets crossing: B's receive - A's receive of the same (drone, seq), both
  taken by a global-listen peer on one CLOCK_MONOTONIC, p50 and p99;
- bandwidth of each crossing topic: the A gateway's out_bytes_<kind> / out_msgs_<kind> over the
  window, and the veth's bytes (TLS, Zenoh and TCP included) from `ip -s link`;
- CPU of each gateway (utime + stime of /proc/PID/stat over the window, % of one core);
- the detector: targets messages per second per drone on A (what one detector serves), and its
  per-stage times from `skyweave profile` (run for PROFILE_S seconds after the window);
- the machine's load (`uptime`) before and after.

Writes target/gateway-figures/summary.json and prints one table. Needs root (ip netns), the
binaries of $PROFILE (default release: `cargo build --release -p gateway -p detector -p tracker
-p localizer -p global-tracker -p ingest -p skyweave --bins`) and the debug test peer
`global-listen` (`cargo build -p skyweave-tests --bin global-listen`). Run from the repository
root: tools/gateway-figures.sh.
"""

import json
import os
import re
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "target" / "gateway-figures"
PROFILE = os.environ.get("PROFILE", "release")
BIN = REPO / "target" / PROFILE
PEER = REPO / "target" / "debug" / "global-listen"
DRONES = [int(n) for n in os.environ.get("DRONES", "4 8 16").split()]
WARM = float(os.environ.get("WARM", "12"))
WINDOW = float(os.environ.get("WINDOW", "20"))
PROFILE_S = float(os.environ.get("PROFILE_S", "10"))
TAG = f"swgf{os.getpid()}"
A_ADDR, B_ADDR = "10.231.1.1", "10.231.1.2"
PORT = 7447
KINDS = ["targets", "health"]


def ip(*args, check=True):
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        sys.exit(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r.stdout


def netns_up():
    for side, addr in (("a", A_ADDR), ("b", B_ADDR)):
        ip("netns", "add", TAG + side)
    ip("link", "add", f"v{TAG}a", "netns", TAG + "a", "type", "veth", "peer", "name",
       f"v{TAG}b", "netns", TAG + "b")
    for side, addr in (("a", A_ADDR), ("b", B_ADDR)):
        ns = TAG + side
        ip("-n", ns, "addr", "add", f"{addr}/30", "dev", f"v{TAG}{side}")
        ip("-n", ns, "link", "set", f"v{TAG}{side}", "up")
        ip("-n", ns, "link", "set", "lo", "up")


def netns_down():
    for side in "ab":
        ns = TAG + side
        pids = ip("netns", "pids", ns, check=False).split()
        for p in pids:
            try:
                os.kill(int(p), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass
        ip("netns", "del", ns, check=False)


def veth_tx(side):
    line = ip("-n", TAG + side, "-s", "-o", "link", "show", "dev", f"v{TAG}{side}")
    parts = [p.strip() for p in line.split("\\")]
    i = next(i for i, p in enumerate(parts) if p.startswith("TX:"))
    return int(parts[i + 1].split()[0])


def cpu_ticks(pid):
    with open(f"/proc/{pid}/stat") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return int(rest[11]) + int(rest[12])


def sections():
    """configs/default.toml before its first [[drone]], with the figures' fabric."""
    text = (REPO / "configs" / "default.toml").read_text()
    head = text.split("\n[[drone]]", 1)[0]
    subs = [
        (r"(?m)^rate_hz = .*$", "rate_hz = 30.0"),
        (r"(?m)^shm_budget_mib = .*$", "shm_budget_mib = 4096"),
        (r"(?m)^nodes = .*$", "nodes = 96"),
    ]
    for pat, new in subs:
        head, n = re.subn(pat, new, head)
        assert n >= 1, pat
    return head


def drones(n):
    """n drones hovering on a ring of 21 m at 15 m, each facing the centre."""
    import math
    out = []
    for d in range(n):
        a = 2 * math.pi * d / n + math.pi / 4
        x, y = 21.0 * math.cos(a), 21.0 * math.sin(a)
        yaw = math.degrees(math.atan2(-y, -x))
        out.append(f"[[drone]]\nid = {d}\nstart = [{x:.3f}, {y:.3f}, 15.0]\nyaw_deg = {yaw:.3f}\n")
    return "\n".join(out)


def service(name, program, *extra):
    args = ", ".join(f'"{a}"' for a in ["--config", "{config}", *extra])
    return f'[[service]]\nname = "{name}"\nprogram = "{program}"\nargs = [{args}]\n'


def gateway(site, listen, connect, out, inn, certs):
    lst = lambda v: "[" + ", ".join(f'"{x}"' for x in v) + "]"
    return (
        f'[gateway]\nsite = "{site}"\nmode = "peer"\n'
        f'listen = {lst([f"tls/{listen}:{PORT}"])}\nconnect = {lst([f"tls/{connect}:{PORT}"])}\n'
        f"out = {lst(out)}\nin = {lst(inn)}\n"
        f'tls_root_ca = "{certs}/ca.pem"\ntls_cert = "{certs}/{site}.pem"\n'
        f'tls_key = "{certs}/{site}.key"\ncredentials = "{certs}/{site}.credentials"\n'
        f'users = "{certs}/users"\n'
    )


def configs(n, certs):
    topics = ["drone/*/targets", "health/*"]
    base = sections() + "\n" + drones(n) + "\n"
    a = [service("ingest", "skyweave-ingest"), service("detector", "skyweave-detector")]
    for d in range(n):
        a.append(service(f"tracker-{d}", "skyweave-tracker", "--drone", str(d)))
        a.append(service(f"localizer-{d}", "skyweave-localizer", "--drone", str(d)))
    a.append(service("gateway", "skyweave-gateway"))
    b = [service("global-tracker", "skyweave-global-tracker"), service("gateway", "skyweave-gateway")]
    pa, pb = OUT / f"a-{n}.toml", OUT / f"b-{n}.toml"
    pa.write_text(base + gateway("a", A_ADDR, B_ADDR, topics, [], certs) + "\n" + "\n".join(a))
    pb.write_text(base + gateway("b", B_ADDR, A_ADDR, [], topics, certs) + "\n" + "\n".join(b))
    return pa, pb


def in_host(side, ns, argv, out):
    env = dict(os.environ, SKYWEAVE_NAMESPACE=ns)
    return subprocess.Popen(["ip", "netns", "exec", TAG + side, *map(str, argv)], env=env,
                            cwd=REPO, stdout=open(out, "w"), stderr=subprocess.STDOUT)


def fields(line):
    return dict(kv.split("=", 1) for kv in line.split() if "=" in kv)


def health_lines(path, unit):
    out = []
    for line in open(path):
        w = line.split()
        if len(w) > 2 and w[0] == "health" and w[1] == unit:
            f = fields(line)
            out.append({k: int(v) for k, v in f.items() if v.isdigit()})
    return out


def targets_lines(path):
    out = {}
    for line in open(path):
        if line.startswith("targets "):
            w = line.split()
            f = fields(line)
            out[(int(w[1]), int(f["seq"]))] = int(f["at"])
    return out


def at_window(hs, t0, t1):
    """The first heartbeat line at or after t0 and the last at or before t1."""
    inside = [h for h in hs if t0 <= h.get("at", 0) <= t1]
    return (inside[0], inside[-1]) if len(inside) >= 2 else (None, None)


def pct(v, p):
    v = sorted(v)
    return v[round((len(v) - 1) * p)] if v else float("nan")


def run(n, certs):
    pa, pb = configs(n, certs)
    ns_a, ns_b = f"{TAG}n{n}a", f"{TAG}n{n}b"
    la_out, lb_out = OUT / f"listen-a-{n}.txt", OUT / f"listen-b-{n}.txt"
    procs = [
        in_host("b", ns_b, [BIN / "skyweave", "up", pb], OUT / f"up-b-{n}.txt"),
        in_host("a", ns_a, [BIN / "skyweave", "up", pa], OUT / f"up-a-{n}.txt"),
        in_host("a", ns_a, [PEER, "--config", pa, "--targets", "--health", "gateway",
                            "--health", "detector"], la_out),
        in_host("b", ns_b, [PEER, "--config", pb, "--targets", "--health", "gateway",
                            "--health", "global-tracker"], lb_out),
    ]
    load0 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    time.sleep(WARM)
    gw = {s: health_lines(p, "gateway") for s, p in (("a", la_out), ("b", lb_out))}
    pids = {s: gw[s][-1]["pid"] for s in "ab" if gw[s]}
    if len(pids) < 2:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        sys.exit(f"{n} drones: no gateway heartbeat after {WARM} s (see {OUT}/up-*-{n}.txt)")
    t0, tx0 = time.monotonic_ns(), veth_tx("a")
    c0 = {s: cpu_ticks(p) for s, p in pids.items()}
    time.sleep(WINDOW)
    t1, tx1 = time.monotonic_ns(), veth_tx("a")
    c1 = {s: cpu_ticks(p) for s, p in pids.items()}
    secs = (t1 - t0) / 1e9
    prof_dir = OUT / f"profile-{n}"
    prof = in_host("a", ns_a, [BIN / "skyweave", "profile", "--config", pa, "--for",
                               f"{PROFILE_S:.0f}s", "--out", prof_dir], OUT / f"profile-{n}.txt")
    prof.wait(timeout=PROFILE_S + 60)
    load1 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    for p in procs:
        p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
    tck = os.sysconf("SC_CLK_TCK")
    ta, tb = targets_lines(la_out), targets_lines(lb_out)
    sent = {k: v for k, v in ta.items() if t0 <= v < t1}
    delays = [(tb[k] - v) / 1e6 for k, v in sent.items() if k in tb]
    h0, h1 = at_window(health_lines(la_out, "gateway"), t0, t1)
    span = (h1["at"] - h0["at"]) / 1e9 if h0 else float("nan")
    topics = {}
    for kind in KINDS:
        b = (h1.get(f"out_bytes_{kind}", 0) - h0.get(f"out_bytes_{kind}", 0)) if h0 else 0
        m = (h1.get(f"out_msgs_{kind}", 0) - h0.get(f"out_msgs_{kind}", 0)) if h0 else 0
        topics[kind] = {"bytes_per_s": b / span, "msgs_per_s": m / span,
                        "bytes_per_msg": b / m if m else None}
    per_drone = len(sent) / secs / n
    stages = {}
    try:
        s = json.loads((prof_dir / "summary.json").read_text())
        for st in s.get("stages", []):
            if st["key"].startswith("detector."):
                stages[st["key"]] = st.get("p50_ms")
    except (OSError, ValueError, KeyError):
        pass
    d0, d1 = at_window(health_lines(la_out, "detector"), t0, t1)
    det = {k: d1[k] - d0[k] for k in d1 if k in d0 and k not in ("pid", "at", "beat")} if d0 else {}
    return {
        "drones": n,
        "window_s": secs,
        "load_before": load0,
        "load_after": load1,
        "targets_sent": len(sent),
        "targets_crossed": len(delays),
        "latency_ms": {"p50": pct(delays, 0.5), "p99": pct(delays, 0.99)},
        "topics": topics,
        "veth_a_tx_bytes_per_s": (tx1 - tx0) / secs,
        "gateway_cpu_percent": {s: 100 * (c1[s] - c0[s]) / tck / secs for s in pids},
        "targets_per_s_per_drone": per_drone,
        "detector_counters_in_window": det,
        "detector_stage_p50_ms": stages,
    }


def main():
    if os.geteuid() != 0:
        sys.exit("gateway-figures: needs root (ip netns)")
    for b in ["skyweave", "skyweave-gateway", "skyweave-detector", "skyweave-ingest",
              "skyweave-tracker", "skyweave-localizer", "skyweave-global-tracker"]:
        if not (BIN / b).is_file():
            sys.exit(f"gateway-figures: {BIN / b} is missing (cargo build --profile {PROFILE} ...)")
    if not PEER.is_file():
        sys.exit(f"gateway-figures: {PEER} is missing (cargo build -p skyweave-tests --bin global-listen)")
    OUT.mkdir(parents=True, exist_ok=True)
    certs = OUT / "certs"
    subprocess.run(["bash", REPO / "deploy" / "gateway-certs.sh", certs, f"a={A_ADDR}",
                    f"b={B_ADDR}"], check=True, capture_output=True)
    netns_up()
    results = []
    try:
        for n in DRONES:
            results.append(run(n, certs))
            print(json.dumps(results[-1]), flush=True)
    finally:
        netns_down()
    (OUT / "summary.json").write_text(json.dumps({"profile": PROFILE, "runs": results}, indent=1))
    print(f"\n{PROFILE} binaries, {WINDOW:.0f} s windows at 30 Hz")
    print("drones  lat p50/p99 ms  targets B/s (B/msg)  health B/s  veth B/s  gw CPU A/B %  targets/s/drone")
    for r in results:
        t, h = r["topics"]["targets"], r["topics"]["health"]
        print(f"{r['drones']:>6}  {r['latency_ms']['p50']:6.2f}/{r['latency_ms']['p99']:<6.2f}  "
              f"{t['bytes_per_s']:9.0f} ({t['bytes_per_msg'] or 0:5.0f})  {h['bytes_per_s']:9.0f}  "
              f"{r['veth_a_tx_bytes_per_s']:8.0f}  {r['gateway_cpu_percent'].get('a', 0):5.1f}/"
              f"{r['gateway_cpu_percent'].get('b', 0):<5.1f}  {r['targets_per_s_per_drone']:6.1f}")
        print(f"        load: {r['load_before']} -> {r['load_after']}")
        print(f"        detector p50 ms: {r['detector_stage_p50_ms']}")


if __name__ == "__main__":
    main()
