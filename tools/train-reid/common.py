"""Shared by the re-id tools: the crops, the evaluation protocol, ONNX inference.

Evaluation (held-out identities, tools/train-reid/make_crops.py's test split): every crop is a
query; its gallery is the other crops of the same scene (the people a tracker must tell
apart), either from the same camera at other steps ("same-camera") or from the other
cameras ("cross-camera"). A query without its identity in the gallery is not scored.
Rank-1: the nearest gallery crop (cosine) is the same identity. mAP: mean over queries of
the average precision of the ranked gallery.
"""
import numpy as np


def load(path):
    z = np.load(path)
    return {k: z[k] for k in z.files}


def to_input(crops_u8):
    """[N,H,W,3] uint8 RGB -> [N,3,H,W] float32 in 0..1 (the embedder's model input)."""
    return np.ascontiguousarray(crops_u8.transpose(0, 3, 1, 2), dtype=np.float32) / 255.0


def average_precision(match_sorted):
    hits = np.cumsum(match_sorted)
    n = hits[-1]
    if n == 0:
        return None
    ranks = np.nonzero(match_sorted)[0] + 1
    return float(np.mean(hits[match_sorted.astype(bool)] / ranks))


def evaluate(emb, data):
    """Rank-1 and mAP, same-camera and cross-camera, of unit embeddings `emb` [N,D]."""
    ids, cams, steps, scenes = data["ids"], data["cams"], data["steps"], data["scenes"]
    out = {}
    for mode in ("same_camera", "cross_camera"):
        r1, aps = [], []
        for s in np.unique(scenes):
            idx = np.nonzero(scenes == s)[0]
            e = emb[idx]
            sim = e @ e.T
            for qi in range(len(idx)):
                if mode == "same_camera":
                    g = (cams[idx] == cams[idx][qi]) & (steps[idx] != steps[idx][qi])
                else:
                    g = cams[idx] != cams[idx][qi]
                g = np.nonzero(g)[0]
                if len(g) == 0:
                    continue
                match = (ids[idx][g] == ids[idx][qi]).astype(np.int64)
                if match.sum() == 0:
                    continue
                order = np.argsort(-sim[qi, g], kind="stable")
                m = match[order]
                r1.append(float(m[0]))
                aps.append(average_precision(m))
        out[mode] = {
            "queries": len(r1),
            "rank1": float(np.mean(r1)) if r1 else float("nan"),
            "mAP": float(np.mean(aps)) if aps else float("nan"),
        }
    return out


def onnx_embed(model_path, crops_u8, batch=256, threads=2):
    """Embeddings of `crops_u8` through the ONNX model as the Rust stage runs it."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(model_path, so, providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    h, w = inp.shape[2], inp.shape[3]
    out = []
    for i in range(0, len(crops_u8), batch):
        c = crops_u8[i : i + batch]
        if c.shape[1:3] != (h, w):
            from PIL import Image

            c = np.stack([np.asarray(Image.fromarray(x).resize((w, h), Image.BILINEAR)) for x in c])
        out.append(sess.run(None, {inp.name: to_input(c)})[0])
    e = np.concatenate(out)
    return e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-12)
