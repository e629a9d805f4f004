#!/usr/bin/env python3
"""Times ONNX detectors side by side in one process: each held-out mosaic (letterboxed as
skyweave-detector does) runs through every model in turn, the order alternating, after 3
warm-up runs each; prints the median and p90 of onnxruntime `run` per model (CPU, --threads
intra-op threads).

    target/venv-ultralytics/bin/python tools/peer-ultralytics/time_side_by_side.py \
        models/person-832.onnx target/peer-ultralytics/run40/train/weights/best.onnx
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "train-detector"))
from common import full_input, load_letterboxed, mosaic_files  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("models", nargs="+")
    ap.add_argument("--data", default="target/train-data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    import onnxruntime as ort

    sessions = []
    for m in a.models:
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = a.threads, 1
        s = ort.InferenceSession(m, so, providers=["CPUExecutionProvider"])
        sessions.append((m, s, s.get_inputs()[0].name))
    files = mosaic_files(a.data, a.split)
    if not files:
        sys.exit(f"error: no mosaics under {a.data}/{a.split}")
    xs = [full_input(load_letterboxed(f[0])[0]).transpose(2, 0, 1)[None].astype(np.float32) / 255.0 for f in files]
    for _, s, n in sessions:
        for _ in range(3):
            s.run(None, {n: xs[0]})
    times = [[] for _ in sessions]
    for i, x in enumerate(xs):
        order = range(len(sessions)) if i % 2 == 0 else reversed(range(len(sessions)))
        for k in order:
            _, s, n = sessions[k]
            t = time.perf_counter()
            s.run(None, {n: x})
            times[k].append(time.perf_counter() - t)
    print(f"{len(xs)} mosaics, onnxruntime {ort.__version__} CPU, {a.threads} threads, {os.cpu_count()} cpus")
    for (m, _, _), t in zip(sessions, times):
        t = 1000 * np.array(t)
        print(f"{m}: median {np.median(t):.1f} ms, p90 {np.percentile(t, 90):.1f} ms")


if __name__ == "__main__":
    main()
