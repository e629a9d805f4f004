#!/usr/bin/env python3
"""Parameters and GFLOPs (2 x multiply-accumulates of the convolutions) at 832x832.

    flops.py                                  # the original widths, head stride 4
    flops.py 8                                # the earlier stride-8 model
    flops.py --widths 8,16,64,128 --c-p2 32   # the widened (stage 4) model
"""
import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import C_P2, IMGSZ, PersonNet, parse_widths  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("stride", nargs="?", type=int, default=4, choices=[4, 8], help="head stride")
ap.add_argument("--widths", default=None, help="as train.py --widths (default 8,16,40,80)")
ap.add_argument("--c-p2", type=int, default=C_P2, help="as train.py --c-p2")
a = ap.parse_args()
widths = parse_widths(a.widths)
net = PersonNet(w=widths, head_stride=a.stride, c_p2=a.c_p2).eval()
macs = [0]


def hook(m, i, o):
    k = m.weight.shape
    macs[0] += o.numel() * k[1] * k[2] * k[3]


for m in net.modules():
    if isinstance(m, torch.nn.Conv2d):
        m.register_forward_hook(hook)
with torch.no_grad():
    net(torch.zeros(1, 3, IMGSZ, IMGSZ))
print(f"head stride {a.stride}, widths {widths} + {a.c_p2}: parameters {sum(p.numel() for p in net.parameters())}, "
      f"GFLOPs at {IMGSZ}x{IMGSZ}: {2 * macs[0] / 1e9:.3f}")
