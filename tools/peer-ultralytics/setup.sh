#!/usr/bin/env bash
# Creates the ultralytics peer's virtualenv (default target/venv-ultralytics, VENV=... for
# another) and installs tools/peer-ultralytics' pinned requirements: requirements.txt with
# --no-deps (ultralytics, torch, torchvision and their pure-Python dependencies, all pinned),
# then requirements-torch-libs.txt (the CUDA libraries the PyPI torch wheel links against;
# it does not import without them, GPU or not). Quiet and quick when the venv was made from
# the same requirements (stamp file requirements.installed.txt, written last, so an
# interrupted setup is redone). `cargo xtask setup` runs it.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
venv="${VENV:-$root/target/venv-ultralytics}"
stamp="$venv/requirements.installed.txt"
want="$(cat "$here/requirements.txt" "$here/requirements-torch-libs.txt")"
if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    exit 0
fi
echo "peer-ultralytics setup: installing tools/peer-ultralytics/requirements*.txt into $venv" >&2
rm -rf "$venv"
python3 -m venv "$venv"
pip=("$venv/bin/python" -m pip install --quiet --disable-pip-version-check)
"${pip[@]}" --no-deps -r "$here/requirements.txt"
"${pip[@]}" -r "$here/requirements-torch-libs.txt"
# Offline: no update check, no settings file in the user's home.
YOLO_OFFLINE=1 YOLO_CONFIG_DIR="$venv/ultralytics-config" "$venv/bin/python" -c \
    "import torch, torchvision, ultralytics, onnx, onnxslim, onnxruntime, cv2"
printf '%s' "$want" > "$stamp"
