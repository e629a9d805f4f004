#!/usr/bin/env python3
"""Strips what an ONNX exporter records about the machine it ran on from a model.

    python tools/train-detector/strip_metadata.py models/person-832.onnx [--out OUT] [--verify 3]

torch.onnx's dynamo exporter annotates every node (`metadata_props`: the Python stack trace
with the training machine's absolute paths, the FX node, name scopes, class hierarchy, the
rewriter rules) and the graph, its inputs and outputs (the ExportedProgram signature). None
of it changes what the model computes. `strip_exporter_metadata` removes every `doc_string`
and every `metadata_props` entry below the model (graph, nodes and their subgraphs,
functions, inputs, outputs, value infos, initializers) and keeps the model's own
`metadata_props` (names, imgsz, stride, ..., which the detector service reads).
`machine_strings` then lists any text left in the model that looks like an absolute path
or a stack trace; export.py and this script refuse to write a model that has one.

Needs only `onnx` (and `onnxruntime` for --verify: the stripped model run against the
original on random inputs, which must agree exactly).
"""
import argparse
import os
import re
import sys

import onnx

# An absolute POSIX path of at least two components, a Windows drive path, or a Python
# traceback line.
_MACHINE = re.compile(r'(?<![\w.])/(?:[\w.+-]+/)+[\w.+-]*|\b[A-Za-z]:\\|File "')


def _clear(msg):
    """Drops `doc_string` and `metadata_props` of one message, where it has them; returns
    how many entries went."""
    fields = msg.DESCRIPTOR.fields_by_name
    n = 0
    if "doc_string" in fields and msg.doc_string:
        msg.doc_string = ""
        n += 1
    if "metadata_props" in fields:
        n += len(msg.metadata_props)
        del msg.metadata_props[:]
    return n


def _strip_graph(g):
    n = _clear(g)
    for v in list(g.input) + list(g.output) + list(g.value_info):
        n += _clear(v)
    for t in list(g.initializer) + list(g.sparse_initializer):
        n += _clear(t)
    for node in g.node:
        n += _strip_node(node)
    return n


def _strip_node(node):
    n = _clear(node)
    for a in node.attribute:
        n += _clear(a)
        if a.HasField("g"):
            n += _strip_graph(a.g)
        for sub in a.graphs:
            n += _strip_graph(sub)
    return n


def strip_exporter_metadata(model):
    """Removes, in place, every doc string and every metadata entry below the model itself;
    returns how many went. The model's `metadata_props` stay."""
    n = 0
    if model.doc_string:
        model.doc_string = ""
        n += 1
    n += _strip_graph(model.graph)
    for f in model.functions:
        n += _clear(f)
        for node in f.node:
            n += _strip_node(node)
    return n


def _is_repeated(field):
    # protobuf >= 6 has is_repeated; older releases only label.
    rep = getattr(field, "is_repeated", None)
    return rep if rep is not None else field.label == field.LABEL_REPEATED


def _strings(msg, where):
    """(field path, text) of every string field in `msg`, recursively; bytes fields (the
    weights' raw data) are not text and are skipped."""
    for field, value in msg.ListFields():
        items = value if _is_repeated(field) else [value]
        if field.type == field.TYPE_MESSAGE:
            for k, v in enumerate(items):
                yield from _strings(v, f"{where}.{field.name}[{k}]" if _is_repeated(field) else f"{where}.{field.name}")
        elif field.type == field.TYPE_STRING:
            for s in items:
                yield f"{where}.{field.name}", s


def machine_strings(model):
    """(field path, excerpt) of every text in the model that names an absolute path or
    holds a stack trace."""
    out = []
    for where, s in _strings(model, "model"):
        m = _MACHINE.search(s)
        if m:
            out.append((where, s[max(0, m.start() - 20):m.end() + 40]))
    return out


def check_clean(model, what):
    """Raises ValueError naming the first fields with machine paths left in `model`."""
    left = machine_strings(model)
    if left:
        shown = "; ".join(f"{w}: {s!r}" for w, s in left[:3])
        raise ValueError(f"{what}: {len(left)} text field(s) still name machine paths: {shown}")


def max_abs_diff(a_path, b_path, runs=3, seed=0):
    """Largest absolute difference of the two models' outputs over `runs` random inputs
    (uniform in [0, 1], the input's static shape), with onnxruntime on the CPU."""
    import numpy as np
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sa = ort.InferenceSession(a_path, so, providers=["CPUExecutionProvider"])
    sb = ort.InferenceSession(b_path, so, providers=["CPUExecutionProvider"])
    inp = sa.get_inputs()[0]
    shape = [d if isinstance(d, int) else 1 for d in inp.shape]
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(runs):
        x = rng.random(shape, dtype=np.float32)
        ra = sa.run(None, {inp.name: x})
        rb = sb.run(None, {inp.name: x})
        for oa, ob in zip(ra, rb):
            if oa.shape != ob.shape:
                raise ValueError(f"output shapes differ: {oa.shape} vs {ob.shape}")
            worst = max(worst, float(np.abs(oa.astype(np.float64) - ob.astype(np.float64)).max()))
    return worst


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", help="ONNX model to strip")
    ap.add_argument("--out", help="where to write the stripped model (default: in place)")
    ap.add_argument("--verify", type=int, default=3, metavar="N",
                    help="random inputs on which the stripped model must give exactly the original's "
                         "outputs (onnxruntime; 0: skip)")
    a = ap.parse_args()
    out = a.out or a.model
    m = onnx.load(a.model)
    removed = strip_exporter_metadata(m)
    check_clean(m, a.model)
    onnx.checker.check_model(m)
    tmp = f"{out}.tmp.{os.getpid()}"
    onnx.save(m, tmp)
    try:
        if a.verify > 0:
            diff = max_abs_diff(a.model, tmp, runs=a.verify)
            print(f"stripped vs original: max abs diff {diff} over {a.verify} random inputs")
            if diff != 0.0:
                sys.exit(f"{a.model}: the stripped model computes something else (max abs diff {diff})")
        before, after = os.path.getsize(a.model), os.path.getsize(tmp)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    print(f"wrote {out}: {removed} doc strings and metadata entries removed, {before} -> {after} bytes; "
          f"model metadata kept: {', '.join(p.key for p in m.metadata_props)}")


if __name__ == "__main__":
    main()
