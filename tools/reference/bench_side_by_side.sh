#!/usr/bin/env bash
# Tracker throughput, ours against the reference sort.py, in one run on the same files.
#   tools/reference/bench_side_by_side.sh /path/to/sort.py [MOT15_DIR]   (default
#   tests/data/mot15: the public detections of the eleven MOT15 training sequences)
# Needs the reference environment of tools/reference/README.md (.venv-ref).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
sort_py=${1:?usage: $0 /path/to/sort.py [mot15-dir]}
data=${2:-tests/data/mot15}
echo "== skyweave tracker (cargo bench -p tracker --bench throughput)"
SKYWEAVE_MOT15="$data" cargo bench -p tracker --bench throughput 2>&1 | grep -v "^ *\(Compiling\|Finished\|Running\|Blocking\)"
echo "== reference sort.py"
.venv-ref/bin/python tools/reference/bench_reference.py --sort-py "$sort_py" "$data"
