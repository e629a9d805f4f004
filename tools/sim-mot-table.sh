#!/usr/bin/env bash
# MOTA / MOTP / IDF1 / ID switches of each tracker preset on simulated four-drone sequences,
# scored against sim truth (issue 4), exported by `skyweave-eval mot-export`. Detections are
# the truth boxes corrupted like a detector's output (--detections noise --noise ...), or
# with DETS=detector the boxes of each config's [detector] (the bundled model) on the
# rendered frames (--detections detector; slower: every frame is rendered and detected).
#
#   tools/sim-mot-table.sh                 # 900 steps (30 s at 30 Hz), default noise
#   STEPS=300 NOISE=heavy tools/sim-mot-table.sh
#   DETS=detector tools/sim-mot-table.sh   # the bundled detector's boxes
#   SCENARIOS="configs/default.toml" PRESETS="sort byte" tools/sim-mot-table.sh
#   PRESETS="sort paper byte deepsort deepsort-reid" tools/sim-mot-table.sh
#
# Appearance for Deep SORT (`--preset deepsort` both):
# - deepsort-reid: the bundled re-id model ([embedder] model) on the rendered crops of every
#   det.txt box (`skyweave-eval mot-embed`: the simulation replayed, each frame rendered, the
#   step's crops in one batch as the detector's embedder cuts them);
# - deepsort: synthetic identity embeddings of tools/reference/make_deepsort_embeddings.py
#   (the best-IoU truth box's identity vector plus seeded noise, one in ten "hard", false
#   positives random; target/venv-deepsort from tools/reference/setup-deepsort-venv.sh): an
#   upper bound of what appearance can give.
#
# Writes target/sim-mot/<noise>/<scenario>/{drone*/gt,det, tracks-<preset>/, eval-<preset>.txt}
# and prints a markdown table; every row sums the four drones (py-motmetrics' OVERALL).
# MOTP is the mean IoU of matched pairs in percent (as MOTChallenge prints it).
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS=${STEPS:-900}
NOISE=${NOISE:-default}
DETS=${DETS:-noise}
case $DETS in noise | detector) ;; *) echo "DETS must be noise or detector, not '$DETS'" >&2; exit 2 ;; esac
SEED=${SEED:-}
SCENARIOS=${SCENARIOS:-"configs/default.toml configs/scenarios/tracking-cross.toml"}
PRESETS=${PRESETS:-"sort paper byte"}
OUT=target/sim-mot/$NOISE
[ "$DETS" = detector ] && OUT=target/sim-mot/detector

cargo build --release --quiet -p tracker --bin skyweave-tracker -p skyweave-eval --bin skyweave-eval
BIN=target/release

rows=()
for cfg in $SCENARIOS; do
    name=$(basename "$cfg" .toml)
    dir=$OUT/$name
    rm -rf "$dir"
    mkdir -p "$dir"
    if [ "$DETS" = detector ]; then
        RUST_LOG=warn "$BIN/skyweave-eval" mot-export --config "$cfg" --out "$dir" --steps "$STEPS" \
            --detections detector >&2
    else
        RUST_LOG=warn "$BIN/skyweave-eval" mot-export --config "$cfg" --out "$dir" --steps "$STEPS" \
            --detections noise --noise "$NOISE" ${SEED:+--seed "$SEED"} >&2
    fi
    for preset in $PRESETS; do
        trk=$dir/tracks-$preset
        mkdir -p "$trk"
        if [ "$preset" = deepsort-reid ]; then
            seed=()
            [ "$DETS" = noise ] && [ -n "$SEED" ] && seed=(--seed "$SEED")
            RUST_LOG=warn "$BIN/skyweave-eval" mot-embed --config "$cfg" --dir "$dir" --steps "$STEPS" \
                "${seed[@]}" >&2
        fi
        if [ "$preset" = deepsort ]; then
            tools/reference/setup-deepsort-venv.sh >&2
            mkdir -p "$dir/embeddings"
            seqs=$(cd "$dir" && ls -d drone*/ | tr -d /)
            # shellcheck disable=SC2086
            target/venv-deepsort/bin/python tools/reference/make_deepsort_embeddings.py \
                "$dir" "$dir/embeddings" $seqs >&2
        fi
        for seq in "$dir"/drone*/; do
            d=$(basename "$seq")
            emb=()
            [ "$preset" = deepsort ] && emb=(--embeddings "$dir/embeddings/$d.txt")
            [ "$preset" = deepsort-reid ] && emb=(--embeddings "$dir/embeddings-reid/$d.txt")
            RUST_LOG=warn "$BIN/skyweave-tracker" --mot "$seq/det/det.txt" \
                --out "$trk/$d.txt" --preset "${preset%-reid}" "${emb[@]}"
        done
        "$BIN/skyweave-eval" mot "$dir" "$trk" | tee "$dir/eval-$preset.txt" >&2
        # Columns: name IDF1 IDP IDR Rcll Prcn GT MT PT ML FP FN IDs FM MOTA MOTP MOTP% MOTAL
        row=$(awk -v p="$preset" -v s="$name" '$1 == "OVERALL" {
            printf "| %s | %s | %s | %s | %s | %s | %s | %s | %s |", p, s, $15, $17, $2, $13, $11, $12, $5
        }' "$dir/eval-$preset.txt")
        rows+=("$row")
    done
done

echo
if [ "$DETS" = detector ]; then what="the [detector] boxes"; else what="noise '$NOISE'"; fi
echo "Sim truth, $STEPS steps, $what, four drones summed:"
echo
echo "| preset | scenario | MOTA % | MOTP (IoU %) | IDF1 % | IDSW | FP | FN | Recall % |"
echo "|---|---|---:|---:|---:|---:|---:|---:|---:|"
printf '%s\n' "${rows[@]}"
