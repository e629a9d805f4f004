#!/bin/bash
# The gateway's figures (latency per crossing, bandwidth per topic at 4/8/16 drones, gateway
# CPU, what one detector serves) on two hosts made as network namespaces; see
# tools/gateway-figures.py. Outputs under target/gateway-figures. As root, from anywhere:
#   cargo build --release -p gateway -p detector -p tracker -p localizer -p global-tracker \
#       -p ingest -p skyweave --bins && cargo build -p skyweave-tests --bin global-listen
#   nice -n 10 tools/gateway-figures.sh            # DRONES="4 16" WINDOW=20 PROFILE=release
cd "$(git -C "$(dirname "$0")" rev-parse --show-toplevel)" || exit 1
exec python3 tools/gateway-figures.py "$@"
