"""Shared pieces of the bundled person detector: model, letterbox, label I/O, NMS, AP.

Input convention (services/detector/src/plan.rs, preprocess.rs): the 2x2 mosaic of four
640x360 frames (1280x720) is resized bilinearly to 832x468 and centred in an 832x832 canvas
filled with 114 (rows 182..649 hold the picture), RGB, NCHW, float in [0, 1].
"""
import glob
import math
import os

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

IMGSZ = 832
PAD = 114


# ----------------------------------------------------------------------------- letterbox
def letterbox_geometry(w, h, size=IMGSZ):
    s = min(size / w, size / h)
    nw, nh = min(max(round(w * s), 1), size), min(max(round(h * s), 1), size)
    return s, (size - nw) // 2, (size - nh) // 2, nw, nh


def load_letterboxed(path):
    """PNG -> (content uint8 [nh, nw, 3] resized like the Rust preprocessing, geometry)."""
    from PIL import Image

    im = Image.open(path).convert("RGB")
    s, x0, y0, nw, nh = letterbox_geometry(*im.size)
    im = im.resize((nw, nh), Image.BILINEAR)
    return np.asarray(im, dtype=np.uint8), (im.size, s, x0, y0)


def read_yolo_labels(path, w, h, s, x0, y0, scores=False):
    """YOLO txt (normalised to the w x h mosaic) -> boxes [n, 4] x1 y1 x2 y2 in input pixels;
    with scores=True (prediction files, a sixth column) also the scores [n]."""
    out, sc = [], []
    if os.path.exists(path):
        for line in open(path):
            p = line.split()
            if len(p) < (6 if scores else 5):
                continue
            cx, cy, bw, bh = (float(v) for v in p[1:5])
            cx, cy, bw, bh = cx * w * s + x0, cy * h * s + y0, bw * w * s, bh * h * s
            out.append([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2])
            if scores:
                sc.append(float(p[5]))
    boxes = np.array(out, dtype=np.float32).reshape(-1, 4)
    return (boxes, np.array(sc, dtype=np.float32)) if scores else boxes


def mosaic_files(root, split):
    """Sorted (image, label) pairs of the detector's images of DIR/<split>/scene*: a scene's
    grid/ (the grid layout, `skyweave-ingest --layout grid`) where it has one, else its
    mosaic/ (the paper's 2x2; for four drones of one size the grid layout is the same)."""
    out = []
    for scene in sorted(glob.glob(os.path.join(root, split, "scene*"))):
        sub = "grid" if os.path.isdir(os.path.join(scene, "grid")) else "mosaic"
        imgs = sorted(glob.glob(os.path.join(scene, sub, "images", "*.png")))
        out += [(p, p.replace("/images/", "/labels/")[:-4] + ".txt") for p in imgs]
    return out


class Contents:
    """The letterboxed content of every cached image (sizes differ: a 2x2 mosaic is 832x468,
    three stacked frames 493x832): `c[i]` is image i's uint8 [nh, nw, 3]."""

    def __init__(self, pixels, shapes, offsets):
        self.pixels, self.shapes, self.offsets = pixels, shapes, offsets

    def __len__(self):
        return len(self.shapes)

    def __getitem__(self, i):
        nh, nw = (int(v) for v in self.shapes[i])
        return self.pixels[self.offsets[i]:self.offsets[i + 1]].reshape(nh, nw, 3)


def build_cache(root, split, cache_dir):
    """Decodes and letterboxes a split once: content.npy uint8 (every image's content rows,
    flat), shapes.npy int64 [N, 2] (nh, nw), offsets.npy int64 [N + 1] into content.npy,
    boxes.npy float32 [M, 4] in 832-input pixels, index.npy int64 [N + 1] offsets into boxes.
    Returns (Contents, boxes, index)."""
    from PIL import Image

    os.makedirs(cache_dir, exist_ok=True)
    cp, sp, op, bp, xp = (os.path.join(cache_dir, n) for n in
                          ("content.npy", "shapes.npy", "offsets.npy", "boxes.npy", "index.npy"))
    files = mosaic_files(root, split)

    def loaded():
        return Contents(np.load(cp, mmap_mode="r"), np.load(sp), np.load(op)), np.load(bp), np.load(xp)

    if os.path.exists(xp) and len(np.load(xp)) == len(files) + 1:
        return loaded()
    assert files, f"no mosaics under {root}/{split}"
    shapes = []
    for im, _ in files:
        _, _, _, nw, nh = letterbox_geometry(*Image.open(im).size)
        shapes.append((nh, nw))
    shapes = np.array(shapes, dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(shapes[:, 0] * shapes[:, 1] * 3)]).astype(np.int64)
    pix = np.lib.format.open_memmap(cp + ".tmp", mode="w+", dtype=np.uint8, shape=(int(offsets[-1]),))
    boxes, index = [], [0]
    for i, (im, lb) in enumerate(files):
        content, ((w, h), s, x0, y0) = load_letterboxed(im)
        W, H = Image.open(im).size
        pix[offsets[i]:offsets[i + 1]] = content.reshape(-1)
        b = read_yolo_labels(lb, W, H, s, x0, y0)
        boxes.append(b)
        index.append(index[-1] + len(b))
    pix.flush()
    del pix
    np.save(sp, shapes)
    np.save(op, offsets)
    np.save(bp, np.concatenate(boxes) if boxes else np.zeros((0, 4), np.float32))
    os.replace(cp + ".tmp", cp)
    np.save(xp, np.array(index, dtype=np.int64))
    return loaded()


def full_input(content, size=IMGSZ):
    """Content rows [nh, nw, 3] -> padded uint8 canvas [size, size, 3] (centred)."""
    nh, nw = content.shape[:2]
    canvas = np.full((size, size, 3), PAD, dtype=np.uint8)
    y0, x0 = (size - nh) // 2, (size - nw) // 2
    canvas[y0:y0 + nh, x0:x0 + nw] = content
    return canvas


# ----------------------------------------------------------------------------- model
def conv(c1, c2, k=3, s=1, g=1):
    return nn.Sequential(
        nn.Conv2d(c1, c2, k, s, k // 2, groups=g, bias=False),
        nn.BatchNorm2d(c2),
        nn.LeakyReLU(0.1, inplace=True),
    )


class ELAN(nn.Module):
    """YOLOv7-tiny style aggregation: two 1x1 branches, two stacked 3x3 on one, concat, 1x1."""

    def __init__(self, c, h=None):
        super().__init__()
        h = h or c // 2
        self.a, self.b = conv(c, h, 1), conv(c, h, 1)
        self.b1, self.b2 = conv(h, h, 3), conv(h, h, 3)
        self.out = conv(4 * h, c, 1)

    def forward(self, x):
        a, b = self.a(x), self.b(x)
        b1 = self.b1(b)
        b2 = self.b2(b1)
        return self.out(torch.cat([a, b, b1, b2], 1))


# channels of the original (bundled) model: stem 1, stem 2 (stride 4), P3, P4; stride-4 head
WIDTHS = (8, 16, 40, 80)
C_P2 = 24


def parse_widths(text):
    """'8,16,64,128' -> (8, 16, 64, 128); None -> WIDTHS."""
    return tuple(int(v) for v in text.split(",")) if text else WIDTHS


class PersonNet(nn.Module):
    """Small-object one-class detector: backbone to stride 16, top-down merge to stride 8 and,
    with head_stride 4 (the default), on down to the stride-4 stem, so each 4 x 4 pixel cell
    of the 832 input has its own prediction (most people are 4-12 px tall there, and IoU >= 0.5
    on them asks for about one-pixel box accuracy). Raw output [B, 5, H/s, W/s]: dx, dy, tw,
    th, class logit. head_stride 8 is the earlier model (one stride-8 head)."""

    def __init__(self, w=WIDTHS, head_stride=4, c_p2=C_P2):
        super().__init__()
        assert head_stride in (4, 8), head_stride
        self.stride = head_stride
        c1, c2, c3, c4 = w
        self.stem = nn.Sequential(conv(3, c1, 3, 2), conv(c1, c2, 3, 2))  # /4
        self.p3 = nn.Sequential(conv(c2, c3, 3, 2), ELAN(c3))  # /8
        self.p4 = nn.Sequential(conv(c3, c4, 3, 2), ELAN(c4))  # /16
        self.lat = conv(c4, c3, 1)
        self.fuse = conv(2 * c3, c3, 1)
        ch = c3
        if head_stride == 4:
            self.lat2 = conv(c3, c2, 1)
            self.fuse2 = conv(2 * c2, c_p2, 1)
            ch = c_p2
        self.head = nn.Sequential(conv(ch, ch, 3, 1, g=ch), conv(ch, ch, 1), conv(ch, ch, 3, 1, g=ch), conv(ch, ch, 1))
        self.pred = nn.Conv2d(ch, 5, 1)
        nn.init.zeros_(self.pred.weight)
        with torch.no_grad():
            self.pred.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 0.0, -math.log(99.0)]))

    def forward(self, x):
        s4 = self.stem(x)
        p3 = self.p3(s4)
        p4 = self.p4(p3)
        up = F.interpolate(self.lat(p4), scale_factor=2.0, mode="nearest")
        f = self.fuse(torch.cat([p3, up], 1))
        if self.stride == 4:
            up2 = F.interpolate(self.lat2(f), scale_factor=2.0, mode="nearest")
            f = self.fuse2(torch.cat([s4, up2], 1))
        return self.pred(self.head(f))


def onnx_widths(path):
    """The PersonNet width arguments (w, c_p2) of an exported stride-4 model, from its weights'
    shapes; None for another model (e.g. the stride-8 one, which has no stride-4 head)."""
    import onnx
    from onnx import numpy_helper

    shape = {i.name: numpy_helper.to_array(i).shape for i in onnx.load(path).graph.initializer}
    if "net.fuse2.0.weight" not in shape:
        return None
    w = tuple(int(shape[f"net.{n}.0.weight"][0]) for n in ("stem.0", "stem.1", "p3.0", "p4.0"))
    return w, int(shape["net.fuse2.0.weight"][0])


def ckpt_net(ck):
    """The PersonNet a train.py checkpoint's arguments describe (widths default to the
    original model's)."""
    args = ck.get("args", {})
    return PersonNet(w=parse_widths(args.get("widths")), head_stride=args.get("head_stride", 8),
                     c_p2=args.get("c_p2") or C_P2)


def widen(old, new, noise=0.05, seed=0):
    """Net2WiderNet (Chen et al. 2016) from `old` into the wider `new` PersonNet of the same
    head stride: each new channel copies an old one (the first ones keep their place, the
    extra ones copy a random old channel), and each consumer divides the weights it reads
    from a copied channel by the number of its copies. BatchNorm is per channel and
    LeakyReLU elementwise, so `new` computes the same function as `old` (in eval mode, and in
    train mode too, as copies have the same batch statistics). A small relative noise on
    the copies' weights breaks their symmetry so they can learn apart."""
    g = torch.Generator().manual_seed(seed)
    maps = {}  # producer name -> index of the old channel each new output channel copies

    def out_map(name, n_old, n_new):
        extra = torch.randint(0, n_old, (n_new - n_old,), generator=g) if n_new > n_old else torch.empty(0, dtype=torch.long)
        maps[name] = torch.cat([torch.arange(n_old), extra])
        return maps[name]

    def in_map(sources):
        """Old input index per new input channel over concatenated sources, and copy counts."""
        idx, off = [], 0
        for src in sources:
            m = maps[src] if src != "image" else torch.arange(3)
            idx.append(m + off)
            off += int(m.max()) + 1  # every map starts with arange(old channels)
        idx = torch.cat(idx)
        cnt = torch.bincount(idx, minlength=off).to(torch.float32)
        return idx, cnt

    def copy_conv(name, sources, depthwise=False):
        o, n = old.get_submodule(name), new.get_submodule(name)
        oc, nc = o[0], n[0]
        if depthwise:
            m = maps[sources[0]]
            maps[name] = m
            nc.weight.copy_(oc.weight[m])
        else:
            mo = out_map(name, oc.out_channels, nc.out_channels)
            mi, cnt = in_map(sources)
            w = oc.weight[mo][:, mi] / cnt[mi].view(1, -1, 1, 1)
            fresh = torch.ones(nc.out_channels, dtype=torch.bool)
            fresh[: oc.out_channels] = False
            w = w + noise * w.std() * torch.randn(w.shape, generator=g) * fresh.view(-1, 1, 1, 1)
            nc.weight.copy_(w)
        m = maps[name]
        for attr in ("weight", "bias", "running_mean", "running_var"):
            getattr(n[1], attr).copy_(getattr(o[1], attr)[m])

    def elan(prefix, source):
        copy_conv(f"{prefix}.a", [source])
        copy_conv(f"{prefix}.b", [source])
        copy_conv(f"{prefix}.b1", [f"{prefix}.b"])
        copy_conv(f"{prefix}.b2", [f"{prefix}.b1"])
        copy_conv(f"{prefix}.out", [f"{prefix}.a", f"{prefix}.b", f"{prefix}.b1", f"{prefix}.b2"])
        maps[prefix] = maps[f"{prefix}.out"]

    assert old.stride == new.stride == 4, "widen is written for the stride-4 head"
    with torch.no_grad():
        copy_conv("stem.0", ["image"])
        copy_conv("stem.1", ["stem.0"])
        copy_conv("p3.0", ["stem.1"])
        elan("p3.1", "p3.0")
        copy_conv("p4.0", ["p3.1"])
        elan("p4.1", "p4.0")
        copy_conv("lat", ["p4.1"])
        copy_conv("fuse", ["p3.1", "lat"])
        copy_conv("lat2", ["fuse"])
        copy_conv("fuse2", ["stem.1", "lat2"])
        copy_conv("head.0", ["fuse2"], depthwise=True)
        copy_conv("head.1", ["head.0"])
        copy_conv("head.2", ["head.1"], depthwise=True)
        copy_conv("head.3", ["head.2"])
        mi, cnt = in_map(["head.3"])
        new.pred.weight.copy_(old.pred.weight[:, mi] / cnt[mi].view(1, -1, 1, 1))
        new.pred.bias.copy_(old.pred.bias)


def decode_raw(raw, stride):
    """Raw [B, 5, H, W] -> boxes cx, cy, w, h in input pixels [B, 4, A] and logits [B, A].
    Centre: within +-2 cells of the cell centre; size: (4 sigmoid)^2 cells (0 to 16 cells)."""
    B, _, H, W = raw.shape
    gy, gx = torch.meshgrid(
        torch.arange(H, device=raw.device, dtype=raw.dtype),
        torch.arange(W, device=raw.device, dtype=raw.dtype),
        indexing="ij",
    )
    t = raw.sigmoid()
    cx = (gx + 0.5 + (t[:, 0] * 4.0 - 2.0)) * stride
    cy = (gy + 0.5 + (t[:, 1] * 4.0 - 2.0)) * stride
    w = (t[:, 2] * 4.0) ** 2 * stride
    h = (t[:, 3] * 4.0) ** 2 * stride
    boxes = torch.stack([cx, cy, w, h], 1).reshape(B, 4, H * W)
    return boxes, raw[:, 4].reshape(B, H * W)


def load_onnx_weights(net, path, calib=None):
    """Warm start from an exported model: its convolutions carry the BatchNorm folded in
    (weight and `<name>_bias`), so each conv takes the folded weight and its BatchNorm
    becomes the identity plus that bias, which reproduces the exported function in eval mode.
    Training normalises by batch statistics, which would undo the folded scale, so with a
    calibration batch `calib` each such BatchNorm is then given the mean m and std s of its
    conv's output over that batch (weight s, bias m + b, running stats m, s^2): the same
    function in eval mode and about the same in train mode. Layers the file lacks keep their
    initialisation. Returns the names of the convolutions loaded."""
    import onnx
    from onnx import numpy_helper

    init = {i.name: numpy_helper.to_array(i) for i in onnx.load(path).graph.initializer}
    loaded = []
    with torch.no_grad():
        for name, mod in net.named_modules():
            if not isinstance(mod, nn.Conv2d):
                continue
            key = f"net.{name}.weight"
            if key not in init or tuple(init[key].shape) != tuple(mod.weight.shape):
                continue
            mod.weight.copy_(torch.from_numpy(init[key].copy()))
            if mod.bias is not None and f"net.{name}.bias" in init:
                mod.bias.copy_(torch.from_numpy(init[f"net.{name}.bias"].copy()))
            if name.endswith(".0") and f"{key}_bias" in init:
                bn = net.get_submodule(name[:-2] + ".1")
                bn.weight.fill_(1.0)
                bn.bias.copy_(torch.from_numpy(init[f"{key}_bias"].copy()))
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
            loaded.append(name)
    if calib is None:
        return loaded
    stats, hooks = {}, []
    for name in loaded:
        mod = net.get_submodule(name)
        if name.endswith(".0") and isinstance(net.get_submodule(name[:-2] + ".1"), nn.BatchNorm2d):
            def hook(m, i, o, name=name):
                stats[name] = (o.mean((0, 2, 3)), o.var((0, 2, 3)))
            hooks.append(mod.register_forward_hook(hook))
    was_training = net.training
    net.eval()
    with torch.no_grad():
        net(calib)
        for name, (m, v) in stats.items():
            bn = net.get_submodule(name[:-2] + ".1")
            sd = (v + bn.eps).sqrt()
            bn.bias.copy_(m + bn.bias)
            bn.weight.copy_(sd)
            bn.running_mean.copy_(m)
            bn.running_var.copy_(v)
    for h in hooks:
        h.remove()
    net.train(was_training)
    return loaded


def fit_size_calibration(pred_wh, true_wh):
    """Least-squares log true = a log pred + b per axis over matched boxes ([n, 2] each, input
    pixels) -> {"w": [a, b], "h": [a, b]} (see calibrate.py)."""
    out = {}
    for k, axis in (("w", 0), ("h", 1)):
        a, b = np.polyfit(np.log(pred_wh[:, axis]), np.log(true_wh[:, axis]), 1)
        out[k] = [float(a), float(b)]
    return out


class Exported(nn.Module):
    """YOLOv8 layout [1, 5, A]: cx, cy, w, h (input pixels), sigmoid class score. With a size
    calibration ({"w": [a, b], "h": [a, b]}, calibrate.py) each size s becomes exp(b) s^a."""

    def __init__(self, net, size_calibration=None):
        super().__init__()
        self.net = net
        c = size_calibration or {"w": [1.0, 0.0], "h": [1.0, 0.0]}
        self.register_buffer("size_pow", torch.tensor([c["w"][0], c["h"][0]]).view(1, 2, 1))
        self.register_buffer("size_gain", torch.tensor([c["w"][1], c["h"][1]]).exp().view(1, 2, 1))
        self.calibrated = size_calibration is not None

    def forward(self, images):
        boxes, logits = decode_raw(self.net(images), self.net.stride)
        if self.calibrated:
            # the clamp keeps pow's base positive (a zero-size box stays ~0)
            wh = self.size_gain * boxes[:, 2:4].clamp_min(1e-3) ** self.size_pow
            boxes = torch.cat([boxes[:, :2], wh], 1)
        return torch.cat([boxes, logits.sigmoid().unsqueeze(1)], 1)


# ----------------------------------------------------------------------------- metrics
def box_iou_np(a, b):
    """[n, 4] x [m, 4] (x1 y1 x2 y2) -> [n, m]."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)), np.float32)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    aa = (a[:, 2:] - a[:, :2]).prod(-1)
    ab = (b[:, 2:] - b[:, :2]).prod(-1)
    return inter / np.maximum(aa[:, None] + ab[None, :] - inter, 1e-9)


def nms_np(boxes, scores, iou_thr):
    order = np.argsort(-scores, kind="stable")
    keep = []
    while len(order):
        i = order[0]
        keep.append(i)
        if len(order) == 1:
            break
        iou = box_iou_np(boxes[i:i + 1], boxes[order[1:]])[0]
        order = order[1:][iou <= iou_thr]
    return np.array(keep, dtype=np.int64)


def postprocess(out, conf=0.001, iou_thr=0.45, max_det=300):
    """One [5, A] output -> (boxes x1y1x2y2 [n, 4], scores [n]) after threshold and NMS."""
    s = out[4]
    m = s >= conf
    cxcywh, s = out[:4, m].T, s[m]
    if len(s) > 3000:
        top = np.argsort(-s)[:3000]
        cxcywh, s = cxcywh[top], s[top]
    b = np.concatenate([cxcywh[:, :2] - cxcywh[:, 2:] / 2, cxcywh[:, :2] + cxcywh[:, 2:] / 2], 1)
    k = nms_np(b, s, iou_thr)[:max_det]
    return b[k], s[k]


def fuse_flip(plain, mirrored, iou_thr=0.45):
    """Flip test-time augmentation as services/detector/src/flip.rs does it: `mirrored` are
    the boxes of the mirrored input, already put back. Greedily from the best score, a box
    takes every unused box overlapping it by more than iou_thr out of play and is averaged,
    weighted by score, with the best of them from the other view; fused score = the mean of
    the two (half its own when the other view has none)."""
    (b1, s1), (b2, s2) = plain, mirrored
    B, S = np.concatenate([b1, b2]), np.concatenate([s1, s2])
    V = np.r_[np.zeros(len(s1), bool), np.ones(len(s2), bool)]
    order = np.argsort(-S, kind="stable")
    B, S, V = B[order], S[order], V[order]
    used = np.zeros(len(S), bool)
    ob, os_ = [], []
    for i in range(len(S)):
        if used[i]:
            continue
        used[i] = True
        rest = np.arange(i + 1, len(S))
        rest = rest[~used[rest]]
        grp = rest[box_iou_np(B[i:i + 1], B[rest])[0] > iou_thr] if len(rest) else rest
        used[grp] = True
        other = grp[V[grp] != V[i]]
        if len(other):
            j = other[0]
            w = S[[i, j]]
            ob.append((B[[i, j]] * w[:, None]).sum(0) / w.sum())
            os_.append(w.sum() / 2)
        else:
            ob.append(B[i]); os_.append(S[i] / 2)
    ob, os_ = np.array(ob, np.float32).reshape(-1, 4), np.array(os_, np.float32)
    k = np.argsort(-os_, kind="stable")
    return ob[k], os_[k]


def match(preds, gts, iou_thr=0.5):
    """Greedy by score (COCO/VOC style): returns per-prediction (score, is_tp) and #gt."""
    return match_in_band(preds, gts, 0.0, float("inf"), iou_thr)


def average_precision(scores, tps, n_gt):
    """All-point interpolated AP (VOC2010+ / area under the monotone precision envelope)."""
    if n_gt == 0:
        return float("nan")
    order = np.argsort(-scores, kind="stable")
    tp = tps[order].astype(np.float64)
    ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
    rec = ctp / n_gt
    prec = ctp / np.maximum(ctp + cfp, 1e-12)
    mrec = np.concatenate([[0.0], rec, [rec[-1] if len(rec) else 0.0]])
    mpre = np.concatenate([[1.0], prec, [0.0]])
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    i = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


def greedy_match(preds, gts, iou_thr=0.5):
    """Greedy by score (COCO/VOC style): each prediction, best score first, takes the unused
    label it overlaps most at IoU >= iou_thr. Returns the predictions sorted by score (boxes,
    scores) and per prediction the index of its label, -1 for none."""
    pb, ps = preds
    order = np.argsort(-ps, kind="stable")
    pb, ps = pb[order], ps[order]
    iou = box_iou_np(pb, gts)
    used = np.zeros(len(gts), bool)
    matched = np.full(len(pb), -1)
    for i in range(len(pb)):
        cand = np.where(~used & (iou[i] >= iou_thr))[0] if len(gts) else []
        if len(cand):
            j = cand[np.argmax(iou[i, cand])]
            used[j] = True
            matched[i] = j
    return pb, ps, matched


def match_in_band(preds, gts, lo, hi, iou_thr=0.5):
    """COCO-style area ranges, by label height: labels outside [lo, hi) px are ignored, and
    so is a prediction that matches one of them or, unmatched, is itself outside the band.
    Returns (scores, is_tp) of the predictions that count, and #labels in the band."""
    pb, ps, matched = greedy_match(preds, gts, iou_thr)
    gh = gts[:, 3] - gts[:, 1]
    band = (gh >= lo) & (gh < hi)
    hit = matched >= 0
    tp = np.zeros(len(pb), bool)
    tp[hit] = band[matched[hit]]
    ph = pb[:, 3] - pb[:, 1]
    ignore = np.where(hit, ~tp, ~((ph >= lo) & (ph < hi)))
    return ps[~ignore], tp[~ignore], int(band.sum())
