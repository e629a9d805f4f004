#!/usr/bin/env bash
# The wider model's training on one CUDA GPU (issue 17, "when a GPU is lent"), offline: the
# GPU machine reaches no network, so nothing here downloads. It needs python3 with torch,
# numpy, pillow, onnx, onnxscript and onnxruntime (the device image has them) and a
# skyweave-ingest that runs there, made here first by `prep`.
#
#   tools/train-detector/gpu-run.sh prep          # here: a stripped release skyweave-ingest
#                                                 # into target/gpu-carry/ (about 7 MB)
#   # on the GPU machine, carry target/gpu-carry; each phase fits one 10-minute command:
#   tools/train-detector/gpu-run.sh data          # render the 1218-scene subset + the test
#                                                 # scenes (--jobs nproc), build the cache
#   tools/train-detector/gpu-run.sh train         # train MINUTES (default 8) on CUDA, fit the
#                                                 # size calibration, export, evaluate, copy
#                                                 # the results to $OUT
#
# What it trains: the bundled model widened (Net2WiderNet, --widths 8,16,64,128 --c-p2 32,
# the model card's stage 4) and fine-tuned on stage 3's data subset, with the training's
# wall time bounded by --minutes: the training itself ends within MINUTES whatever the GPU;
# rendering, the cache, export and evaluation come on top (the phases print their times).
# Check on CPU for a few steps: DEVICE=cpu MINUTES=0.5 SCENES=tiny DATA=target/gpu-check-data \
#     RUN=target/gpu-check tools/train-detector/gpu-run.sh data train
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
PY="${PYTHON:-python3}"
DATA="${DATA:-target/train-data}"
RUN="${RUN:-target/gpu-run}"
OUT="${OUT:-$RUN/out}"
INGEST="${INGEST:-target/gpu-carry/skyweave-ingest}"
MINUTES="${MINUTES:-8}"
BATCH="${BATCH:-64}"
LR="${LR:-1.5e-3}"
DEVICE="${DEVICE:-auto}"
JOBS="${JOBS:-$(nproc)}"
VAL=994-999,1594-1599,1994-1999
# stage 4's subset (models/README.md); SCENES=tiny renders a few scenes, for a check on CPU
SUBSET=0-599,994-999,1000-1399,1594-1599,1600-1799,1994-1999
TEST_SCENES=60
if [ "${SCENES:-}" = tiny ]; then
    SUBSET=0-3,994,1000-1001,1594,1600,1994
    TEST_SCENES=2
fi
export PYTHONUNBUFFERED=1

phase_prep() {
    cargo build --release -p ingest
    mkdir -p target/gpu-carry
    cp target/release/skyweave-ingest target/gpu-carry/skyweave-ingest
    strip target/gpu-carry/skyweave-ingest
    ls -la target/gpu-carry/skyweave-ingest
}

phase_data() {
    [ -x "$INGEST" ] || { echo "error: $INGEST is missing: run \`$0 prep\` here and carry target/gpu-carry" >&2; exit 2; }
    local t=$SECONDS
    "$PY" tools/train-detector/make_data.py --out "$DATA" --ingest "$INGEST" --train-scenes 1000 \
        --randomized-scenes 600 --wooded-scenes 400 --test-scenes "$TEST_SCENES" --jobs "$JOBS" \
        --train-subset "$SUBSET"
    echo "data: rendered in $((SECONDS - t)) s"
    t=$SECONDS
    "$PY" -c "import sys; sys.path.insert(0, 'tools/train-detector')
from common import build_cache
build_cache('$DATA', 'train', '$RUN/cache/train')"
    echo "data: cache built in $((SECONDS - t)) s"
}

phase_train() {
    mkdir -p "$OUT" "$DATA/val"
    local t=$SECONDS
    "$PY" tools/train-detector/train.py --data "$DATA" --out "$RUN" --device "$DEVICE" \
        --init-onnx models/person-832.onnx --widths 8,16,64,128 --c-p2 32 --lr "$LR" \
        --batch "$BATCH" --val-scene-ids "$VAL" --minutes "$MINUTES" 2>&1 | tee "$OUT/train.log"
    echo "train: $((SECONDS - t)) s" | tee -a "$OUT/train.log"
    t=$SECONDS
    # the validation scenes as a split of their own, for the size calibration
    for n in $("$PY" -c "import sys; sys.path.insert(0, 'tools/train-detector')
from make_data import parse_scene_ranges
print(' '.join(f'{i:04d}' for i in sorted(parse_scene_ranges('$VAL'))))"); do
        [ -d "$DATA/train/scene$n" ] && ln -sfn "../train/scene$n" "$DATA/val/scene$n"
    done
    E=("$PY" tools/train-detector/evaluate.py --data "$DATA" --threads "$(nproc)")
    "$PY" tools/train-detector/export.py --ckpt "$RUN/best.pt" --out "$RUN/person-832-wide-raw.onnx"
    "${E[@]}" --model "$RUN/person-832-wide-raw.onnx" --split val --yolo-out "$RUN/eval-yolo-val-raw" >/dev/null
    "$PY" tools/train-detector/calibrate.py --yolo "$RUN/eval-yolo-val-raw" --out "$RUN/size-calibration.json"
    "$PY" tools/train-detector/export.py --ckpt "$RUN/best.pt" --size-calibration "$RUN/size-calibration.json" \
        --out "$OUT/person-832-wide.onnx"
    "${E[@]}" --model "$OUT/person-832-wide.onnx" --split test --json "$OUT/eval-test-wide.json" >/dev/null
    "${E[@]}" --model models/person-832.onnx --split test --json "$OUT/eval-test-bundled.json" >/dev/null
    cp "$RUN/history.jsonl" "$RUN/size-calibration.json" "$OUT/"
    echo "export and evaluation: $((SECONDS - t)) s" | tee -a "$OUT/train.log"
    "$PY" - "$OUT" <<'EOF'
import json, sys
for name in ("bundled", "wide"):
    r = json.load(open(f"{sys.argv[1]}/eval-test-{name}.json"))
    bands = " / ".join(f"{100 * b['ap']:.2f}" for b in r["ap_by_label_height"])
    print(f"{name}: held-out AP@0.5 {100 * r['ap']:.2f} % (by height {bands} %), "
          f"{r['infer_ms_median']:.1f} ms median ({r['provider']}, {r['threads']} threads)")
EOF
}

[ $# -gt 0 ] || { sed -n '2,20p' "$0"; exit 2; }
for p in "$@"; do
    case "$p" in
        prep | data | train) "phase_$p" ;;
        *) echo "error: unknown phase $p (prep, data, train)" >&2; exit 2 ;;
    esac
done
