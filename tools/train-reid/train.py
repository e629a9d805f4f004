#!/usr/bin/env python3
"""Trains the small re-identification CNN on simulator crops (make_crops.py) and exports it
to ONNX: input `crops` [N,3,64,32] float RGB in 0..1, output `embeddings` [N,128], unit
length (the ImageNet-style normalisation and the L2 normalisation are inside the graph).

Loss: identity classification through a cosine classifier (normalised softmax, scale 16,
margin 0.2) plus batch-hard triplet (margin 0.3) on P identities x K crops per batch.
Augmentation: horizontal flip, brightness/contrast jitter, small shifts (random crops of a
padded image). CPU, bounded by --minutes.

    nice -n 10 target/venv-reid/bin/python tools/train-reid/train.py \
        --crops target/reid/crops --out target/reid/small --minutes 20
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(__file__))
import common  # noqa: E402

DIM = 128
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def block(i, o, stride=1):
    return nn.Sequential(
        nn.Conv2d(i, o, 3, stride, 1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True)
    )


class ReidNet(nn.Module):
    """~0.6 M parameters: 64x32 -> 32x16 -> 16x8 -> 8x4, global average pool, 128-d."""

    def __init__(self, classes):
        super().__init__()
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))
        self.features = nn.Sequential(
            block(3, 32), block(32, 32, 2),
            block(32, 64), block(64, 64, 2),
            block(64, 128), block(128, 128, 2),
            block(128, 256),
        )
        self.fc = nn.Linear(256, DIM, bias=False)
        self.bn = nn.BatchNorm1d(DIM)
        self.classifier = nn.Parameter(torch.randn(classes, DIM) * 0.01)

    def embed(self, x):
        x = (x - self.mean) / self.std
        x = self.features(x)
        x = x.mean(dim=(2, 3))
        return self.bn(self.fc(x))

    def forward(self, x):
        return F.normalize(self.embed(x), dim=1)


def batch_hard_triplet(emb, labels, margin):
    d = torch.cdist(emb, emb)
    same = labels[:, None] == labels[None, :]
    hardest_pos = (d * same).max(dim=1).values
    hardest_neg = (d + same * 1e3).min(dim=1).values
    return F.relu(hardest_pos - hardest_neg + margin).mean()


def augment(x, rng):
    n = x.shape[0]
    flip = torch.from_numpy(rng.random(n) < 0.5)
    x = torch.where(flip[:, None, None, None], x.flip(3), x)
    b = torch.from_numpy(rng.uniform(0.7, 1.3, (n, 1, 1, 1)).astype(np.float32))
    c = torch.from_numpy(rng.uniform(-0.1, 0.1, (n, 1, 1, 1)).astype(np.float32))
    x = (x * b + c).clamp(0, 1)
    pad = F.pad(x, (2, 2, 4, 4), mode="replicate")
    dy, dx = rng.integers(0, 9), rng.integers(0, 5)
    return pad[:, :, dy : dy + x.shape[2], dx : dx + x.shape[3]]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--crops", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--p", type=int, default=32)
    ap.add_argument("--k", type=int, default=4)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=16)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)

    tr = common.load(os.path.join(a.crops, "train.npz"))
    te = common.load(os.path.join(a.crops, "test.npz"))
    uniq, labels = np.unique(tr["ids"], return_inverse=True)
    by_id = [np.nonzero(labels == i)[0] for i in range(len(uniq))]
    usable = np.array([i for i, v in enumerate(by_id) if len(v) >= 2])
    x_all = torch.from_numpy(common.to_input(tr["crops"]))
    print(f"train: {len(labels)} crops, {len(uniq)} identities ({len(usable)} with 2+ crops)")

    net = ReidNet(len(uniq))
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=5e-4)
    steps_per_epoch = max(1, len(usable) // a.p)
    deadline = time.monotonic() + a.minutes * 60
    t0 = time.monotonic()
    step, epoch, log = 0, 0, []
    while time.monotonic() < deadline:
        perm = rng.permutation(usable)
        net.train()
        losses = []
        for b in range(steps_per_epoch):
            if time.monotonic() >= deadline:
                break
            # cosine schedule over the time budget
            frac = (time.monotonic() - t0) / (a.minutes * 60)
            for g in opt.param_groups:
                g["lr"] = a.lr * 0.5 * (1 + np.cos(np.pi * min(frac, 1.0)))
            ids = perm[b * a.p : (b + 1) * a.p]
            idx = np.concatenate([rng.choice(by_id[i], a.k, replace=len(by_id[i]) < a.k) for i in ids])
            x = augment(x_all[idx], rng)
            y = torch.from_numpy(labels[idx])
            e = net.embed(x)
            en = F.normalize(e, dim=1)
            logits = en @ F.normalize(net.classifier, dim=1).T
            logits = 16.0 * (logits - 0.2 * F.one_hot(y, logits.shape[1]))
            loss = F.cross_entropy(logits, y) + batch_hard_triplet(en, y, 0.3)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            step += 1
        epoch += 1
        net.eval()
        with torch.no_grad():
            # a fifth of the held-out scenes while training; all of them once at the end
            last = time.monotonic() >= deadline
            sub = np.ones(len(te["ids"]), bool) if last else te["scenes"] % 5 == 0
            crops = te["crops"][sub]
            emb = torch.cat([net(torch.from_numpy(common.to_input(crops[i : i + 512])))
                             for i in range(0, len(crops), 512)]).numpy()
        m = common.evaluate(emb, {k: v[sub] for k, v in te.items()})
        row = {"epoch": epoch, "held_out": "all" if last else "fifth", "step": step, "loss": float(np.mean(losses)) if losses else None,
               "minutes": (time.monotonic() - t0) / 60, **m}
        log.append(row)
        print(json.dumps(row), flush=True)

    os.makedirs(a.out, exist_ok=True)
    torch.save(net.state_dict(), os.path.join(a.out, "reid-small.pt"))
    with open(os.path.join(a.out, "train-log.json"), "w") as f:
        json.dump(log, f, indent=1)
    export(net, os.path.join(a.out, "reid-small.onnx"))
    return 0


class Export(nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, crops):
        return self.net(crops)


def export(net, path):
    net.eval()
    dummy = torch.rand(2, 3, 64, 32)
    torch.onnx.export(
        Export(net), (dummy,), path, input_names=["crops"], output_names=["embeddings"],
        dynamic_axes={"crops": {0: "n"}, "embeddings": {0: "n"}}, opset_version=17, dynamo=False,
    )
    print(f"wrote {path} ({os.path.getsize(path) / 1e6:.2f} MB)")


if __name__ == "__main__":
    sys.exit(main())
