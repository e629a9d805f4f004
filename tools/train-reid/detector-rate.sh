#!/usr/bin/env bash
# The detector's rate with and without [embedder] on the default deployment (4 drones at
# 30 Hz, simulated): release ingest + detector in a private namespace for $SECS s each;
# the detector's health counters (via the debug det-listen) at the first and the last
# heartbeat of the window (the embedder on its own thread: steps embedded and left out whole
# among them). Needs `cargo build --release -p detector -p ingest --bins` and
# `cargo build -p skyweave-tests --bin det-listen`.
set -u
cd "$(dirname "$0")/../.."
SECS=${SECS:-20}
on=target/reid/default-embedder-on.toml
sed 's/^enabled = false                    # the embeddings topic/enabled = true                     # the embeddings topic/' configs/default.toml > $on
grep -q "^enabled = true" $on || { echo "sed failed"; exit 1; }
for people in 6 30; do
for cfg in configs/default.toml $on; do
  c=target/reid/run-$people.toml
  sed "s/^actors = 6$/actors = $people/" $cfg > $c
  export SKYWEAVE_NAMESPACE=r16b$$x$people$(basename $cfg .toml | tr -dc a-z)
  target/release/skyweave-ingest --config $c > /dev/null 2>&1 & i=$!
  target/release/skyweave-detector --config $c > /dev/null 2>&1 & d=$!
  sleep 3
  timeout $((SECS)) target/debug/det-listen --config $c > target/reid/listen.txt 2>/dev/null
  kill $i $d; wait $i $d 2>/dev/null
  echo "people=$people cfg=$cfg"
  for w in head tail; do grep "^health" target/reid/listen.txt | $w -1 | tr ' ' '\n' | grep -E "^(frames_in|batches_full|batches_partial|frames_stale|infer_us|embed_us|embed_crops|embeddings_out|crops_left_out|detections_out|embed_steps|embed_steps_left_out|embed_latency_us)=" | tr '\n' ' '; echo; done
done
done
