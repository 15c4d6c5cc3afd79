#!/usr/bin/env python3
"""PyTorch mirror of mandoline's compositing network (src/learn/model/compose.rs), to
time beside `cargo bench --bench model -- compose_` in the same window with
the same thread count. Layer for layer the same network: the same inputs
(s0, the tiled manipulation, four plane channels and three board-coordinate
channels at every scale), blocks, bottleneck M block, skips, output and
compositing, and the same change-weighted loss. The camera is the paper's
pose; timings do not depend on it.

usage: compose_torch.py train|plan H W WARMUP STEPS THREADS [VARIANT]
  VARIANT: one of benches/model.rs's CPU-step variants (default: `default`,
  the shipped network), e.g. `s2d_narrow_bias`: stem (`s2d` folds each 2x2
  block of pixels into channels, so the first scale runs at half
  resolution), channels, 3x3 convolutions (dense, `separable`,
  `grouped4`) and how m enters (`bias`: a linear map of m added to the
  first convolution's output of the first block and of M, instead of 8
  tiled channels)
  train: one Adam step on batch 16 (change-weighted MSE, weight 10, dilation 2 px)
  plan:  one planning iteration for 10 candidates (forward, loss, gradient
         with respect to the manipulation only)
Prints one JSON line: {"mode", "height", "width", "threads", "median_ms", "params"}.

    python3 -m venv ../torchref && ../torchref/bin/pip install torch==2.9.0 numpy
    ../torchref/bin/python benches/compose_torch.py train 64 128 2 10 2
"""
import json
import math
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

MODE, H, W, WARM, STEPS, THREADS = sys.argv[1], *map(int, sys.argv[2:7])
VARIANT = sys.argv[7] if len(sys.argv) > 7 else "default"
torch.set_num_threads(THREADS)
torch.manual_seed(0)
# name: (space-to-depth stem, channels, conv kind, m as a bias)
VARIANTS = {
    "default": (False, [16, 32, 64, 96], "dense", False),
    "bias": (False, [16, 32, 64, 96], "dense", True),
    "separable": (False, [16, 32, 64, 96], "separable", False),
    "grouped4": (False, [16, 32, 64, 96], "grouped4", False),
    "s2d": (True, [32, 64, 96], "dense", False),
    "s2d_bias": (True, [32, 64, 96], "dense", True),
    "s2d_narrow_bias": (True, [24, 48, 96], "dense", True),
    "s2d_grouped4_bias": (True, [32, 64, 96], "grouped4", True),
    "s2d_separable_bias": (True, [32, 64, 96], "separable", True),
    "s2d4_bias": (True, [32, 64, 96, 128], "dense", True),
}
S2D, CHANNELS, CONV, BIAS = VARIANTS[VARIANT]
FOLD = 4 if S2D else 1
MIN = 0 if BIAS else 8
SLOPE = 0.1
RANGES = torch.tensor([[-0.19, 0.19], [-0.12, 0.12], [0.0, 0.1], [-0.5, 0.5], [-0.1, 0.1],
                       [-1.5708, 1.5708], [-0.02, 0.02], [-0.03, 0.03]])

# The paper's camera in board coordinates (eye 1.15 m in front, 1.15 m up; board top 0.775 m).
T = 0.27
EYE = torch.tensor([0.0, -1.15, 1.15 - 0.775])
FWD = torch.tensor([0.0, math.cos(T), -math.sin(T)])
RIGHT = torch.tensor([1.0, 0.0, 0.0])
UP = torch.linalg.cross(RIGHT, FWD)
TX = math.tan(0.45 / 2)
TY = TX * H / W
u = (2 * (torch.arange(W) + 0.5) / W - 1) * TX
v = (1 - 2 * (torch.arange(H) + 0.5) / H) * TY
RAYS = (FWD[:, None, None] + u[None, None, :] * RIGHT[:, None, None] + v[None, :, None] * UP[:, None, None])[None]


def board_points(s):
    z = s[:, 3:4] * 1.2 + 0.9
    p = EYE[None, :, None, None] + z * RAYS
    return torch.cat([p[:, :2], p[:, 2:].clamp_min(-0.5)], 1)


def plane_features(p, m):
    raw = (m + 1) * 0.5 * (RANGES[:, 1] - RANGES[:, 0]) + RANGES[:, 0]
    roll, yaw = raw[:, 3, None, None, None], raw[:, 5, None, None, None]
    n = [torch.cos(roll) * torch.cos(yaw), torch.cos(roll) * torch.sin(yaw), -torch.sin(roll)]
    d = sum((p[:, i:i + 1] - raw[:, i, None, None, None]) * n[i] for i in range(3))
    side = torch.tanh(d / 0.01)
    near = torch.exp(-(d / 0.006) ** 2)
    return torch.cat([side, near, side * m[:, 6, None, None, None], side * m[:, 7, None, None, None]], 1)


class Block(nn.Module):
    """Two 3x3 convolutions and leaky ReLUs (the first may have stride 2), as
    compose.rs's Block: dense, separable (depthwise 3x3 then 1x1) or with the
    second in 4 groups; with `bias_m`, a linear map of m added to the first
    convolution's output."""

    def __init__(self, i, o, s, bias_m=False):
        super().__init__()
        if CONV == "separable":
            self.first = nn.Sequential(nn.Conv2d(i, i, 3, s, 1, groups=i), nn.Conv2d(i, o, 1))
            self.second = nn.Sequential(nn.Conv2d(o, o, 3, 1, 1, groups=o), nn.Conv2d(o, o, 1))
        else:
            self.first = nn.Conv2d(i, o, 3, s, 1)
            self.second = nn.Conv2d(o, o, 3, 1, 1, groups=4 if CONV == "grouped4" else 1)
        self.bias_m = nn.Linear(8, o) if bias_m else None

    def forward(self, x, m):
        x = self.first(x)
        if self.bias_m is not None:
            x = x + self.bias_m(m)[:, :, None, None]
        return F.leaky_relu(self.second(F.leaky_relu(x, SLOPE)), SLOPE)


class Compose(nn.Module):
    def __init__(self):
        super().__init__()
        extra, c = 7, CHANNELS
        self.enc = nn.ModuleList([Block(FOLD * (4 + extra) + MIN, c[0], 1, BIAS)]
                                 + [Block(c[k - 1], c[k], 2) for k in range(1, len(c))])
        self.m = Block(c[-1] + MIN + extra, c[-1], 1, BIAS)
        self.dec = nn.ModuleList([Block(c[k + 1] + c[k] + (FOLD * extra if k == 0 else extra), c[k], 1)
                                  for k in reversed(range(len(c) - 1))])
        self.out = nn.Conv2d(c[0], FOLD * 5, 3, 1, 1)

    def forward(self, s0, p, m):
        e = torch.cat([plane_features(p, m), p / 0.2], 1)
        if S2D:
            extras = [F.pixel_unshuffle(e, 2)]
            e = F.avg_pool2d(e, 4)
        else:
            extras = [e]
            e = F.avg_pool2d(e, 2)
        for _ in range(len(CHANNELS) - 1):
            extras.append(e)
            e = F.avg_pool2d(e, 2)
        with_m = lambda x: x if BIAS else torch.cat([x, m[:, :, None, None].expand(-1, -1, *x.shape[-2:])], 1)
        x = torch.cat([with_m(F.pixel_unshuffle(s0, 2) if S2D else s0), extras[0]], 1)
        feats = []
        for b in self.enc:
            x = b(x, m)
            feats.append(x)
        n = len(CHANNELS)
        x = x + self.m(torch.cat([with_m(x), extras[n - 1]], 1), m)
        for i, b in enumerate(self.dec):
            k = n - 2 - i
            x = b(torch.cat([F.interpolate(x, scale_factor=2, mode="nearest"), feats[k], extras[k]], 1), m)
        o = self.out(x)
        if S2D:
            o = F.pixel_shuffle(o, 2)
        c, alpha = torch.sigmoid(o[:, :4]), torch.sigmoid(o[:, 4:5] - 2.0)
        return (1 - alpha) * s0 + alpha * c


net = Compose()
params = sum(p.numel() for p in net.parameters())
times = []
if MODE == "train":
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    s0, s1 = torch.rand(16, 4, H, W), torch.rand(16, 4, H, W)
    m = torch.rand(16, 8) * 2 - 1
    for k in range(WARM + STEPS):
        t = time.perf_counter()
        pred = net(s0, board_points(s0), m)
        changed = ((s1 - s0).abs().amax(1, keepdim=True) > 0.02).float()
        w = 1 + 10 * F.max_pool2d(changed, 5, 1, 2)
        loss = (w * (pred - s1) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        loss.item()
        if k >= WARM:
            times.append(time.perf_counter() - t)
elif MODE == "plan":
    for p_ in net.parameters():
        p_.requires_grad_(False)
    s0, goal = torch.rand(1, 4, H, W), torch.rand(10, 4, H, W)
    s0r = s0.expand(10, -1, -1, -1)
    p = board_points(s0r)
    m = torch.rand(10, 8) * 2 - 1
    for k in range(WARM + STEPS):
        t = time.perf_counter()
        m = m.detach().requires_grad_(True)
        per = ((net(s0r, p, m) - goal) ** 2).flatten(1).mean(1)
        per.sum().backward()
        m = m - 0.1 * m.grad
        per.tolist()
        if k >= WARM:
            times.append(time.perf_counter() - t)
else:
    sys.exit(f"unknown mode {MODE!r}: train or plan")
print(json.dumps({"mode": MODE, "variant": VARIANT, "height": H, "width": W, "threads": THREADS,
                  "median_ms": round(1e3 * statistics.median(times), 1), "params": params}))
