#!/usr/bin/env python3
"""Cuts identity-labelled person crops out of simulator frames for re-identification.

Reads scenes exported by `skyweave-ingest --export-dataset` (tools/train-detector/make_data.py
writes them: `<scene>/single/images/sSSSSSS_dDD.png` with `single/annotations.json`, whose COCO
annotations carry the simulator's `actor_id`). An identity is (scene, actor_id); the camera is
the drone; the step is the frame's time. Crops are the visible boxes (`bbox`), at least
--min-height pixels high and --min-visible visible, resized to HxW (the embedder's input) the
way the Rust stage does it (bilinear, stretched, no letterbox).

Scenes are split by name: the first --test-fraction of identities are held out (never
trained on). Writes OUT/train.npz and OUT/test.npz with crops [N,H,W,3] uint8, ids [N],
cams [N], steps [N], scenes [N].

    python3 tools/train-reid/make_crops.py --data target/train-data/train --out target/reid/crops
"""
import argparse
import json
import os
import re
import sys

import numpy as np
from PIL import Image

NAME = re.compile(r"s(\d+)_d(\d+)\.png$")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, help="directory of exported scenes")
    ap.add_argument("--out", required=True)
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--width", type=int, default=32)
    ap.add_argument("--min-height", type=float, default=10.0)
    ap.add_argument("--min-visible", type=float, default=0.6)
    ap.add_argument("--test-fraction", type=float, default=0.2)
    ap.add_argument("--max-scenes", type=int, default=0)
    a = ap.parse_args()

    scenes = sorted(
        s for s in os.listdir(a.data)
        if os.path.isfile(os.path.join(a.data, s, "single", "annotations.json"))
    )
    if a.max_scenes:
        scenes = scenes[: a.max_scenes]
    if not scenes:
        print(f"no scenes with single/annotations.json under {a.data}", file=sys.stderr)
        return 1
    n_test = max(1, int(len(scenes) * a.test_fraction))
    split = {s: ("test" if i < n_test else "train") for i, s in enumerate(scenes)}
    out = {k: {"crops": [], "ids": [], "cams": [], "steps": [], "scenes": []} for k in ("train", "test")}
    ident = {}
    for si, scene in enumerate(scenes):
        root = os.path.join(a.data, scene, "single")
        try:
            with open(os.path.join(root, "annotations.json")) as f:
                doc = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            print(f"{root}/annotations.json: {e}; scene skipped", file=sys.stderr)
            continue
        by_image = {}
        for ann in doc["annotations"]:
            by_image.setdefault(ann["image_id"], []).append(ann)
        for img in doc["images"]:
            m = NAME.search(img["file_name"])
            if not m:
                continue
            step, cam = int(m.group(1)), int(m.group(2))
            anns = [
                x for x in by_image.get(img["id"], [])
                if x["bbox"][3] >= a.min_height and x.get("visible_fraction", 1.0) >= a.min_visible
            ]
            if not anns:
                continue
            try:
                im = Image.open(os.path.join(root, img["file_name"])).convert("RGB")
            except OSError as e:
                print(f"{root}/{img['file_name']}: {e}; image skipped", file=sys.stderr)
                continue
            for x in anns:
                bx, by, bw, bh = x["bbox"]
                crop = im.resize((a.width, a.height), Image.BILINEAR, box=(bx, by, bx + bw, by + bh))
                key = (scene, x["actor_id"])
                gid = ident.setdefault(key, len(ident))
                o = out[split[scene]]
                o["crops"].append(np.asarray(crop, dtype=np.uint8))
                o["ids"].append(gid)
                o["cams"].append(cam)
                o["steps"].append(step)
                o["scenes"].append(si)
    os.makedirs(a.out, exist_ok=True)
    for k, o in out.items():
        np.savez_compressed(
            os.path.join(a.out, f"{k}.npz"),
            crops=np.stack(o["crops"]) if o["crops"] else np.zeros((0, a.height, a.width, 3), np.uint8),
            ids=np.array(o["ids"], np.int64),
            cams=np.array(o["cams"], np.int64),
            steps=np.array(o["steps"], np.int64),
            scenes=np.array(o["scenes"], np.int64),
        )
        print(f"{k}: {len(o['ids'])} crops of {len(set(o['ids']))} identities "
              f"from {sum(1 for s in split.values() if s == k)} scenes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
