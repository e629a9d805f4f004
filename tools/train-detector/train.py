#!/usr/bin/env python3
"""Trains the bundled one-class person detector, on CUDA when torch sees a GPU, else on the CPU
(--device to force one).

    .venv-train/bin/python tools/train-detector/train.py --data target/train-data \
        --out target/train-run --minutes 35

Data: the detector's images of DIR/train/scene*/ (each scene's grid/ where it has one, else
its mosaic/), letterboxed exactly as the Rust service does (a 1280x720 mosaic -> 832x468,
centred in 832x832, pad 114) and cached once as uint8 numpy arrays under OUT/cache. The last --val-scenes scenes are held back for model
selection (the plaza test set is never read here). Training samples are random crops
(--crop, default 256) of the padded 832 canvas at the 832 scale, so people have the size
they have at inference; 3 in 4 crops are centred near a random person.

Assignment: each person is assigned the (up to 4) head-stride cells whose centres lie within
one stride of its box centre in x and y; a cell claimed by two people goes to the nearer.
Loss: varifocal BCE on the class score (target = IoU of the predicted box for assigned
cells, 0 elsewhere; normalised by the target sum) + 5 * (1 - CIoU) over assigned cells.
AdamW, cosine learning rate over the time budget, weight EMA; a checkpoint after every
epoch, best.pt by validation AP@0.5.
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (C_P2, IMGSZ, PAD, PersonNet, build_cache, ckpt_net, decode_raw, full_input,  # noqa: E402
                    load_onnx_weights, match, average_precision, onnx_widths, parse_widths, postprocess, widen)
from make_data import parse_scene_ranges  # noqa: E402


def ciou(p, g, eps=1e-7):
    """p, g: [n, 4] x1 y1 x2 y2 -> (iou, ciou)."""
    pw, ph = (p[:, 2] - p[:, 0]).clamp(min=eps), (p[:, 3] - p[:, 1]).clamp(min=eps)
    gw, gh = (g[:, 2] - g[:, 0]).clamp(min=eps), (g[:, 3] - g[:, 1]).clamp(min=eps)
    iw = (torch.min(p[:, 2], g[:, 2]) - torch.max(p[:, 0], g[:, 0])).clamp(min=0)
    ih = (torch.min(p[:, 3], g[:, 3]) - torch.max(p[:, 1], g[:, 1])).clamp(min=0)
    inter = iw * ih
    union = pw * ph + gw * gh - inter + eps
    iou = inter / union
    cw = torch.max(p[:, 2], g[:, 2]) - torch.min(p[:, 0], g[:, 0])
    ch = torch.max(p[:, 3], g[:, 3]) - torch.min(p[:, 1], g[:, 1])
    c2 = cw ** 2 + ch ** 2 + eps
    rho2 = ((p[:, 0] + p[:, 2] - g[:, 0] - g[:, 2]) ** 2 + (p[:, 1] + p[:, 3] - g[:, 1] - g[:, 3]) ** 2) / 4
    v = (4 / math.pi ** 2) * (torch.atan(gw / gh) - torch.atan(pw / ph)) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou, iou - (rho2 / c2 + v * alpha)


def assign(gts, H, W, stride):
    """gts: list (per image) of [n, 4] tensors -> (batch idx, cell idx, gt boxes) of positives."""
    bi, ci, gb = [], [], []
    for b, g in enumerate(gts):
        if len(g) == 0:
            continue
        cx, cy = (g[:, 0] + g[:, 2]) / 2 / stride, (g[:, 1] + g[:, 3]) / 2 / stride
        gx0, gy0 = torch.floor(cx - 0.5), torch.floor(cy - 0.5)
        cells, dist, owner = [], [], []
        for ox in (0, 1):
            for oy in (0, 1):
                x, y = gx0 + ox, gy0 + oy
                ok = (x >= 0) & (x < W) & (y >= 0) & (y < H)
                d = (x + 0.5 - cx) ** 2 + (y + 0.5 - cy) ** 2
                idx = (y * W + x).long()
                cells.append(idx[ok]); dist.append(d[ok]); owner.append(torch.nonzero(ok)[:, 0])
        cells, dist, owner = torch.cat(cells), torch.cat(dist), torch.cat(owner)
        # nearest owner wins a shared cell
        order = torch.argsort(dist)
        cells, owner = cells[order], owner[order]
        seen, keep = set(), []
        for k, c in enumerate(cells.tolist()):
            if c not in seen:
                seen.add(c)
                keep.append(k)
        keep = torch.tensor(keep, dtype=torch.long, device=cells.device)
        bi.append(torch.full((len(keep),), b, dtype=torch.long, device=cells.device))
        ci.append(cells[keep])
        gb.append(g[owner[keep]])
    if not bi:
        return None
    return torch.cat(bi), torch.cat(ci), torch.cat(gb)


def loss_fn(raw, gts, stride):
    B, _, H, W = raw.shape
    boxes, logits = decode_raw(raw, stride)  # [B, 4, A] cxcywh, [B, A]
    target = torch.zeros_like(logits)
    a = assign(gts, H, W, stride)
    lbox = raw.new_zeros(())
    npos = 0
    if a is not None:
        bi, ci, gb = a
        pb = boxes[bi, :, ci]
        pxy = torch.cat([pb[:, :2] - pb[:, 2:] / 2, pb[:, :2] + pb[:, 2:] / 2], 1)
        iou, ci_ = ciou(pxy, gb)
        lbox = (1.0 - ci_).mean()
        target[bi, ci] = iou.detach().clamp(min=0.0).to(target.dtype)
        npos = len(bi)
    p = logits.sigmoid()
    pos = target > 0
    weight = torch.where(pos, target, 0.75 * p.detach().pow(2.0))
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none")
    lcls = (bce * weight).sum() / max(target.sum().item(), 1.0)
    return lcls + 5.0 * lbox, lcls.detach(), lbox.detach(), npos


class Sampler:
    def __init__(self, imgs, boxes, index, ids, crop, rng):
        self.imgs, self.boxes, self.index, self.ids, self.crop, self.rng = imgs, boxes, index, ids, crop, rng

    def sample(self, i):
        rng, c = self.rng, self.crop
        b = self.boxes[self.index[i]:self.index[i + 1]]
        if len(b) and rng.random() < 0.75:
            g = b[rng.integers(len(b))]
            cx, cy = (g[0] + g[2]) / 2, (g[1] + g[3]) / 2
            x0 = int(np.clip(cx - rng.uniform(0.1, 0.9) * c, 0, IMGSZ - c))
            y0 = int(np.clip(cy - rng.uniform(0.1, 0.9) * c, 0, IMGSZ - c))
        else:
            x0, y0 = int(rng.integers(0, IMGSZ - c + 1)), int(rng.integers(0, IMGSZ - c + 1))
        out = np.full((c, c, 3), PAD, np.uint8)
        # overlap of the crop with the image's content (centred in the 832 canvas)
        img = self.imgs[i]
        nh, nw = img.shape[:2]
        y0c, x0c = (IMGSZ - nh) // 2, (IMGSZ - nw) // 2
        sy0, sy1 = max(y0, y0c), min(y0 + c, y0c + nh)
        sx0, sx1 = max(x0, x0c), min(x0 + c, x0c + nw)
        if sy1 > sy0 and sx1 > sx0:
            out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = img[sy0 - y0c:sy1 - y0c, sx0 - x0c:sx1 - x0c]
        bb = b - np.array([x0, y0, x0, y0], np.float32)
        # keep boxes whose centre is inside the crop, clipped to it
        ctr = (bb[:, :2] + bb[:, 2:]) / 2
        ok = (ctr[:, 0] >= 0) & (ctr[:, 0] < c) & (ctr[:, 1] >= 0) & (ctr[:, 1] < c)
        bb = np.clip(bb[ok], 0, c)
        if rng.random() < 0.5:
            out = out[:, ::-1]
            bb = np.stack([c - bb[:, 2], bb[:, 1], c - bb[:, 0], bb[:, 3]], 1) if len(bb) else bb
        return out, bb

    def batch(self, ids):
        xs, gs = [], []
        for i in ids:
            x, g = self.sample(int(i))
            xs.append(x)
            gs.append(torch.from_numpy(np.ascontiguousarray(g, dtype=np.float32)).reshape(-1, 4))
        x = torch.from_numpy(np.stack(xs)).permute(0, 3, 1, 2).float().div_(255.0)
        # photometric jitter: per-image gain, contrast and per-channel tint; and, so that the
        # detector does not learn the training grounds' colours (the held-out ground is
        # unseen), a random channel order for half the crops and grey for one in eight
        n = len(ids)
        gain = torch.from_numpy(self.rng.uniform(0.75, 1.25, (n, 1, 1, 1)).astype(np.float32))
        tint = torch.from_numpy(self.rng.uniform(0.92, 1.08, (n, 3, 1, 1)).astype(np.float32))
        contrast = torch.from_numpy(self.rng.uniform(0.7, 1.3, (n, 1, 1, 1)).astype(np.float32))
        mean = x.mean((1, 2, 3), keepdim=True)
        x = ((x - mean) * contrast + mean) * gain * tint
        for j in range(n):
            r = self.rng.random()
            if r < 0.5:
                x[j] = x[j, torch.from_numpy(self.rng.permutation(3))]
            elif r < 0.625:
                x[j] = x[j].mean(0, keepdim=True).expand(3, -1, -1)
        x = x.clamp_(0, 1)
        return x.contiguous(memory_format=torch.channels_last), gs


def pick_device(want):
    """`auto`: CUDA device 0 when torch sees one, else the CPU."""
    if want == "auto":
        want = "cuda" if torch.cuda.is_available() else "cpu"
    if want.startswith("cuda") and not torch.cuda.is_available():
        sys.exit(f"error: --device {want}: torch {torch.__version__} sees no CUDA device")
    return torch.device(want)


@torch.no_grad()
def evaluate_torch(net, imgs, boxes, index, ids, conf=0.001):
    net.eval()
    dev = next(net.parameters()).device
    scores, tps, ngt = [], [], 0
    for i in ids:
        x = torch.from_numpy(full_input(np.asarray(imgs[i]))).permute(2, 0, 1)[None].float().div_(255.0)
        x = x.to(dev).contiguous(memory_format=torch.channels_last)
        bx, lg = decode_raw(net(x), net.stride)
        out = torch.cat([bx, lg.sigmoid()[:, None]], 1)[0].cpu().numpy()
        s, tp, n = match(postprocess(out, conf=conf), boxes[index[i]:index[i + 1]])
        scores.append(s); tps.append(tp); ngt += n
    s, tp = np.concatenate(scores), np.concatenate(tps)
    ap = average_precision(s, tp, ngt)
    m = s >= 0.25
    rec = tp[m].sum() / max(ngt, 1)
    prec = tp[m].sum() / max(m.sum(), 1)
    return ap, float(prec), float(rec)


def widen_checked(src, net, calib, seed):
    """Widens src into net, after checking on the calibration batch that the widening without
    its symmetry-breaking noise computes src's function (a wrong channel map would not)."""
    import copy

    src.eval()
    exact = copy.deepcopy(net).eval()
    widen(src, exact, noise=0.0, seed=seed)
    with torch.no_grad():
        ref, got = src(calib), exact(calib)
    diff = float((ref - got).abs().max())
    assert diff < 1e-3 * max(1.0, float(ref.abs().max())), f"widening changed the function: max diff {diff}"
    widen(src, net, seed=seed)
    with torch.no_grad():
        noisy = float((net.eval()(calib) - ref).abs().max())
    print(f"widening check: max |diff| {diff:.1e} exact, {noisy:.1e} with the symmetry-breaking noise", flush=True)


class EMA:
    def __init__(self, net, decay=0.999):
        import copy
        self.m = copy.deepcopy(net).eval()
        self.decay, self.n = decay, 0
        for p in self.m.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, net):
        self.n += 1
        d = self.decay * (1 - math.exp(-self.n / 500.0))
        msd = net.state_dict()
        for k, v in self.m.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
            else:
                v.copy_(msd[k])


def keep_checkpoint(ck: dict, rec: dict, path: str) -> None:
    """Writes the run's checkpoint to `path` (atomically; the machine's paths left out of its
    arguments) and appends the epoch to the history beside it, stamped with the time."""
    import datetime as dt
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    keep = dict(ck, args={k: v for k, v in ck["args"].items() if not str(v).startswith("/")})
    torch.save(keep, path + ".tmp")
    os.replace(path + ".tmp", path)
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    with open(os.path.join(os.path.dirname(path) or ".", "history.jsonl"), "a") as f:
        f.write(json.dumps(dict(rec, utc=stamp)) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="target/train-data")
    ap.add_argument("--out", default="target/train-run")
    ap.add_argument("--minutes", type=float, default=35.0, help="training wall-time budget")
    ap.add_argument("--until", default=None, help="UTC HH:MM at which training stops (overrides --minutes)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--val-scenes", type=int, default=6, help="validation: the last N training scenes")
    ap.add_argument("--val-scene-ids", default=None,
                    help="validation scenes instead, e.g. 994-999,1594-1599 (the last of each ground mix)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--device", default="auto", help="auto (CUDA when present, else cpu), cpu, cuda, cuda:N")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true",
                    help="go on from OUT/last.pt, or where it is missing (a fresh machine) from --checkpoint")
    ap.add_argument("--checkpoint", default="models/training/person-832.pt",
                    help="our own model's kept checkpoint (weights, optimiser, epoch; committed, small): "
                         "written after every epoch, so that CPU runs add up over sessions; its "
                         "history.jsonl beside it gets every epoch of every run ('' = keep none)")
    ap.add_argument("--head-stride", type=int, default=4, choices=[4, 8])
    ap.add_argument("--init-ckpt", default=None,
                    help="fine-tune: start from the EMA weights of a checkpoint of the same architecture "
                         "(e.g. an earlier run's best.pt)")
    ap.add_argument("--init-onnx", default=None,
                    help="warm start the layers it has from an exported model (e.g. models/person-832.onnx)")
    ap.add_argument("--widths", default=None,
                    help="channels of stem 1, stem 2 (stride 4), P3, P4 (default 8,16,40,80); with a narrower "
                         "--init-onnx or --init-ckpt the start is widened function-preservingly (Net2WiderNet)")
    ap.add_argument("--c-p2", type=int, default=None, help="channels of the stride-4 head (default 24)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    dev = pick_device(a.device)
    print(f"device: {dev}" + (f" ({torch.cuda.get_device_name(dev)})" if dev.type == "cuda" else
                              f" ({a.threads} threads)"), flush=True)
    rng = np.random.default_rng(a.seed)
    os.makedirs(a.out, exist_ok=True)

    t0 = time.time()
    imgs, boxes, index = build_cache(a.data, "train", os.path.join(a.out, "cache", "train"))
    from common import mosaic_files
    files = mosaic_files(a.data, "train")
    scene = np.array([f[0].split("/scene")[1][:4] for f in files])
    val_scenes = sorted(set(scene))[-a.val_scenes:]
    if a.val_scene_ids:
        val_scenes = [f"{i:04d}" for i in parse_scene_ranges(a.val_scene_ids)]
    is_val = np.isin(scene, val_scenes)
    tr_ids, va_ids = np.where(~is_val)[0], np.where(is_val)[0]
    ntr = int(index[tr_ids + 1].sum() - index[tr_ids].sum())
    nva = int(index[va_ids + 1].sum() - index[va_ids].sum())
    print(f"cache ready in {time.time() - t0:.0f}s: train {len(tr_ids)} mosaics / {ntr} boxes, "
          f"val {len(va_ids)} mosaics / {nva} boxes", flush=True)

    widths, c_p2 = parse_widths(a.widths), a.c_p2 or C_P2
    net = PersonNet(w=widths, head_stride=a.head_stride, c_p2=c_p2)
    sampler = Sampler(imgs, boxes, index, tr_ids, a.crop, rng)
    if a.init_onnx and not a.resume:
        calib, _ = sampler.batch(rng.choice(tr_ids, 32))
        # a narrower stride-4 model is loaded whole and widened; any other loads the layers it shares
        found = onnx_widths(a.init_onnx) if a.head_stride == 4 else None
        ow, oc = found or (widths, c_p2)
        src = net if (ow, oc) == (widths, c_p2) else PersonNet(w=ow, head_stride=4, c_p2=oc)
        loaded = load_onnx_weights(src, a.init_onnx, calib=calib.contiguous())
        print(f"warm start from {a.init_onnx}: {len(loaded)} convolutions", flush=True)
        if src is not net:
            widen_checked(src, net, calib, a.seed)
            print(f"widened {ow} + {oc} -> {widths} + {c_p2} (Net2WiderNet)", flush=True)
    if a.init_ckpt and not a.resume:
        ck = torch.load(a.init_ckpt, map_location="cpu", weights_only=False)
        src = ckpt_net(ck)
        src.load_state_dict(ck["ema"])
        shapes = {k: v.shape for k, v in net.state_dict().items()}
        if all(shapes.get(k) == v.shape for k, v in ck["ema"].items()):
            net.load_state_dict(ck["ema"])
        else:
            calib, _ = sampler.batch(rng.choice(tr_ids, 8))
            widen_checked(src, net, calib, a.seed)
            print("widened the checkpoint (Net2WiderNet)", flush=True)
        print(f"fine-tuning from {a.init_ckpt}", flush=True)
    net = net.to(dev, memory_format=torch.channels_last)
    ema = EMA(net)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=5e-4)
    start_epoch, best = 0, -1.0
    last = os.path.join(a.out, "last.pt")
    src = last if os.path.exists(last) else a.checkpoint
    if a.resume and src and os.path.exists(src):
        print(f"resuming from {src}", flush=True)
        ck = torch.load(src, map_location=dev, weights_only=False)
        net.load_state_dict(ck["model"]); ema.m.load_state_dict(ck["ema"]); opt.load_state_dict(ck["opt"])
        start_epoch, best, ema.n = ck["epoch"] + 1, ck["best"], ck["ema_n"]
    budget = a.minutes * 60.0
    t_start = time.time()
    if a.until:
        import datetime as dt
        now = dt.datetime.now(dt.timezone.utc)
        hh, mm = (int(v) for v in a.until.split(":"))
        end = now.replace(hour=hh, minute=mm, second=0, microsecond=0)
        budget = max(60.0, (end - now).total_seconds())
    print(f"training budget {budget / 60:.1f} min", flush=True)
    steps_per_epoch = max(1, len(tr_ids) // a.batch)
    hist = []
    epoch = start_epoch
    warm = 300
    step = 0
    while True:
        net.train()
        perm = rng.permutation(tr_ids)
        tl = tc = tb = 0.0
        te = time.time()
        for k in range(steps_per_epoch):
            frac = (time.time() - t_start) / budget
            if frac >= 1.0:
                break
            lr = a.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))
            if step < warm:
                lr *= (step + 1) / warm
            for g in opt.param_groups:
                g["lr"] = lr
            x, gs = sampler.batch(perm[k * a.batch:(k + 1) * a.batch])
            if dev.type != "cpu":
                x, gs = x.to(dev, non_blocking=True), [g.to(dev, non_blocking=True) for g in gs]
            loss, lc, lb, npos = loss_fn(net(x), gs, net.stride)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
            ema.update(net)
            step += 1
            tl += loss.item(); tc += lc.item(); tb += lb.item()
            if step % 20 == 0:
                print(f"  step {step} lr {lr:.2e} loss {loss.item():.3f} cls {lc.item():.3f} box {lb.item():.3f} "
                      f"pos {npos} {(time.time() - te) / (k + 1):.2f}s/it", flush=True)
        n = k + 1
        vap, vp, vr = evaluate_torch(ema.m, imgs, boxes, index, va_ids)
        rec = dict(epoch=epoch, steps=step, loss=tl / n, cls=tc / n, box=tb / n, val_ap50=vap, val_p=vp, val_r=vr,
                   minutes=(time.time() - t_start) / 60)
        hist.append(rec)
        print(json.dumps(rec), flush=True)
        ck = dict(model=net.state_dict(), ema=ema.m.state_dict(), opt=opt.state_dict(), epoch=epoch, best=max(best, vap),
                  ema_n=ema.n, args=vars(a))
        torch.save(ck, last + ".tmp"); os.replace(last + ".tmp", last)
        if a.checkpoint:
            keep_checkpoint(ck, rec, a.checkpoint)
        if vap > best:
            best = vap
            torch.save(dict(ema=ema.m.state_dict(), epoch=epoch, val=rec, args=vars(a)), os.path.join(a.out, "best.pt"))
        with open(os.path.join(a.out, "history.jsonl"), "a") as f:
            f.write(json.dumps(rec) + "\n")
        epoch += 1
        if time.time() - t_start >= budget:
            break
    print(f"done: best val AP@0.5 {best:.4f}", flush=True)


if __name__ == "__main__":
    main()
