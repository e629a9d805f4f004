#!/usr/bin/env python3
# Sender CPU and capture->packet latency of skyweave-sim-camera (release), 4 drones at 30 Hz.
import socket, struct, subprocess, sys, time, os, threading, statistics
ports=[5600,5602,5604,5606]  # RTP; the sender reports go to each + 1; dur=float(sys.argv[1]) if len(sys.argv)>1 else 20
socks=[]
for p in ports:
    s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM); s.bind(("127.0.0.1",p)); s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4<<20); s.settimeout(0.2); socks.append(s)
first={}; last={}; stop=False
def rd(i,s):
    while not stop:
        try: d=s.recv(65536)
        except socket.timeout: continue
        t=time.monotonic_ns(); ts=struct.unpack(">I",d[4:8])[0]; m=d[1]&0x80
        k=(i,ts); first.setdefault(k,t)
        if m: last[k]=t
th=[threading.Thread(target=rd,args=(i,s)) for i,s in enumerate(socks)]; [t.start() for t in th]
env=dict(os.environ, SKYWEAVE_NAMESPACE="figs%d"%os.getpid())
p=subprocess.Popen(["target/release/skyweave-sim-camera","--config","configs/default.toml"],stdout=subprocess.PIPE,env=env,text=True)
assert p.stdout.readline().strip()=="sim-camera ready"
time.sleep(3)  # settle
def cpu(pid):
    f=open("/proc/%d/stat"%pid).read().split(")")[1].split(); return (int(f[11])+int(f[12]))/os.sysconf("SC_CLK_TCK")
c0=cpu(p.pid); t0=time.monotonic(); n0=len(last)
time.sleep(dur)
c1=cpu(p.pid); t1=time.monotonic(); n1=len(last)
p.terminate(); out=p.communicate(timeout=10)[0]; stop=True; [t.join() for t in th]
def cap(ts,arr):
    ticks=arr*90000//10**9; base=ticks-ticks%(1<<32); tk=base+ts
    if tk>ticks: tk-=1<<32
    return -(-tk*10**9//90000)
lf=sorted((first[k]-cap(k[1],first[k]))/1e6 for k in first)
ll=sorted((last[k]-cap(k[1],last[k]))/1e6 for k in last)
q=lambda v,x: v[min(len(v)-1,int(x*len(v)))]
print("sender CPU: %.1f %% of a core over %.1f s; frames completed %d (%.1f Hz per drone)"%(100*(c1-c0)/(t1-t0),t1-t0,n1-n0,(n1-n0)/(t1-t0)/4))
print("capture -> first packet ms: p50 %.2f p90 %.2f p99 %.2f max %.2f (n %d)"%(q(lf,.5),q(lf,.9),q(lf,.99),lf[-1],len(lf)))
print("capture -> last packet (frame complete) ms: p50 %.2f p90 %.2f p99 %.2f max %.2f"%(q(ll,.5),q(ll,.9),q(ll,.99),ll[-1]))
print(out.strip().splitlines()[-1] if out.strip() else "")
