#!/usr/bin/env python3
"""Builds an untrained one-class YOLOv8n from ultralytics' own yaml and exports it with
ultralytics' own ONNX export, as a user's model would be: the model of the export test
(tests/tests/ultralytics_export.rs). Prints `onnx PATH` last.

    target/venv-ultralytics/bin/python tools/peer-ultralytics/export_untrained.py --out DIR

Runs offline: YOLO_OFFLINE=1, and the ultralytics settings file under --out.
"""
import argparse
import os
import sys
from pathlib import Path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default="yolov8n")
    ap.add_argument("--imgsz", type=int, default=832)
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_CONFIG_DIR", str((out / "ultralytics-config").resolve()))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from train import model_yaml  # noqa: E402

    import torch
    from ultralytics import YOLO

    torch.manual_seed(0)
    model = YOLO(str(model_yaml(a.model, out)))
    onnx = model.export(format="onnx", imgsz=a.imgsz)
    print(f"onnx {Path(onnx).resolve()}", flush=True)


if __name__ == "__main__":
    main()
