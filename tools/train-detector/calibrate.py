#!/usr/bin/env python3
"""Fits the exported model's box-size calibration on the validation scenes.

    E=".venv-train/bin/python tools/train-detector/evaluate.py --data target/train-data"
    $E --model target/person-832-raw.onnx --split val --yolo-out target/eval-yolo-val-raw
    .venv-train/bin/python tools/train-detector/calibrate.py --yolo target/eval-yolo-val-raw \
        --out target/size-calibration.json
    .venv-train/bin/python tools/train-detector/export.py --ckpt ... --size-calibration target/size-calibration.json

Why: the small model's box sizes regress to the mean. Binned by the true height, people under
6 px come out about 1.3 px too tall and people 13 px and taller about 1.3 px too short, and
at these sizes one pixel decides IoU >= 0.5. The fit is the least-squares line of the true
size on the predicted size in log space, per axis (log w_true = a log w_pred + b), over the
validation predictions (score >= --conf) that match a label at IoU >= --match-iou, each label
once, best score first. The validation scenes are held out of training, and the plaza test
set is never read here. export.py then applies w' = exp(b) w^a inside the model.
"""
import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import IMGSZ, fit_size_calibration, greedy_match, read_yolo_labels  # noqa: E402

# the 1280x720 mosaic letterboxed into the 832 input: both axes scale by 832 / 1280
MOSAIC_W, MOSAIC_H = 1280, 720
SCALE = IMGSZ / MOSAIC_W


def matched_sizes(yolo_dir, conf, match_iou):
    """[n, 4]: predicted w, h and true w, h (input pixels) of the matched pairs."""
    out = []
    pred_dir, label_dir = os.path.join(yolo_dir, "pred"), os.path.join(yolo_dir, "labels")
    # the padding offset changes neither sizes nor IoU: left at 0
    geom = (MOSAIC_W, MOSAIC_H, SCALE, 0.0, 0.0)
    for name in sorted(os.listdir(pred_dir)):
        pb, ps = read_yolo_labels(os.path.join(pred_dir, name), *geom, scores=True)
        lb = read_yolo_labels(os.path.join(label_dir, name), *geom)
        keep = ps >= conf
        pb, _, matched = greedy_match((pb[keep], ps[keep]), lb, match_iou)
        for i in np.where(matched >= 0)[0]:
            p, t = pb[i], lb[matched[i]]
            out.append([p[2] - p[0], p[3] - p[1], t[2] - t[0], t[3] - t[1]])
    return np.array(out, dtype=np.float64).reshape(-1, 4)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--yolo", required=True, help="evaluate.py --yolo-out DIR of the uncalibrated model on --split val")
    ap.add_argument("--out", required=True, help="JSON for export.py --size-calibration")
    ap.add_argument("--conf", type=float, default=0.3)
    ap.add_argument("--match-iou", type=float, default=0.3)
    a = ap.parse_args()
    pairs = matched_sizes(a.yolo, a.conf, a.match_iou)
    if len(pairs) < 100:
        raise SystemExit(f"{a.yolo}: only {len(pairs)} matched boxes, too few to fit a calibration")
    calib = fit_size_calibration(pairs[:, :2], pairs[:, 2:])
    calib["fitted_on"] = {"yolo": a.yolo, "pairs": int(len(pairs)), "conf": a.conf, "match_iou": a.match_iou}
    with open(a.out, "w") as f:
        json.dump(calib, f, indent=2)
    print(f"{len(pairs)} matched boxes: w' = exp({calib['w'][1]:.4f}) w^{calib['w'][0]:.4f}, "
          f"h' = exp({calib['h'][1]:.4f}) h^{calib['h'][0]:.4f} -> {a.out}")


if __name__ == "__main__":
    main()
