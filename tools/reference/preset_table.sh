#!/usr/bin/env bash
# MOTA/IDF1/IDSW of each tracker preset on MOT15 sequences with ground truth.
#   tools/reference/preset_table.sh [MOT15_ROOT]   (default ../shared/data/mot15 from the
#   repository root, beside the checkout;
#   layout <seq>/det/det.txt and <seq>/gt/gt.txt)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
root=${1:-../shared/data/mot15}
seqs=${SEQS:-"TUD-Campus TUD-Stadtmitte"}
cargo build --release -q -p tracker -p skyweave-eval
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for s in $seqs; do
    mkdir -p "$work/gt/$s/gt"
    cp "$root/$s/gt/gt.txt" "$work/gt/$s/gt/gt.txt"
done
for p in ${PRESETS:-sort paper byte deepsort}; do
    mkdir -p "$work/$p"
    for s in $seqs; do
        # deepsort: the parity fixtures' synthetic embeddings (tests/data/deepsort-embeddings)
        emb=()
        [ "$p" = deepsort ] && emb=(--embeddings "tests/data/deepsort-embeddings/$s.txt")
        target/release/skyweave-tracker --mot "$root/$s/det/det.txt" --out "$work/$p/$s.txt" --preset "$p" "${emb[@]}" 2>/dev/null
    done
    echo "== preset $p"
    target/release/skyweave-eval mot "$work/gt" "$work/$p"
done
