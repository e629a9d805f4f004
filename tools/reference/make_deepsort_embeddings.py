#!/usr/bin/env python3
"""Deterministic stand-in appearance embeddings for MOT15 public detections (the Deep SORT
parity fixtures, tests/data/deepsort-embeddings/).

There are no MOT15 images here, so no CNN can embed the crops. Each detection instead gets
the embedding of the identity of its best-IoU ground-truth box in the same frame:

- IoU >= 0.5 with a truth box of identity k: u_k + sigma * n, L2-normalised, where u_k is a
  unit vector drawn once per identity and n is standard normal noise;
- one detection in ten (chosen by the same seeded generator) is "hard": sigma_hard, so its
  cosine distance to its own identity is mostly above Deep SORT's 0.2 and the cascade misses
  it (the IoU round has to take it, as for an occluded person);
- no truth box at IoU >= 0.5 (a false positive): a fresh random unit vector.

Everything comes from one numpy Generator seeded per sequence (SEED + crc32 of its name), so
the file is the same on every run. Output, one line per detection, in det.txt's order:
`frame,index,e1,...,eD` where index is the detection's 0-based position among its frame's
lines of det.txt. Values are written with 5 decimals (both trackers read the same text).

Usage: make_deepsort_embeddings.py [--dim 32] MOT15_DIR OUT_DIR SEQ...
"""

import argparse
import zlib
from pathlib import Path

import numpy as np

SEED = 20170321  # Deep SORT's arXiv date
SIGMA = 0.075  # dim 32: cosine distance to the identity ~0.15 on average
SIGMA_HARD = 0.35
HARD_FRACTION = 0.1


def read_rows(path):
    rows = []
    for line in Path(path).read_text().splitlines():
        if not line.strip():
            continue
        f = [float(x) for x in line.split(",")]
        rows.append(f)
    return rows


def iou_ltwh(a, b):
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def unit(v):
    return v / np.linalg.norm(v)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dim", type=int, default=32)
    ap.add_argument("mot15")
    ap.add_argument("out")
    ap.add_argument("seqs", nargs="+")
    a = ap.parse_args()
    def mot_file(seq, kind):
        # MOTChallenge's <seq>/det/det.txt, or tests/data/mot15's <seq>/det.txt
        nested = Path(a.mot15) / seq / kind / (kind + ".txt")
        return nested if nested.exists() else Path(a.mot15) / seq / (kind + ".txt")

    for seq in a.seqs:
        rng = np.random.default_rng(SEED + zlib.crc32(seq.encode()))
        dets = read_rows(mot_file(seq, "det"))
        gt = {}
        for r in read_rows(mot_file(seq, "gt")):
            gt.setdefault(int(r[0]), []).append((int(r[1]), r[2:6]))
        ids = sorted({k for rows in gt.values() for k, _ in rows})
        proto = {k: unit(rng.standard_normal(a.dim)) for k in ids}
        index = {}
        counts = {"identity": 0, "hard": 0, "false_positive": 0}
        lines = []
        for r in dets:
            frame = int(r[0])
            i = index.get(frame, 0)
            index[frame] = i + 1
            box = r[2:6]
            best, who = 0.0, None
            for k, g in gt.get(frame, []):
                v = iou_ltwh(box, g)
                if v > best:
                    best, who = v, k
            hard = rng.random() < HARD_FRACTION
            noise = rng.standard_normal(a.dim)
            if who is not None and best >= 0.5:
                sigma = SIGMA_HARD if hard else SIGMA
                e = unit(proto[who] + sigma * noise)
                counts["hard" if hard else "identity"] += 1
            else:
                e = unit(noise)
                counts["false_positive"] += 1
            lines.append(f"{frame},{i}," + ",".join(f"{x:.5f}" for x in e))
        out = Path(a.out) / f"{seq}.txt"
        out.write_text("\n".join(lines) + "\n")
        print(seq, len(lines), "detections", counts, "->", out)


if __name__ == "__main__":
    main()
