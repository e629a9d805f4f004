#!/usr/bin/env python3
"""Runs the reference SORT (abewley/sort, sort.py) on MOTChallenge det.txt files and
writes its tracks exactly as sort.py's own main loop does, without its display code.

sort.py is not vendored here (GPL-3.0): fetch it and point --sort-py at it. It imports
matplotlib and scikit-image at module level for --display only; they are stubbed so only
numpy, scipy and filterpy are needed. Without the `lap` package sort.py's
linear_assignment uses scipy.optimize.linear_sum_assignment, which is what skyweave's
tracker reproduces; the script refuses to run when `lap` is importable.

    python tools/reference/run_sort.py --sort-py /path/to/sort.py \
        --out-dir tests/data/sort-reference tests/data/mot15/*/det/det.txt
"""
import argparse
import importlib.util
import os
import sys
import time
import types


def load_sort(path):
    for name in ("matplotlib", "matplotlib.pyplot", "matplotlib.patches", "skimage", "skimage.io"):
        mod = types.ModuleType(name)
        mod.use = lambda *a, **k: None
        sys.modules.setdefault(name, mod)
    sys.modules["skimage"].io = sys.modules["skimage.io"]
    sys.modules["matplotlib"].pyplot = sys.modules["matplotlib.pyplot"]
    sys.modules["matplotlib"].patches = sys.modules["matplotlib.patches"]
    spec = importlib.util.spec_from_file_location("sort_reference", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def seq_name(det_path):
    # .../<seq>/det/det.txt -> <seq>
    return os.path.basename(os.path.dirname(os.path.dirname(os.path.abspath(det_path))))


def run(sort_mod, det_path, out_path, max_age, min_hits, iou_threshold):
    import numpy as np

    tracker = sort_mod.Sort(max_age=max_age, min_hits=min_hits, iou_threshold=iou_threshold)
    seq_dets = np.loadtxt(det_path, delimiter=",")
    frames = 0
    spent = 0.0
    with open(out_path, "w") as out_file:
        for frame in range(int(seq_dets[:, 0].max())):
            frame += 1
            dets = seq_dets[seq_dets[:, 0] == frame, 2:7]
            dets[:, 2:4] += dets[:, 0:2]
            start = time.time()
            trackers = tracker.update(dets)
            spent += time.time() - start
            frames += 1
            for d in trackers:
                print("%d,%d,%.2f,%.2f,%.2f,%.2f,1,-1,-1,-1"
                      % (frame, d[4], d[0], d[1], d[2] - d[0], d[3] - d[1]), file=out_file)
    return frames, spent


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sort-py", required=True, help="path to the reference sort.py")
    p.add_argument("--out-dir", required=True)
    p.add_argument("--max-age", type=int, default=1)
    p.add_argument("--min-hits", type=int, default=3)
    p.add_argument("--iou-threshold", type=float, default=0.3)
    p.add_argument("det", nargs="+", help="<seq>/det/det.txt files")
    a = p.parse_args()
    if importlib.util.find_spec("lap") is not None:
        sys.exit("the `lap` package is installed: sort.py would use lapjv, not scipy; "
                 "run in an environment without it")
    sort_mod = load_sort(a.sort_py)
    os.makedirs(a.out_dir, exist_ok=True)
    for det in a.det:
        out = os.path.join(a.out_dir, seq_name(det) + ".txt")
        frames, spent = run(sort_mod, det, out, a.max_age, a.min_hits, a.iou_threshold)
        print("%s: %d frames -> %s (%.3f s in Sort.update)" % (seq_name(det), frames, out, spent))


if __name__ == "__main__":
    main()
