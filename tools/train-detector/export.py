#!/usr/bin/env python3
"""Exports a checkpoint to models/person-832.onnx (YOLOv8 layout) and checks it with onnxruntime.

    .venv-train/bin/python tools/train-detector/export.py --ckpt target/train-run/best.pt \
        --out models/person-832.onnx

Input `images` [1, 3, 832, 832] float RGB in [0, 1] (letterboxed mosaic, pad 114/255);
output `output0` [1, 5, (832 / stride)^2] (43264 at the default head stride 4): cx, cy, w, h in input pixels, person score after sigmoid.
Metadata (Ultralytics-style): names, imgsz, stride, task, description; with
--size-calibration (calibrate.py) the box sizes are corrected in the graph and the fit is
kept as `size_calibration`. The exporter's own annotations (per-node stack traces with this
machine's paths, FX nodes, the ExportedProgram signature, doc strings) are stripped
(strip_metadata.py), and a model with any absolute path left in its text is not written.
"""
import argparse
import json
import os
import sys

import numpy as np
import onnx
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import IMGSZ, Exported, ckpt_net  # noqa: E402
from strip_metadata import check_clean, strip_exporter_metadata  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", default="target/train-run/best.pt")
    ap.add_argument("--out", default="models/person-832.onnx")
    ap.add_argument("--size-calibration", default=None,
                    help="JSON from calibrate.py: box sizes corrected inside the model")
    a = ap.parse_args()
    torch.set_num_threads(2)
    ck = torch.load(a.ckpt, map_location="cpu", weights_only=False)
    net = ckpt_net(ck)
    net.load_state_dict(ck["ema"] if "ema" in ck else ck["model"])
    calib = None
    if a.size_calibration:
        with open(a.size_calibration) as f:
            calib = json.load(f)
    model = Exported(net, calib).eval()
    x = torch.rand(1, 3, IMGSZ, IMGSZ)
    prog = torch.onnx.export(model, (x,), input_names=["images"], output_names=["output0"], dynamo=True)
    prog.optimize()
    m = prog.model_proto
    stripped = strip_exporter_metadata(m)
    meta = {
        "names": "{0: 'person'}",
        "imgsz": f"[{IMGSZ}, {IMGSZ}]",
        "stride": str(net.stride),  # Ultralytics writes the max stride as a plain int
        "task": "detect",
        "batch": "1",
        "description": "skyweave bundled person detector (tools/train-detector), trained on simulator mosaics",
        "epoch": str(ck.get("epoch", "")),
    }
    if calib:
        meta["size_calibration"] = json.dumps({k: calib[k] for k in ("w", "h")})
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    check_clean(m, a.out)
    onnx.checker.check_model(m)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    onnx.save(m, a.out)
    size = os.path.getsize(a.out)
    print(f"wrote {a.out}: {size / 1e6:.2f} MB, opset {m.opset_import[0].version}, "
          f"{stripped} exporter doc strings and metadata entries stripped")
    assert size <= 10 * 1024 * 1024, "model over 10 MB"

    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    s = ort.InferenceSession(a.out, so, providers=["CPUExecutionProvider"])
    i, o = s.get_inputs()[0], s.get_outputs()[0]
    print(f"input {i.name} {i.shape}, output {o.name} {o.shape}, metadata {s.get_modelmeta().custom_metadata_map}")
    worst = 0.0
    for seed in range(3):
        g = torch.Generator().manual_seed(seed)
        x = torch.rand(1, 3, IMGSZ, IMGSZ, generator=g)
        with torch.no_grad():
            ref = model(x).numpy()
        got = s.run(None, {"images": x.numpy()})[0]
        assert got.shape == ref.shape == (1, 5, (IMGSZ // net.stride) ** 2), (got.shape, ref.shape)
        worst = max(worst, float(np.abs(got - ref).max()))
    print(f"onnxruntime vs torch: max abs diff {worst:.2e} over 3 random inputs")
    assert worst < 1e-3


if __name__ == "__main__":
    main()
