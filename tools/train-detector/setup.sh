#!/usr/bin/env bash
# Creates the training virtualenv .venv-train in the repository root (ignored by .gitignore's /.venv*)
# and installs the pinned requirements. The default PyPI torch wheel brings its CUDA
# libraries (~5.5 GB); training and inference here run on the CPU.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
venv="${VENV:-$root/.venv-train}"
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install --upgrade --quiet pip
"$venv/bin/pip" install -r "$here/requirements.txt"
"$venv/bin/python" -c "import torch, onnx, onnxscript, onnxruntime; print('torch', torch.__version__, 'onnx', onnx.__version__, 'onnxscript', onnxscript.__version__, 'ort', onnxruntime.__version__)"
