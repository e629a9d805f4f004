#!/usr/bin/env python3
"""Re-identification figures of ONNX embedders on the held-out identities (common.py has
the protocol): rank-1 and mAP, same-camera and cross-camera, as JSON. The crops (64x32 from
the frames, make_crops.py) are resized to each model's input as the ONNX input says.

    python3 tools/train-reid/evaluate.py --crops target/reid/crops models/reid-small-64x32.onnx ...
"""
import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import common  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--crops", required=True)
    ap.add_argument("--subset", choices=["all", "fifth", "tenth"], default="all",
                    help="fifth / tenth: the held-out scenes whose index is a multiple of 5 / 10")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("models", nargs="+")
    a = ap.parse_args()
    te = common.load(os.path.join(a.crops, "test.npz"))
    if a.subset != "all":
        keep = te["scenes"] % (5 if a.subset == "fifth" else 10) == 0
        te = {k: v[keep] for k, v in te.items()}
    for m in a.models:
        t0 = time.monotonic()
        emb = common.onnx_embed(m, te["crops"], threads=a.threads)
        r = common.evaluate(emb, te)
        print(json.dumps({"model": m, "subset": a.subset, "crops": len(te["ids"]),
                          "identities": int(len(np.unique(te["ids"]))),
                          "seconds": round(time.monotonic() - t0, 1), **r}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
