#!/usr/bin/env python3
"""Fabric CPU with and without `skyweave profile` (default deployment, release build), side by
side: four runs (without, with, without, with), each `skyweave up configs/default.toml` in a
namespace of its own; after WARM s, the CPU ticks of every process of the namespace (the
profiler's apart) over WIN s, from /proc. Run from the repository root:
    python3 tools/skyweave/scripts/profile-overhead.py [WARM] [WIN]
PROF_BIN picks the profiler's binary (default target/release/skyweave)."""
import os, subprocess, sys, time
B = 'target/release/skyweave'
WARM, WIN = int(sys.argv[1]) if len(sys.argv) > 1 else 12, int(sys.argv[2]) if len(sys.argv) > 2 else 20
TCK = os.sysconf('SC_CLK_TCK')
def procs(ns):
    out = {}
    for p in os.listdir('/proc'):
        if not p.isdigit(): continue
        try:
            env = open(f'/proc/{p}/environ','rb').read().split(b'\0')
            if f'SKYWEAVE_NAMESPACE={ns}'.encode() not in env: continue
            cmd = open(f'/proc/{p}/cmdline','rb').read().split(b'\0')
            st = open(f'/proc/{p}/stat').read()
            f = st[st.rfind(')')+2:].split()
            out[int(p)] = (b' '.join(cmd[:2]).decode(errors='replace'), int(f[11]) + int(f[12]))
        except OSError:
            pass
    return out
def run(ns, with_profile):
    env = dict(os.environ, SKYWEAVE_NAMESPACE=ns)
    up = subprocess.Popen([B, 'up', 'configs/default.toml', '--for', f'{WARM+WIN+10}s'], env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    prof = None
    if with_profile:
        prof = subprocess.Popen([os.environ.get('PROF_BIN', B), 'profile', '--config', 'configs/default.toml', '--for', f'{WARM+WIN}s',
                                 '--out', f'/tmp/profile-overhead-{ns}'], env=env, stdout=open(f'/tmp/profile-overhead-{ns}.txt','w'),
                                stderr=subprocess.DEVNULL)
    time.sleep(WARM)
    a = procs(ns); t0 = time.time()
    time.sleep(WIN)
    b = procs(ns); dt = time.time() - t0
    fabric = prof_cpu = 0.0
    for pid, (cmd, ticks) in b.items():
        if pid not in a: continue
        pct = 100.0 * (ticks - a[pid][1]) / TCK / dt
        if 'profile' in cmd: prof_cpu += pct
        elif pid != up.pid: fabric += pct
    if prof: prof.wait()
    up.wait()
    return fabric, prof_cpu
r = {}
for name, wp in [('without', False), ('with', True), ('without2', False), ('with2', True)]:
    r[name] = run(f'ovh{name}{os.getpid()}', wp)
    print(f'{name:9s}: fabric {r[name][0]:6.1f} % of a core, profiler {r[name][1]:5.2f} % ({WIN} s window after {WARM} s)', flush=True)
