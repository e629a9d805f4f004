#!/usr/bin/env bash
# MOTA/IDF1/IDSW of each tracker preset on MOT15 sequences with ground truth.
#   tools/reference/preset_table.sh [MOT15_ROOT]   (default tests/data/mot15: <seq>/det.txt
#   and <seq>/gt.txt; MOTChallenge's own layout <seq>/det/det.txt, <seq>/gt/gt.txt too)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
root=${1:-tests/data/mot15}
# <seq>/det/det.txt (MOTChallenge) or <seq>/det.txt (tests/data)
file() { if [ -f "$root/$1/$2/$2.txt" ]; then echo "$root/$1/$2/$2.txt"; else echo "$root/$1/$2.txt"; fi; }
seqs=${SEQS:-"TUD-Campus TUD-Stadtmitte"}
cargo build --release -q -p tracker -p skyweave-eval
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for s in $seqs; do
    mkdir -p "$work/gt/$s/gt"
    cp "$(file "$s" gt)" "$work/gt/$s/gt/gt.txt"
done
for p in ${PRESETS:-sort paper byte deepsort}; do
    mkdir -p "$work/$p"
    for s in $seqs; do
        # deepsort: the parity fixtures' synthetic embeddings (tests/data/deepsort-embeddings)
        emb=()
        [ "$p" = deepsort ] && emb=(--embeddings "tests/data/deepsort-embeddings/$s.txt")
        target/release/skyweave-tracker --mot "$(file "$s" det)" --out "$work/$p/$s.txt" --preset "$p" "${emb[@]}" 2>/dev/null
    done
    echo "== preset $p"
    target/release/skyweave-eval mot "$work/gt" "$work/$p"
done
