#!/usr/bin/env python3
"""Parameters and GFLOPs (2 x multiply-accumulates of the convolutions) at 832x832."""
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import IMGSZ, PersonNet  # noqa: E402

stride = int(sys.argv[1]) if len(sys.argv) > 1 else 4  # head stride: 4 (default) or 8
net = PersonNet(head_stride=stride).eval()
macs = [0]


def hook(m, i, o):
    k = m.weight.shape
    macs[0] += o.numel() * k[1] * k[2] * k[3]


for m in net.modules():
    if isinstance(m, torch.nn.Conv2d):
        m.register_forward_hook(hook)
with torch.no_grad():
    net(torch.zeros(1, 3, IMGSZ, IMGSZ))
print(f"head stride {stride}: parameters {sum(p.numel() for p in net.parameters())}, GFLOPs at {IMGSZ}x{IMGSZ}: {2 * macs[0] / 1e9:.3f}")
