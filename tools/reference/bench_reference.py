#!/usr/bin/env python3
"""Throughput of the reference SORT (abewley/sort, sort.py) over MOT15 det files, timed
like sort.py times itself (only Sort.update; loading excluded), for comparison with
`cargo bench -p tracker --bench throughput` on the same files.

    python tools/reference/bench_reference.py --sort-py /path/to/sort.py tests/data/mot15
"""
import argparse
import glob
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from run_sort import load_sort  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--sort-py", required=True)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("root", help="folder of <seq>/det/det.txt (or <seq>/det.txt)")
    a = p.parse_args()
    import numpy as np

    sort_mod = load_sort(a.sort_py)
    files = sorted(glob.glob(os.path.join(a.root, "*", "det", "det.txt"))) or sorted(
        glob.glob(os.path.join(a.root, "*", "det.txt")))
    if not files:
        sys.exit("no det.txt under %s" % a.root)
    seqs = []
    for f in files:
        d = np.loadtxt(f, delimiter=",")
        frames = []
        for frame in range(1, int(d[:, 0].max()) + 1):
            dets = d[d[:, 0] == frame, 2:7]
            dets[:, 2:4] += dets[:, 0:2]
            frames.append(dets)
        seqs.append(frames)
    n = sum(len(s) for s in seqs)
    best = float("inf")
    for _ in range(a.reps):
        spent = 0.0
        for frames in seqs:
            t = sort_mod.Sort(max_age=1, min_hits=3, iou_threshold=0.3)
            for dets in frames:
                start = time.time()
                t.update(dets)
                spent += time.time() - start
        best = min(best, spent)
    print("reference sort.py: %d sequences, %d frames: best of %d %.3f s = %.0f frames/s"
          % (len(seqs), n, a.reps, best, n / best))


if __name__ == "__main__":
    main()
