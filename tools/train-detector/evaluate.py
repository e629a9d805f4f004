#!/usr/bin/env python3
"""Evaluates the ONNX detector on the held-out plaza mosaics and times inference.

    .venv-train/bin/python tools/train-detector/evaluate.py --model models/person-832.onnx \
        --data target/train-data --split test --json target/train-run/eval-test.json

Each mosaic PNG (1280x720) is letterboxed as the Rust service does (bilinear to 832x468,
centred in 832x832, pad 114), run through onnxruntime (CPU, --threads intra-op threads),
thresholded at --conf and NMS'd at --nms-iou. Predictions match labels greedily by score at
IoU >= 0.5 (--iou; each label at most once). AP@0.5 is all-point interpolated (VOC2010+ style:
area under the monotone precision envelope) over all predictions with score >= 0.001;
TP, FP, FN, precision, recall and F1 are at the operating threshold --conf (0.25, the
service default), as is fp_background: boxes that touch no person (IoU < 0.1 with every
label), and how many of them lie in one place (within 4 px of one centre) over all images.
Inference time: median (and p90) of onnxruntime `run` on an 832 input after warm-up, over
all evaluated images. Device: onnxruntime's CUDA execution provider when the installed
onnxruntime has it and a GPU answers (onnxruntime-gpu), else the CPU (--device to force
one); the JSON names the provider the times are from.

--mode batch evaluates the service's batch mode instead: each mosaic is cut back into its
four 640x360 drone frames, each letterboxed alone to 832 (832x468, twice the mosaic's scale)
and run on its own (the model's batch axis is fixed at 1); the boxes go back into the mosaic's
832-input coordinates, so both modes are scored against the same labels. Time is then per
four-drone step (four runs).
"""
import argparse
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (average_precision, box_iou_np, full_input, letterbox_geometry, load_letterboxed,  # noqa: E402
                    fuse_flip, match, match_in_band, mosaic_files, postprocess, read_yolo_labels)


# radius (832-input pixels) within which background boxes of different images count as one place
BACKGROUND_PLACE_PX = 4.0


def batch_predict(s, name, img, sc, x0, y0, nms_iou, times):
    """The four drone frames of a mosaic, each letterboxed to 832 alone -> boxes in the
    mosaic's 832-input pixels (scale sc, offset x0, y0) and scores, NMS'd per frame."""
    from PIL import Image

    im = Image.open(img).convert("RGB")
    W, H = im.size
    qw, qh = W // 2, H // 2
    boxes, scores = [], []
    t_step = 0.0
    for q in range(4):
        ox, oy = (q % 2) * qw, (q // 2) * qh
        s2, bx0, by0, nw, nh = letterbox_geometry(qw, qh)
        tile = im.crop((ox, oy, ox + qw, oy + qh)).resize((nw, nh), Image.BILINEAR)
        x = full_input(np.asarray(tile, dtype=np.uint8)).transpose(2, 0, 1)[None].astype(np.float32) / 255.0
        t = time.perf_counter()
        out = s.run(None, {name: x})[0][0]
        t_step += time.perf_counter() - t
        b, sco = postprocess(out, conf=0.001, iou_thr=nms_iou)
        # frame input pixels -> mosaic pixels -> mosaic input pixels
        b = b.copy()
        b[:, [0, 2]] = ((b[:, [0, 2]] - bx0) / s2 + ox) * sc + x0
        b[:, [1, 3]] = ((b[:, [1, 3]] - by0) / s2 + oy) * sc + y0
        boxes.append(b); scores.append(sco)
    times.append(t_step)
    b, sco = np.concatenate(boxes), np.concatenate(scores)
    k = np.argsort(-sco, kind="stable")
    return b[k], sco[k]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="models/person-832.onnx")
    ap.add_argument("--data", default="target/train-data")
    ap.add_argument("--split", default="test")
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--nms-iou", type=float, default=0.45)
    ap.add_argument("--iou", type=float, default=0.5,
                    help="IoU a prediction needs with a label to count as found (0.5: AP@0.5; "
                         "lower values show how much of the loss is box accuracy)")
    ap.add_argument("--height-bins", default="6,9,13",
                    help="also AP by label height in 832-input px, bands split at these values "
                         "(COCO-style: labels and unmatched predictions outside a band are ignored there)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                    help="auto: onnxruntime's CUDA provider when it has one, else the CPU")
    ap.add_argument("--json", default=None)
    ap.add_argument("--mode", choices=["mosaic", "batch"], default="mosaic")
    ap.add_argument("--flip-tta", action="store_true",
                    help="mosaic mode with the service's flip_tta: each input also runs mirrored, the "
                         "two views' boxes fused (time: both runs)")
    ap.add_argument("--yolo-out", default=None,
                    help="also write DIR/labels and DIR/pred (YOLO, one file per mosaic, scene-prefixed "
                         "names, predictions with a score column) for `skyweave-eval detect`")
    a = ap.parse_args()
    if a.flip_tta and a.mode != "mosaic":
        ap.error("--flip-tta is evaluated in mosaic mode")

    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    so.inter_op_num_threads = 1
    cuda = "CUDAExecutionProvider" in ort.get_available_providers()
    if a.device == "cuda" and not cuda:
        sys.exit(f"error: --device cuda: onnxruntime {ort.__version__} has no CUDA execution provider "
                 "(install onnxruntime-gpu)")
    providers = (["CUDAExecutionProvider"] if cuda and a.device != "cpu" else []) + ["CPUExecutionProvider"]
    s = ort.InferenceSession(a.model, so, providers=providers)
    provider = s.get_providers()[0]
    print(f"device: {provider}", file=sys.stderr, flush=True)
    name = s.get_inputs()[0].name
    files = mosaic_files(a.data, a.split)
    assert files, f"no mosaics under {a.data}/{a.split}"
    warm = full_input(load_letterboxed(files[0][0])[0]).transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    for _ in range(3):
        s.run(None, {name: warm})
    edges = [0.0] + [float(v) for v in a.height_bins.split(",") if v] + [float("inf")]
    bands = list(zip(edges[:-1], edges[1:]))
    per_band = {b: ([], [], [0]) for b in bands}
    times, scores, tps, ngt = [], [], [], 0
    background = []  # centres of boxes >= --conf that touch no person (IoU < 0.1 with every label)
    for img, lab in files:
        content, ((w, h), sc, x0, y0) = load_letterboxed(img)
        from PIL import Image
        W, H = Image.open(img).size
        gts = read_yolo_labels(lab, W, H, sc, x0, y0)
        if a.mode == "batch":
            pred = batch_predict(s, name, img, sc, x0, y0, a.nms_iou, times)
        else:
            x = full_input(content).transpose(2, 0, 1)[None].astype(np.float32) / 255.0
            t = time.perf_counter()
            out = s.run(None, {name: x})[0][0]
            if a.flip_tta:
                out_m = s.run(None, {name: np.ascontiguousarray(x[..., ::-1])})[0][0]
            times.append(time.perf_counter() - t)
            pred = postprocess(out, conf=0.001, iou_thr=a.nms_iou)
            if a.flip_tta:
                bm, sm = postprocess(out_m, conf=0.001, iou_thr=a.nms_iou)
                W_in = x.shape[3]
                bm = np.stack([W_in - bm[:, 2], bm[:, 1], W_in - bm[:, 0], bm[:, 3]], 1).reshape(-1, 4)
                pred = fuse_flip(pred, (bm, sm), a.nms_iou)
        if a.yolo_out:
            stem = img.split("/scene")[1].split("/")[0]
            stem = f"scene{stem}_{os.path.basename(img)[:-4]}"
            os.makedirs(os.path.join(a.yolo_out, "labels"), exist_ok=True)
            os.makedirs(os.path.join(a.yolo_out, "pred"), exist_ok=True)
            with open(lab) as fi, open(os.path.join(a.yolo_out, "labels", stem + ".txt"), "w") as fo:
                fo.write(fi.read())
            with open(os.path.join(a.yolo_out, "pred", stem + ".txt"), "w") as fo:
                for (bx1, by1, bx2, by2), ps in zip(*pred):
                    # input pixels -> normalised mosaic coordinates
                    mx1, mx2 = (bx1 - x0) / sc / W, (bx2 - x0) / sc / W
                    my1, my2 = (by1 - y0) / sc / H, (by2 - y0) / sc / H
                    fo.write(f"0 {(mx1 + mx2) / 2:.6f} {(my1 + my2) / 2:.6f} {mx2 - mx1:.6f} {my2 - my1:.6f} {ps:.5f}\n")
        keep = pred[1] >= a.conf
        bb = pred[0][keep]
        touching = box_iou_np(bb, gts).max(1) >= 0.1 if len(gts) else np.zeros(len(bb), dtype=bool)
        background += [((b[0] + b[2]) / 2, (b[1] + b[3]) / 2) for b in bb[~touching]]
        sc_, tp, n = match(pred, gts, iou_thr=a.iou)
        scores.append(sc_); tps.append(tp); ngt += n
        for b in bands:
            bs, bt, bn = match_in_band(pred, gts, *b, iou_thr=a.iou)
            per_band[b][0].append(bs); per_band[b][1].append(bt); per_band[b][2][0] += bn
    scores, tps = np.concatenate(scores), np.concatenate(tps)
    ap50 = average_precision(scores, tps, ngt)
    m = scores >= a.conf
    tp = int(tps[m].sum()); fp = int(m.sum() - tp); fn = ngt - tp
    p = tp / max(tp + fp, 1); r = tp / max(ngt, 1); f1 = 2 * p * r / max(p + r, 1e-12)
    # best-F1 operating point, for information
    order = np.argsort(-scores, kind="stable")
    ctp = np.cumsum(tps[order]); k = np.arange(1, len(order) + 1)
    f1s = 2 * ctp / (k + ngt)
    b = int(np.argmax(f1s))
    res = dict(
        model=a.model, split=a.split, mode=a.mode, flip_tta=a.flip_tta, images=len(files), positives=ngt,
        conf=a.conf, nms_iou=a.nms_iou, match_iou=a.iou, tp=tp, fp=fp, fn=fn,
        precision=p, recall=r, f1=f1, ap=ap50, ap_interpolation="all-point (VOC2010+)",
        best_f1=float(f1s[b]), best_f1_conf=float(scores[order][b]),
        infer_ms_median=1000 * float(np.median(times)), infer_ms_p90=1000 * float(np.percentile(times, 90)),
        infer_ms_is="per four-drone step (4 runs)" if a.mode == "batch" else
        ("per mosaic, plain and mirrored run" if a.flip_tta else "per 832 mosaic run"),
        threads=a.threads, provider=provider, onnxruntime=ort.__version__, cpu=platform.processor() or platform.machine(),
        cpus=os.cpu_count(),
    )
    res["ap_by_label_height"] = [
        dict(height_px=[lo, None if hi == float("inf") else hi], positives=n[0],
             ap=average_precision(np.concatenate(bs), np.concatenate(bt), n[0]))
        for (lo, hi), (bs, bt, n) in per_band.items()
    ]
    # A false box that comes back in the same place frame after frame (a static look-alike)
    # becomes a track downstream: how many of the background boxes share one place.
    res["fp_background"] = len(background)
    if background:
        c = np.array(background)
        # in blocks of rows: at --conf 0.25 there can be tens of thousands of them
        near = np.concatenate([
            (np.linalg.norm(c[i:i + 1024, None] - c[None], axis=2) <= BACKGROUND_PLACE_PX).sum(1)
            for i in range(0, len(c), 1024)])
        k = int(near.argmax())
        res["fp_background_most_in_one_place"] = dict(
            count=int(near[k]), within_px=BACKGROUND_PLACE_PX, at_input_px=[round(float(v), 1) for v in c[k]])
    if a.iou == 0.5:
        res["ap50"] = ap50
    print(json.dumps(res, indent=2))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
