#!/usr/bin/env python3
"""Quantizes the ONNX detector or the re-id model to int8 (QDQ, static, calibrated on
rendered frames) with ONNX Runtime's own tools, and times it beside the float model.

    .venv-train/bin/python tools/train-detector/quantize.py --model models/person-832.onnx \
        --data target/train-steep --out target/person-832-int8.onnx
    .venv-train/bin/python tools/train-detector/quantize.py --model models/reid-small-64x32.onnx \
        --data target/train-steep --out target/reid-small-64x32-int8.onnx

The re-id model (its input `crops`) is calibrated on person crops cut from the same images as
the embedder cuts them (each labelled box at least 10 px high, stretched bilinearly to 32x64),
--crops a batch; everything after its last convolution (pooling, the linear layer, the
normalisation) stays float, and it is timed on one batch of --crops crops.

Calibration: --images of the detector's images of DIR/train (every k-th, spread over the
scenes), letterboxed as the Rust service does. The convolutions (their weights per output
channel) and the activations between them are quantized; the box decoding after the head's
last convolution (and that convolution's output, whose box offsets and logits decide IoU at
these sizes) stays float. The model's metadata (size calibration included) is kept.
Timing: --runs runs of each model, interleaved, on one 832 input, onnxruntime with --threads
intra-op threads and spinning off (the service's default); median and p90 per model and
their ratio (--no-quantize times two existing models with --out as the second).
"""
import argparse
import os
import sys
import time

import numpy as np
import onnx

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import full_input, load_letterboxed, mosaic_files  # noqa: E402


def session(path, threads):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def inputs(files):
    for img, _ in files:
        content, _ = load_letterboxed(img)
        yield full_input(content).transpose(2, 0, 1)[None].astype(np.float32) / 255.0


def crops(files, per_batch):
    """Batches [per_batch, 3, 64, 32] of person crops from the images' labels, the embedder's
    way (the box from the frame, stretched bilinearly to 32x64, RGB in [0, 1])."""
    from PIL import Image

    batch = []
    for img, lb in files:
        im = Image.open(img).convert("RGB")
        W, H = im.size
        for line in open(lb) if os.path.exists(lb) else []:
            _, cx, cy, w, h = (float(v) for v in line.split()[:5])
            if h * H < 10:
                continue
            box = (max(0.0, (cx - w / 2) * W), max(0.0, (cy - h / 2) * H),
                   min(W, (cx + w / 2) * W), min(H, (cy + h / 2) * H))
            c = im.resize((32, 64), Image.BILINEAR, box=box)
            batch.append(np.asarray(c, dtype=np.float32).transpose(2, 0, 1) / 255.0)
            if len(batch) == per_batch:
                yield np.stack(batch)
                batch = []


def float_tail(model, reid):
    """Names of the nodes kept float: the detector's last convolution (the head's 1x1 to 5
    channels, whose box offsets and logits decide IoU at these sizes) and the decoding after
    it; the re-id model's nodes after its last convolution."""
    nodes = list(model.graph.node)
    last = max(i for i, n in enumerate(nodes) if n.op_type == "Conv")
    return [n.name for n in nodes[last + (1 if reid else 0):]]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="models/person-832.onnx")
    ap.add_argument("--out", default="target/person-832-int8.onnx")
    ap.add_argument("--data", default="target/train-steep")
    ap.add_argument("--images", type=int, default=64, help="calibration images")
    ap.add_argument("--crops", type=int, default=16, help="re-id model: crops a calibration batch and a timed run")
    ap.add_argument("--method", default="minmax", choices=["minmax", "entropy", "percentile"])
    ap.add_argument("--ops", default=None,
                    help="op types to quantize, comma-separated (default: every one ONNX Runtime can)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=60)
    ap.add_argument("--no-quantize", action="store_true", help="only time --model against --out")
    a = ap.parse_args()

    if not a.no_quantize:
        from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType,
                                              quantize_static)
        from onnxruntime.quantization.shape_inference import quant_pre_process

        files = mosaic_files(a.data, "train")
        if not files:
            sys.exit(f"error: --data {a.data}: no images under train/scene*/")
        step = max(1, len(files) // a.images)
        calib = files[::step][:a.images]
        name = onnx.load(a.model).graph.input[0].name
        reid = name == "crops"

        class Reader(CalibrationDataReader):
            def __init__(self):
                src = crops(calib, a.crops) if reid else inputs(calib)
                self.it = ({name: x} for x in src)

            def get_next(self):
                return next(self.it, None)

        pre = a.out + ".pre.onnx"
        quant_pre_process(a.model, pre, skip_symbolic_shape=not reid)
        model = onnx.load(pre)
        method = {"minmax": CalibrationMethod.MinMax, "entropy": CalibrationMethod.Entropy,
                  "percentile": CalibrationMethod.Percentile}[a.method]
        quantize_static(pre, a.out, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibrate_method=method, nodes_to_exclude=float_tail(model, reid),
                        op_types_to_quantize=a.ops.split(",") if a.ops else None)
        os.remove(pre)
        q = onnx.load(a.out)
        src = onnx.load(a.model)
        del q.metadata_props[:]
        q.metadata_props.extend(src.metadata_props)
        onnx.save(q, a.out)
        print(f"{a.out}: {len(calib)} calibration images{' (their crops)' if reid else ''} ({a.method}), "
              f"{sum(n.op_type == 'QuantizeLinear' for n in q.graph.node)} QuantizeLinear nodes", flush=True)

    sa, sb = session(a.model, a.threads), session(a.out, a.threads)
    name = sa.get_inputs()[0].name
    files = mosaic_files(a.data, "train")
    if name == "crops":
        x = next(crops(files[::max(1, len(files) // 50)], a.crops))
        oa, ob = sa.run(None, {name: x})[0], sb.run(None, {name: x})[0]
        cos = (oa * ob).sum(1) / np.linalg.norm(oa, axis=1) / np.linalg.norm(ob, axis=1)
        print(f"embeddings of {len(x)} crops: cosine float / int8 min {cos.min():.4f}, mean {cos.mean():.4f}")
    else:
        x = next(inputs(files[:1]))
        oa, ob = sa.run(None, {name: x})[0], sb.run(None, {name: x})[0]
        print(f"score max |diff| {np.abs(oa[0, 4] - ob[0, 4]).max():.4f}; boxes scored >= 0.4: "
              f"{int((oa[0, 4] >= 0.4).sum())} float, {int((ob[0, 4] >= 0.4).sum())} int8")
    x = {name: x}
    ta, tb = [], []
    for _ in range(5):
        sa.run(None, x); sb.run(None, x)
    for _ in range(a.runs):
        t = time.perf_counter(); sa.run(None, x); ta.append(time.perf_counter() - t)
        t = time.perf_counter(); sb.run(None, x); tb.append(time.perf_counter() - t)
    ma, mb = np.median(ta) * 1e3, np.median(tb) * 1e3
    print(f"{a.model}: median {ma:.2f} ms, p90 {np.percentile(ta, 90) * 1e3:.2f} ms")
    print(f"{a.out}: median {mb:.2f} ms, p90 {np.percentile(tb, 90) * 1e3:.2f} ms")
    print(f"ratio (second / first) {mb / ma:.3f} ({a.threads} threads, {a.runs} runs each, interleaved)")


if __name__ == "__main__":
    main()
