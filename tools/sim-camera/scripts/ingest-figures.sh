#!/bin/bash
# Ingest and sender CPU, four streams of configs/video-loopback.toml (release builds), the
# frames' age at a probe, and the sender's capture -> the frame's publication by ingest
# (`skyweave profile --frames`: capture .. ingest.send, where the capture time is the sender's
# own through its RTCP sender reports, d{N}_time_rtcp=1). Run from the repository root.
cd "$(git rev-parse --show-toplevel)" || exit 1
export SKYWEAVE_NAMESPACE=fig$$
C=configs/video-loopback.toml
O=target/ingest-figures
mkdir -p $O
target/release/skyweave-sim-camera --config $C > $O/cam.out 2>$O/cam.err &
CAM=$!
target/release/skyweave-ingest --config $C > $O/ing.out 2>$O/ing.err &
ING=$!
sleep 4
timeout 25 target/debug/skyweave probe --config $C --every 10s drone/0/frame drone/1/frame drone/2/frame drone/3/frame > $O/probe.out 2>&1 &
PR=$!
timeout 30 target/debug/skyweave profile --config $C --frames --for 22s --out $O/profile > $O/profile.out 2>&1 &
PF=$!
sleep 2
cpu() { awk '{print $14+$15}' /proc/$1/stat; }
a0=$(cpu $CAM); i0=$(cpu $ING); t0=$(date +%s.%N)
sleep 20
a1=$(cpu $CAM); i1=$(cpu $ING); t1=$(date +%s.%N)
TCK=$(getconf CLK_TCK)
python3 -c "print('sender %.1f %% of a core, ingest %.1f %% of a core over %.1f s'%(100*($a1-$a0)/$TCK/($t1-$t0),100*($i1-$i0)/$TCK/($t1-$t0),$t1-$t0))"
wait $PR $PF
target/debug/skyweave status --config $C 2>/dev/null | grep -E '^ +(d[0-9]_time_|capture_time_)'
kill -TERM $ING $CAM; wait $ING $CAM 2>/dev/null
tail -6 $O/probe.out
grep -i -A12 'stage\|capture' $O/profile.out | head -40
tail -n 2 $O/cam.out
