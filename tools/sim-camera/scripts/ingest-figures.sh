#!/bin/bash
# Ingest and sender CPU, four streams of configs/video-loopback.toml (release builds), and the
# frames' age at a probe. Run from the repository root.
cd /work/main
export SKYWEAVE_NAMESPACE=fig$$
C=configs/video-loopback.toml
target/release/skyweave-sim-camera --config $C > /tmp/fig-cam.out 2>/tmp/fig-cam.err &
CAM=$!
target/release/skyweave-ingest --config $C > /tmp/fig-ing.out 2>/tmp/fig-ing.err &
ING=$!
sleep 4
timeout 25 target/debug/skyweave probe --config $C --every 10s drone/0/frame drone/1/frame drone/2/frame drone/3/frame > /tmp/fig-probe.out 2>&1 &
PR=$!
sleep 2
cpu() { awk '{print $14+$15}' /proc/$1/stat; }
a0=$(cpu $CAM); i0=$(cpu $ING); t0=$(date +%s.%N)
sleep 20
a1=$(cpu $CAM); i1=$(cpu $ING); t1=$(date +%s.%N)
TCK=$(getconf CLK_TCK)
python3 -c "print('sender %.1f %% of a core, ingest %.1f %% of a core over %.1f s'%(100*($a1-$a0)/$TCK/($t1-$t0),100*($i1-$i0)/$TCK/($t1-$t0),$t1-$t0))"
wait $PR
kill -TERM $ING $CAM; wait $ING $CAM 2>/dev/null
cat /tmp/fig-probe.out | tail -6
tail -n 2 /tmp/fig-cam.out
