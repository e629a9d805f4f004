#!/usr/bin/env python3
"""Builds the tiny ONNX fixture models of the detector tests (services/detector/tests/fixtures).

Each model takes a 64x64 image (NCHW f32) and emits a fixed set of boxes in one of the output
layouts the detector decodes; the input only feeds a `0 * mean(x)` term, so the graph has the
right input and batch dimension but the output does not depend on the pixels.

Regenerate (from the repository root):

    python3 -m venv .venv-fixtures
    .venv-fixtures/bin/pip install -r tools/requirements-fixtures.txt
    .venv-fixtures/bin/python tools/make-detector-fixtures.py

Boxes, in model-input pixels (x1, y1, x2, y2), score, class. For a 2x2 mosaic of four equal
frames letterboxed into 64x64 the mosaic is 64x36 at y = 14..50 and each quadrant 32x18:
q0 (0,14)-(32,32), q1 (32,14)-(64,32), q2 (0,32)-(32,50), q3 (32,32)-(64,50).

  A  ( 8, 18, 12, 26) 0.90 class 0   in q0
  E  ( 8.5, 18.5, 12.5, 26.5) 0.60 class 0   duplicate of A: NMS removes it (raw layouts only)
  B  (40, 20, 48, 28) 0.80 class 1   in q1
  C  (50, 40, 54, 48) 0.70 class 0   in q3
  D  (20,  2, 24,  8) 0.95 class 0   centre in the padding: dropped
  F  ( 8, 36, 12, 44) 0.10 class 0   in q2, under the confidence threshold
  G  (28, 36, 40, 44) 0.50 class 1   crosses q2/q3, centre in q3: clipped to q3

The YOLOv5 fixture has one class (5 + 1 = 6 columns, like an end-to-end export): its class
scores are 1.0 except for B (objectness 0.8 x class 0.5 = 0.4); every box is class 0.
"""

import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

SIZE = 64
STRIDES = (8, 16, 32)
ANCHORS = sum((SIZE // s) ** 2 for s in STRIDES)  # 84 grid cells (anchor-free heads)
OUT = os.path.join(os.path.dirname(__file__), "..", "services", "detector", "tests", "fixtures")

BOXES = {
    "A": ((8, 18, 12, 26), 0.90, 0),
    "E": ((8.5, 18.5, 12.5, 26.5), 0.60, 0),
    "B": ((40, 20, 48, 28), 0.80, 1),
    "C": ((50, 40, 54, 48), 0.70, 0),
    "D": ((20, 2, 24, 8), 0.95, 0),
    "F": ((8, 36, 12, 44), 0.10, 0),
    "G": ((28, 36, 40, 44), 0.50, 1),
}
RAW = "AEBCDFG"
NMSED = "ABCDFG"


def cxcywh(b):
    x1, y1, x2, y2 = b
    return ((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1)


def model(name, const, batch, out_shape, metadata=None):
    """x -> const + 0 * mean(x) (broadcast over the batch when `batch` is set)."""
    n = "batch" if batch == "dynamic" else 1
    x = helper.make_tensor_value_info("images", TensorProto.FLOAT, [n, 3, SIZE, SIZE])
    y = helper.make_tensor_value_info("output0", TensorProto.FLOAT, out_shape)
    nodes = [
        helper.make_node("Constant", [], ["boxes"], value=numpy_helper.from_array(const.astype(np.float32), "boxes")),
        helper.make_node("Constant", [], ["zero"], value=numpy_helper.from_array(np.zeros((), np.float32), "zero")),
    ]
    if batch is None:
        # No batch axis in the output (YOLOv7 --end2end): a scalar term.
        nodes += [
            helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
            helper.make_node("Mul", ["m", "zero"], ["z"]),
        ]
    else:
        nodes += [
            helper.make_node("Constant", [], ["axes"], value=numpy_helper.from_array(np.array([1, 2, 3], np.int64), "axes")),
            helper.make_node("ReduceMean", ["images", "axes"], ["m4"], keepdims=1),
            helper.make_node("Constant", [], ["shape"], value=numpy_helper.from_array(np.array([-1, 1, 1], np.int64), "shape")),
            helper.make_node("Reshape", ["m4", "shape"], ["m"]),
            helper.make_node("Mul", ["m", "zero"], ["z"]),
        ]
    nodes.append(helper.make_node("Add", ["z", "boxes"], ["output0"]))
    graph = helper.make_graph(nodes, name, [x], [y])
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)], producer_name="skyweave-fixtures")
    m.ir_version = 9
    for k, v in (metadata or {}).items():
        e = m.metadata_props.add()
        e.key, e.value = k, v
    onnx.checker.check_model(m)
    onnx.save(m, os.path.join(OUT, name))
    print(f"wrote {name}: {tuple(const.shape)}")


def yolov8():
    nc = 2
    t = np.zeros((1, 4 + nc, ANCHORS), np.float32)
    for a, k in enumerate(RAW):
        b, s, c = BOXES[k]
        t[0, 0:4, a * 7] = cxcywh(b)  # spread over the anchors
        t[0, 4 + c, a * 7] = s
        t[0, 4 + (1 - c), a * 7] = s * 0.2  # the other class scores lower
    meta = {
        "description": "skyweave fixture (Ultralytics-style metadata)",
        "task": "detect",
        "stride": "32",
        "batch": "1",
        "imgsz": f"[{SIZE}, {SIZE}]",
        "names": "{0: 'person', 1: 'car'}",
    }
    model("yolov8.onnx", t, "dynamic", ["batch", 4 + nc, ANCHORS], meta)


def yolov5():
    a_count = 3 * ANCHORS  # three anchors per grid cell
    t = np.zeros((1, a_count, 6), np.float32)
    for a, k in enumerate(RAW):
        b, s, _ = BOXES[k]
        obj, cls = (0.8, 0.5) if k == "B" else (s, 1.0)
        t[0, a * 11 + 3] = (*cxcywh(b), obj, cls)
    model("yolov5.onnx", t, "fixed", [1, a_count, 6], {"stride": "32", "names": "{0: 'person'}"})


def end2end():
    t = np.zeros((1, 10, 6), np.float32)
    for i, k in enumerate(NMSED):
        b, s, c = BOXES[k]
        t[0, i] = (*b, s, c)
    model("end2end.onnx", t, "fixed", [1, 10, 6])


def yolov7_end2end():
    t = np.zeros((len(NMSED), 7), np.float32)
    for i, k in enumerate(NMSED):
        b, s, c = BOXES[k]
        t[i] = (0, *b, c, s)
    model("yolov7-end2end.onnx", t, None, [len(NMSED), 7])


def bad_layout():
    model("bad-layout.onnx", np.zeros((1, 2, 3, 4), np.float32), "fixed", [1, 2, 3, 4])


if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    yolov8()
    yolov5()
    end2end()
    yolov7_end2end()
    bad_layout()
