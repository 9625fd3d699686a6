#!/usr/bin/env python3
"""Whole-frame person detector for 640x512 thermal frames (issue 19), CenterNet-style.

Backbone: the ImageNet-pretrained EfficientNet-Lite0 of finetune.py (gray stem = the summed RGB
filters, inputs scaled to [-1, 1]), cut after the first block of the stride-16, 112-channel
stage (blocks 0-8 of 16: the rest of that stage, the stride-32 stages and the 1280 head are
dropped). FPN-lite neck: the stride-16 features (block 8, 112 ch) are projected to 64 channels,
upsampled x2 (nearest) and added to the projected stride-8 features (block 4, 40 ch), then two
depthwise-separable 3x3 convolutions; that map is reduced to 32 channels, upsampled x2 and added
to the projected stride-4 features (block 2, 24 ch), then one more separable convolution. Heads
at stride 4 (128x160 cells for a 640x512 frame; at stride 8, 20 % of the val persons have
another person in a neighbouring cell, which a 3x3 peak rule would suppress; at stride 4, 1 %):
person centre heatmap (sigmoid), box size (w, h in input pixels), sub-cell offset (x, y in cells).

Training (detect/train only): random square crops (224x224 for the shipped model) (half of them around a random person), scale
jitter 0.8-1.25, flips, quarter turns, gain/offset/gamma jitter; penalty-reduced focal loss on
Gaussian centre targets (CenterNet), L1 on log size and on offset at the centres; DontCare boxes
are ignored by the heatmap loss. Evaluation on WHOLE detect/val frames: peaks by 3x3 max-pool,
top-K, boxes from size + offset; person AP50, frame-level ROC, calibration, score histograms.

Usage (from the repository root; the two seeds run side by side, one thread each):
    training/.venv/bin/python training/detect.py --selftest
    nice -n 19 training/.venv/bin/python training/detect.py train --seed 0 --epochs 36 --crop 224 --threads 1 &
    nice -n 19 training/.venv/bin/python training/detect.py train --seed 1 --epochs 36 --crop 224 --threads 1 &
    wait
    nice -n 19 training/.venv/bin/python training/detect.py export      # best seed -> ONNX + card
    training/.venv/bin/python training/detect.py reference              # only the reference file again
Writes training/logs/sar_detect.json (every seed), training/logs/sar_detect.log (console),
models/sar_detect.onnx, models/sar_detect.json, training/logs/sar_detect_reference.json.
Weights of every seed are kept in training/cache/ (git-ignored) until export. Training saves a checkpoint
after every epoch (training/cache/sar_detect_seed<N>.ckpt, RNG states included); the same train command
started again resumes from it, so a run cut off by the end of a session loses at most one epoch.
The shipped model (seed 0 of the commands above) took 126-162 s of CPU per epoch on one thread
of the 2-vCPU machine, about 88 CPU-minutes for the 36 epochs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import ATTRIBUTION, CACHE, DATA, LOGS, MODELS, REPO  # noqa: E402
from finetune import BACKBONE, MEAN, STD, build  # noqa: E402

NAME = "sar_detect"
RUN = NAME  # log / cache prefix; "sar_detect_smoke" for --limit runs
STRIDE = 4
FRAME_H, FRAME_W = 512, 640
CLASSES = ["Person", "Car", "Bicycle", "OtherVehicle", "DontCare"]
PERSON, DONTCARE = 0, 4
LAST_BLOCK = 8  # blocks 0..8 of Lite0: stride-8 output after block 4 (40 ch), stride-16 after block 8 (112 ch)
S8_BLOCK = 4
S4_BLOCK = 2  # stride-4 output after block 2 (24 ch)
TOPK = 50
THRESHOLDS = sorted(
    {round(float(t), 3) for t in np.concatenate([np.linspace(0.05, 0.95, 19), [0.01, 0.02, 0.03, 0.04, 0.96, 0.97, 0.98, 0.99, 0.995]])}
)


# ---------------------------------------------------------------- model


def sep_conv(c: int) -> nn.Sequential:
    """Depthwise 3x3 + pointwise 1x1, batch norm, ReLU."""
    return nn.Sequential(
        nn.Conv2d(c, c, 3, padding=1, groups=c, bias=False),
        nn.BatchNorm2d(c),
        nn.ReLU(inplace=True),
        nn.Conv2d(c, c, 1, bias=False),
        nn.BatchNorm2d(c),
        nn.ReLU(inplace=True),
    )


class Detector(nn.Module):
    """Input: `frame` [N, 1, H, W] float32 raw pixel values 0..255 (the [-1, 1] scaling is inside).
    Outputs: heatmap [N, 1, H/8, W/8] (sigmoid), size [N, 2, H/8, W/8] (w, h in input pixels),
    offset [N, 2, H/8, W/8] (x, y of the centre inside its cell, in cells)."""

    def __init__(self, width: int = 64, width4: int = 32):
        super().__init__()
        # finetune.build gives the pretrained Lite0 with the gray stem; its static "same" padding
        # is built for 256x256 and is identical for every input whose sides are multiples of 32.
        net = build(dict(size=256, channels=1), 1)
        self.stem = net._conv_stem
        self.bn0 = net._bn0
        self.act = net._swish  # ReLU6 (checked by build)
        self.blocks = nn.ModuleList(net._blocks[: LAST_BLOCK + 1])
        self.n_blocks_full = len(net._blocks)
        self.drop_connect = net._global_params.drop_connect_rate or 0.0
        c4 = net._blocks[S4_BLOCK]._block_args.output_filters
        c8 = net._blocks[S8_BLOCK]._block_args.output_filters
        c16 = net._blocks[LAST_BLOCK]._block_args.output_filters
        self.lat8 = nn.Sequential(nn.Conv2d(c8, width, 1, bias=False), nn.BatchNorm2d(width))
        self.lat16 = nn.Sequential(nn.Conv2d(c16, width, 1, bias=False), nn.BatchNorm2d(width))
        self.neck = nn.Sequential(sep_conv(width), sep_conv(width))
        # stride 4: the stride-8 map reduced to width4, upsampled, plus the stride-4 features
        self.lat4 = nn.Sequential(nn.Conv2d(c4, width4, 1, bias=False), nn.BatchNorm2d(width4))
        self.red8 = nn.Sequential(nn.Conv2d(width, width4, 1, bias=False), nn.BatchNorm2d(width4))
        self.neck4 = sep_conv(width4)
        self.hm = nn.Sequential(sep_conv(width4), nn.Conv2d(width4, 1, 1))
        self.reg = nn.Sequential(sep_conv(width4), nn.Conv2d(width4, 4, 1))  # log-size (2) + offset (2)
        nn.init.constant_(self.hm[-1].bias, -4.6)  # prior 0.01: almost every cell is background
        nn.init.normal_(self.hm[-1].weight, std=0.01)
        nn.init.zeros_(self.reg[-1].bias)
        nn.init.normal_(self.reg[-1].weight, std=0.01)

    def new_parameters(self):
        mods = (self.lat4, self.lat8, self.lat16, self.neck, self.red8, self.neck4, self.hm, self.reg)
        return [p for m in mods for p in m.parameters()]

    def raw(self, frame: torch.Tensor):
        """Heatmap logits and the regression map (stride 4), from raw pixels 0..255."""
        x = (frame / 255.0 - MEAN) / STD
        x = self.act(self.bn0(self.stem(x)))
        f4 = f8 = None
        for idx, block in enumerate(self.blocks):
            rate = self.drop_connect * idx / self.n_blocks_full if self.drop_connect else None
            x = block(x, drop_connect_rate=rate)
            if idx == S4_BLOCK:
                f4 = x
            if idx == S8_BLOCK:
                f8 = x
        p = self.lat8(f8) + F.interpolate(self.lat16(x), scale_factor=2.0, mode="nearest")
        p = self.neck(F.relu(p))
        q = self.lat4(f4) + F.interpolate(self.red8(p), scale_factor=2.0, mode="nearest")
        q = self.neck4(F.relu(q))
        return self.hm(q), self.reg(q)

    def forward(self, frame: torch.Tensor):
        logit, reg = self.raw(frame)
        heat = torch.sigmoid(logit)
        size = 16.0 * torch.exp(reg[:, 0:2].clamp(-4.0, 4.0))  # w, h in pixels
        offset = reg[:, 2:4]
        return heat, size, offset


# ---------------------------------------------------------------- data


def parse_name(stem: str) -> dict:
    """`<day0/night1>_<altitude>_<angle>_0_<frameid>`."""
    p = stem.split("_")
    return dict(night=p[0] == "1", altitude=int(p[1]), angle=int(p[2]))


def read_labels(path: Path, w: int = FRAME_W, h: int = FRAME_H) -> np.ndarray:
    """YOLO label file -> float32 [n, 5] (class, x1, y1, x2, y2 in pixels). Raises on a bad line."""
    rows = []
    for k, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        f = line.split()
        if len(f) != 5:
            raise SystemExit(f"{path}:{k + 1}: expected 5 fields, got {len(f)}")
        c, cx, cy, bw, bh = int(f[0]), *map(float, f[1:])
        if not 0 <= c < len(CLASSES):
            raise SystemExit(f"{path}:{k + 1}: class {c} outside 0..{len(CLASSES) - 1}")
        rows.append([c, (cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h])
    return np.array(rows, np.float32).reshape(-1, 5)


def load_split(split: str):
    """All frames of detect/<split> as uint8 [N, 512, 640], their labels and names (cached)."""
    root = DATA / "sar" / "detect" / split
    imgs = sorted((root / "images").glob("*.jpg"))
    if not imgs:
        raise SystemExit(f"no frames in {root}/images (set DETECTOR_DATA to the data root)")
    labels = [read_labels(root / "labels" / f"{p.stem}.txt") for p in imgs]
    names = [p.stem for p in imgs]
    CACHE.mkdir(parents=True, exist_ok=True)
    f = CACHE / f"detect_{split}_{len(imgs)}.npy"
    if f.exists():
        x = np.load(f)
    else:
        x = np.empty((len(imgs), FRAME_H, FRAME_W), np.uint8)
        for i, p in enumerate(imgs):
            a = np.asarray(Image.open(p).convert("L"), np.uint8)
            if a.shape != (FRAME_H, FRAME_W):
                raise SystemExit(f"{p}: {a.shape[1]}x{a.shape[0]}, expected {FRAME_W}x{FRAME_H}")
            x[i] = a
        np.save(f, x)
    return x, labels, names


# ---------------------------------------------------------------- targets and augmentation


def gaussian_radius(h: float, w: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius (in cells) within which a shifted box keeps IoU >= min_overlap."""
    a1, b1, c1 = 1, h + w, w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1**2 - 4 * a1 * c1)) / 2
    a2, b2, c2 = 4, 2 * (h + w), (1 - min_overlap) * w * h
    r2 = (b2 + math.sqrt(b2**2 - 4 * a2 * c2)) / 2
    a3, b3, c3 = 4 * min_overlap, -2 * min_overlap * (h + w), (min_overlap - 1) * w * h
    r3 = (b3 + math.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def make_targets(boxes: np.ndarray, oh: int, ow: int, classes: tuple[int, ...] = (PERSON,)):
    """Boxes [n, 5] in crop pixels -> heatmap targets [len(classes), oh, ow] (one Gaussian per box of
    each class), the ignore mask (DontCare regions), and the regression targets and their mask at
    the centre of every box of those classes (size and offset are shared by the classes)."""
    heat = np.zeros((len(classes), oh, ow), np.float32)
    keep = np.ones((oh, ow), np.float32)
    reg = np.zeros((4, oh, ow), np.float32)
    regmask = np.zeros((oh, ow), np.float32)
    yy, xx = np.mgrid[0:oh, 0:ow]
    for c, x1, y1, x2, y2 in boxes:
        if c == DONTCARE:
            a, b = int(max(0, math.floor(x1 / STRIDE))), int(min(ow, math.ceil(x2 / STRIDE)))
            d, e = int(max(0, math.floor(y1 / STRIDE))), int(min(oh, math.ceil(y2 / STRIDE)))
            keep[d:e, a:b] = 0.0
    for c, x1, y1, x2, y2 in boxes:
        if int(c) not in classes:
            continue
        w, h = x2 - x1, y2 - y1
        cx, cy = (x1 + x2) / 2 / STRIDE, (y1 + y2) / 2 / STRIDE
        ix, iy = int(cx), int(cy)
        if not (0 <= ix < ow and 0 <= iy < oh) or w < 1 or h < 1:
            continue
        r = max(1.0, float(int(gaussian_radius(h / STRIDE, w / STRIDE))))
        sigma = (2 * r + 1) / 6
        g = np.exp(-((xx - ix) ** 2 + (yy - iy) ** 2) / (2 * sigma**2))
        g[g < 1e-3] = 0
        channel = heat[classes.index(int(c))]
        np.maximum(channel, g, out=channel)
        keep[max(0, iy - 1) : iy + 2, max(0, ix - 1) : ix + 2] = 1.0  # an object next to DontCare counts
        reg[:, iy, ix] = [math.log(w / 16.0), math.log(h / 16.0), cx - ix, cy - iy]
        regmask[iy, ix] = 1.0
    return heat, keep, reg, regmask


def sample_crop(img: np.ndarray, boxes: np.ndarray, size: int, rng: np.random.Generator):
    """Random square crop (scale jitter 0.8-1.25, half the time around a random person), flips,
    quarter turns and gain/offset/gamma. Returns the float crop (0..255) and its boxes."""
    scale = float(np.exp(rng.uniform(np.log(0.8), np.log(1.25))))
    side = int(round(size / scale))
    side = min(side, FRAME_H)
    persons = boxes[boxes[:, 0] == PERSON]
    if len(persons) and rng.random() < 0.5:
        b = persons[rng.integers(len(persons))]
        cx, cy = (b[1] + b[3]) / 2, (b[2] + b[4]) / 2
        x0 = int(np.clip(cx - rng.uniform(0.1, 0.9) * side, 0, FRAME_W - side))
        y0 = int(np.clip(cy - rng.uniform(0.1, 0.9) * side, 0, FRAME_H - side))
    else:
        x0 = int(rng.integers(0, FRAME_W - side + 1))
        y0 = int(rng.integers(0, FRAME_H - side + 1))
    crop = torch.from_numpy(img[y0 : y0 + side, x0 : x0 + side].astype(np.float32))[None, None]
    if side != size:
        crop = F.interpolate(crop, size=(size, size), mode="bilinear", align_corners=False, antialias=side > size)
    crop = crop[0, 0]
    s = size / side
    bx = boxes.copy()
    bx[:, [1, 3]] = (bx[:, [1, 3]] - x0) * s
    bx[:, [2, 4]] = (bx[:, [2, 4]] - y0) * s
    # keep boxes whose centre lies inside the crop (DontCare: any overlap), clipped to it
    cxs, cys = (bx[:, 1] + bx[:, 3]) / 2, (bx[:, 2] + bx[:, 4]) / 2
    inside = (cxs >= 0) & (cxs < size) & (cys >= 0) & (cys < size)
    overlap = (bx[:, 3] > 0) & (bx[:, 1] < size) & (bx[:, 4] > 0) & (bx[:, 2] < size)
    bx = bx[np.where(bx[:, 0] == DONTCARE, overlap, inside)]
    bx[:, 1:] = np.clip(bx[:, 1:], 0, size)
    if rng.random() < 0.5:  # horizontal flip
        crop = crop.flip(1)
        bx[:, [1, 3]] = size - bx[:, [3, 1]]
    if rng.random() < 0.5:  # vertical flip
        crop = crop.flip(0)
        bx[:, [2, 4]] = size - bx[:, [4, 2]]
    if rng.random() < 0.5:  # transpose (with the flips: all 8 quarter turns / mirrors)
        crop = crop.t()
        bx = bx[:, [0, 2, 1, 4, 3]]
    gain, offset, gamma = rng.uniform(0.75, 1.25), rng.uniform(-20, 20), float(np.exp(rng.uniform(-0.2, 0.2)))
    crop = (255.0 * (crop / 255.0).clamp(0, 1) ** gamma * gain + offset).clamp(0, 255)
    return crop.contiguous(), bx


def focal_loss(logit: torch.Tensor, target: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), normalised by the positives."""
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = (target >= 1.0 - 1e-6).float()
    pos_loss = -torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = -torch.log(1 - p) * p**2 * (1 - target) ** 4 * (1 - pos) * keep
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


# ---------------------------------------------------------------- decoding and metrics


def decode(heat: np.ndarray, size: np.ndarray, offset: np.ndarray, k: int = TOPK) -> np.ndarray:
    """One frame's maps ([1|2, h, w]) -> [k, 5] (cx, cy, w, h, score) in input pixels, best first.
    A peak is a cell equal to the max of its 3x3 neighbourhood (max-pool, stride 1, pad 1)."""
    t = torch.from_numpy(np.ascontiguousarray(heat[None]))
    peak = (F.max_pool2d(t, 3, stride=1, padding=1) == t).float() * t
    flat = peak.flatten().numpy()
    idx = np.argsort(-flat, kind="stable")[: min(k, flat.size)]  # by score, ties by row-major index
    score = flat[idx]
    w = heat.shape[-1]
    iy, ix = idx // w, idx % w
    cx = (ix + offset[0, iy, ix]) * STRIDE
    cy = (iy + offset[1, iy, ix]) * STRIDE
    return np.stack([cx, cy, size[0, iy, ix], size[1, iy, ix], score], 1).astype(np.float64)


def iou_one(box: np.ndarray, gts: np.ndarray) -> np.ndarray:
    """IoU of a box (x1, y1, x2, y2) with every row of gts [n, 4]."""
    ix = np.clip(np.minimum(box[2], gts[:, 2]) - np.maximum(box[0], gts[:, 0]), 0, None)
    iy = np.clip(np.minimum(box[3], gts[:, 3]) - np.maximum(box[1], gts[:, 1]), 0, None)
    inter = ix * iy
    union = (box[2] - box[0]) * (box[3] - box[1]) + (gts[:, 2] - gts[:, 0]) * (gts[:, 3] - gts[:, 1]) - inter
    return inter / np.maximum(union, 1e-9)


MATCHING_RULE = (
    "all detections of all frames sorted by score (descending); each is matched to the still unmatched "
    "ground-truth Person box of its frame with the highest IoU, if that IoU >= 0.5 (true positive), else it is "
    "a false positive; unmatched ground truths are misses. DontCare regions are not excluded (a detection on "
    "one is a false positive). AP = VOC all-point interpolated area under the precision-recall curve."
)


def match(dets: list[np.ndarray], gts: list[np.ndarray], iou_thr: float = 0.5):
    """dets: per frame [k, 5] (cx, cy, w, h, score); gts: per frame [n, 4] (x1, y1, x2, y2).
    Returns scores and true-positive flags of every detection (sorted by score) and the GT count."""
    order = []
    for f, d in enumerate(dets):
        for j in range(len(d)):
            order.append((d[j, 4], f, j))
    order.sort(key=lambda t: -t[0])
    used = [np.zeros(len(g), bool) for g in gts]
    scores, tp = np.empty(len(order)), np.zeros(len(order), bool)
    for n, (s, f, j) in enumerate(order):
        scores[n] = s
        g = gts[f]
        if len(g) == 0:
            continue
        cx, cy, w, h = dets[f][j, :4]
        ious = iou_one(np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]), g)
        ious[used[f]] = -1.0
        b = int(np.argmax(ious))
        if ious[b] >= iou_thr:
            used[f][b] = True
            tp[n] = True
    return scores, tp, int(sum(len(g) for g in gts))


def average_precision(tp: np.ndarray, n_gt: int) -> float:
    """VOC all-point interpolated AP of detections already sorted by score."""
    if n_gt == 0:
        return None  # no ground truth: AP undefined (JSON null)
    ctp = np.cumsum(tp)
    recall = ctp / n_gt
    precision = ctp / np.arange(1, len(tp) + 1)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    i = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


def ap50(dets, gts) -> float:
    _, tp, n_gt = match(dets, gts)
    return average_precision(tp, n_gt)


def person_boxes(labels: list[np.ndarray]) -> list[np.ndarray]:
    return [lab[lab[:, 0] == PERSON, 1:5].astype(np.float64) for lab in labels]


def jeffreys(k: int, n: int) -> float:
    return (k + 0.5) / (n + 1)


def frame_roc(score: np.ndarray, positive: np.ndarray, thresholds) -> list[dict]:
    """A frame alarms when its score >= threshold. e_d: missed positive frames, e_f: alarmed empty
    frames, both as Jeffreys estimates (k + 1/2) / (n + 1), with the counts."""
    n_p, n_e = int(positive.sum()), int((~positive).sum())
    out = []
    for t in thresholds:
        alarm = score >= t
        missed, alarms = int((~alarm[positive]).sum()), int(alarm[~positive].sum())
        out.append(
            dict(
                threshold=float(t),
                e_d=jeffreys(missed, n_p),
                e_f=jeffreys(alarms, n_e),
                missed=missed,
                positive_frames=n_p,
                false_alarms=alarms,
                empty_frames=n_e,
            )
        )
    return out


def ece(p: np.ndarray, y: np.ndarray, bins: int = 10) -> float:
    """Expected calibration error of a binary probability (10 equal-width bins of p)."""
    edges = np.linspace(0, 1, bins + 1)
    e = 0.0
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        m = (p >= lo) & ((p < hi) if i < bins - 1 else (p <= hi))
        if m.sum():
            e += m.sum() / len(p) * abs(p[m].mean() - y[m].mean())
    return float(e)


def logit(p):
    p = np.clip(p, 1e-7, 1 - 1e-7)
    return np.log(p) - np.log1p(-p)


def fit_platt(z: np.ndarray, y: np.ndarray, iters: int = 200) -> tuple[float, float]:
    """p = sigmoid(a z + b) maximising the (lightly L2-regularised on a) likelihood: Newton's
    method with step halving, so that it never increases the loss."""
    z, y = np.asarray(z, np.float64), np.asarray(y, np.float64)

    def loss(a, b):
        t = a * z + b
        return float(np.sum(np.logaddexp(0, t) - y * t) + 0.5e-4 * a * a)

    a, b = 1.0, 0.0
    cur = loss(a, b)
    for _ in range(iters):
        p = platt(z, a, b)
        g = np.array([np.sum((p - y) * z) + 1e-4 * a, np.sum(p - y)])
        w = p * (1 - p)
        H = np.array([[np.sum(w * z * z) + 1e-4, np.sum(w * z)], [np.sum(w * z), np.sum(w) + 1e-6]])
        step = np.linalg.solve(H, g)
        lam = 1.0
        while lam > 1e-8 and loss(a - lam * step[0], b - lam * step[1]) > cur:
            lam /= 2
        a, b = a - lam * step[0], b - lam * step[1]
        new = loss(a, b)
        if cur - new < 1e-12:
            break
        cur = new
    return float(a), float(b)


def platt(z, a, b):
    return 0.5 * (1 + np.tanh(0.5 * (a * np.asarray(z, np.float64) + b)))  # sigmoid without overflow


def selftest() -> None:
    """The AP code on hand-made cases."""
    gt = [np.array([[0, 0, 10, 10], [20, 20, 30, 30]], float), np.zeros((0, 4)), np.array([[0, 0, 10, 20]], float)]
    box = lambda x1, y1, x2, y2, s: [(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1, s]  # noqa: E731
    # perfect detections -> AP 1
    d = [np.array([box(0, 0, 10, 10, 0.9), box(20, 20, 30, 30, 0.8)]), np.zeros((0, 5)), np.array([box(0, 0, 10, 20, 0.7)])]
    assert abs(ap50(d, gt) - 1.0) < 1e-12
    # a duplicate on the first box and an FP on the empty frame, ranked between: TP FP TP FP TP
    d = [
        np.array([box(0, 0, 10, 10, 0.9), box(1, 0, 10, 10, 0.85), box(20, 20, 30, 30, 0.8)]),
        np.array([box(0, 0, 5, 5, 0.75)]),
        np.array([box(0, 0, 10, 20, 0.7)]),
    ]
    s, tp, n = match(d, gt)
    assert n == 3 and tp.tolist() == [True, False, True, False, True], tp
    # precision at recall 1/3: 1, 2/3: 2/3, 3/3: 3/5 -> AP = 1/3 * (1 + 2/3 + 3/5)
    assert abs(average_precision(tp, n) - (1 + 2 / 3 + 3 / 5) / 3) < 1e-12
    # IoU just below 0.5 is a miss: box 0..10 x 0..20 against a detection 0..10 x 0..9.9 (IoU 0.495)
    d = [np.zeros((0, 5)), np.zeros((0, 5)), np.array([box(0, 0, 10, 9.9, 0.5)])]
    s, tp, n = match(d, gt)
    assert tp.tolist() == [False] and ap50(d, gt) == 0.0
    # greedy to the highest-IoU unmatched box: one detection overlapping two GTs takes the better
    g2 = [np.array([[0, 0, 10, 10], [2, 0, 12, 10]], float)]
    d2 = [np.array([box(2, 0, 12, 10, 0.9), box(0, 0, 10, 10, 0.8)])]
    s, tp, n = match(d2, g2)
    assert tp.tolist() == [True, True]
    # half the ground truth found, no FP -> AP 0.5
    d3 = [np.array([box(0, 0, 10, 10, 0.9)]), np.zeros((0, 5)), np.zeros((0, 5))]
    assert abs(ap50(d3, gt) - 1 / 3) < 1e-12
    # decoding: a single peak at cell (3, 2) with offset (0.5, 0.25) and size (12, 20)
    heat = np.zeros((1, 8, 10), np.float32)
    heat[0, 2, 3] = 0.9
    heat[0, 2, 4] = 0.5  # not a peak (neighbour of a higher one)
    heat[0, 6, 8] = 0.3
    size = np.zeros((2, 8, 10), np.float32)
    size[:, 2, 3] = [12, 20]
    off = np.zeros((2, 8, 10), np.float32)
    off[:, 2, 3] = [0.5, 0.25]
    dd = decode(heat, size, off, k=3)
    assert np.allclose(dd[0], [(3.5) * STRIDE, 2.25 * STRIDE, 12, 20, 0.9], atol=1e-6), dd[0]
    assert abs(dd[1, 4] - 0.3) < 1e-6 and dd[2, 4] == 0.0
    # frame ROC with Jeffreys rates
    r = frame_roc(np.array([0.9, 0.2, 0.6, 0.1]), np.array([True, True, False, False]), [0.5])[0]
    assert r["missed"] == 1 and r["false_alarms"] == 1 and abs(r["e_d"] - 1.5 / 3) < 1e-12
    # Platt recovers a known map
    rng = np.random.default_rng(0)
    z = rng.normal(size=20000)
    y = (rng.random(20000) < platt(z, 2.0, -1.0)).astype(float)
    a, b = fit_platt(z, y)
    assert abs(a - 2.0) < 0.1 and abs(b + 1.0) < 0.1, (a, b)
    # targets: a 16x16 person centred at (40, 24) lands in cell (40, 24) / STRIDE, offset 0, log size 0
    heat_t, keep, reg, rm = make_targets(np.array([[0, 32, 16, 48, 32]], np.float32), 16, 20)
    cy, cx = 24 // STRIDE, 40 // STRIDE
    assert heat_t[0, cy, cx] == 1.0 and rm.sum() == 1 and np.allclose(reg[:, cy, cx], [0, 0, 0, 0])
    # with the vehicle classes a car gets its own channel, and size/offset targets like a person
    heat_t, _, _, rm = make_targets(np.array([[1, 32, 16, 48, 32]], np.float32), 16, 20, classes=(0, 1, 2, 3))
    assert heat_t.shape == (4, 16, 20) and heat_t[1, cy, cx] == 1.0 and heat_t[0].max() == 0 and rm.sum() == 1
    # DontCare cells are ignored, except around a person's centre
    _, keep, _, _ = make_targets(np.array([[4, 0, 0, 40, 40]], np.float32), 16, 20)
    assert keep[: 40 // STRIDE, : 40 // STRIDE].sum() == 0 and keep.sum() == 16 * 20 - (40 // STRIDE) ** 2
    print("selftest passed: AP (VOC all-point, greedy highest-IoU matching), decode, ROC, Platt, targets")


# ---------------------------------------------------------------- training


def train_epoch(model, opt, x, labels, rng, bs: int, crop: int, bf16: bool, classes: tuple[int, ...], after_step):
    """One pass over the training frames in a random order (one random crop each, batches of bs),
    with focal loss on every class's heatmap and L1 on size and offset; `after_step(k)` is called
    after optimiser step k of the epoch (the learning-rate schedule). Returns the mean losses."""
    model.train()
    o = crop // STRIDE
    steps = len(x) // bs
    perm = rng.permutation(len(x))
    sums = np.zeros(3)
    t0 = time.time()
    for b in range(steps):
        xb = torch.empty((bs, 1, crop, crop))
        tgt = [np.empty((bs, len(classes), o, o), np.float32), np.empty((bs, o, o), np.float32),
               np.empty((bs, 4, o, o), np.float32), np.empty((bs, o, o), np.float32)]
        for i, fi in enumerate(perm[b * bs : (b + 1) * bs]):
            img, bx = sample_crop(x[fi], labels[fi], crop, rng)
            xb[i, 0] = img
            for t, v in zip(tgt, make_targets(bx, o, o, classes)):
                t[i] = v
        heat_t, keep, reg_t, rm = (torch.from_numpy(t) for t in tgt)
        xb = xb.contiguous(memory_format=torch.channels_last)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            lg, reg = model.raw(xb)
        lg, reg = lg.float(), reg.float()
        l_hm = focal_loss(lg, heat_t, keep[:, None])
        npos = rm.sum().clamp(min=1.0)
        l_size = (F.l1_loss(reg[:, 0:2], reg_t[:, 0:2], reduction="none") * rm[:, None]).sum() / npos
        l_off = (F.l1_loss(reg[:, 2:4], reg_t[:, 2:4], reduction="none") * rm[:, None]).sum() / npos
        loss = l_hm + l_size + l_off
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        after_step(b)
        sums += [l_hm.item(), l_size.item(), l_off.item()]
        if b % 20 == 0:
            print(f"    step {b}/{steps} hm {l_hm.item():.3f} size {l_size.item():.3f} off {l_off.item():.3f}"
                  f" ({time.time() - t0:.0f} s)", flush=True)
    return sums / steps


def train_one(seed: int, epochs: int, bs: int, crop: int, log, limit: int = 0, bf16: bool = False):
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)
    rng = np.random.default_rng(seed)
    x, labels, names = load_split("train")
    if limit:
        keep = rng.permutation(len(x))[:limit]
        x, labels = x[keep], [labels[i] for i in keep]
    model = Detector().to(memory_format=torch.channels_last)
    new = {id(p) for p in model.new_parameters()}
    backbone = [p for p in model.parameters() if id(p) not in new]
    opt = torch.optim.AdamW(
        [dict(params=backbone, lr=5e-4), dict(params=model.new_parameters(), lr=2e-3)], weight_decay=1e-4
    )
    steps = len(x) // bs
    total, warm = epochs * steps, min(steps, 100)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: (k + 1) / warm if k < warm else 0.5 * (1 + math.cos(math.pi * (k - warm) / max(1, total - warm)))
    )
    epoch_seconds = []
    ckpt = CACHE / f"{RUN}_seed{seed}.ckpt"
    config = dict(epochs=epochs, bs=bs, crop=crop, limit=limit, bf16=bf16)
    start = 0
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        if state["config"] != config:
            sys.exit(f"{ckpt}: a checkpoint of another run ({state['config']}, asked {config}); delete it to start afresh")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        start, epoch_seconds = state["epoch"], state["epoch_seconds"]
        log(f"  seed {seed}: resumed from {ckpt.name} after epoch {start}/{epochs}")
    for ep in range(start, epochs):
        t0, c0 = time.time(), time.process_time()
        s = train_epoch(model, opt, x, labels, rng, bs, crop, bf16, (PERSON,), lambda _: sched.step())
        dt, dc = time.time() - t0, time.process_time() - c0
        epoch_seconds.append(dict(wall=dt, cpu=dc))
        log(f"  seed {seed} epoch {ep + 1}/{epochs} loss hm {s[0]:.4f} size {s[1]:.4f} offset {s[2]:.4f} "
            f"({dt:.0f} s wall, {dc:.0f} s CPU)")
        CACHE.mkdir(parents=True, exist_ok=True)
        torch.save(dict(config=config, model=model.state_dict(), opt=opt.state_dict(), sched=sched.state_dict(),
                        rng=rng.bit_generator.state, torch_rng=torch.get_rng_state(), epoch=ep + 1,
                        epoch_seconds=epoch_seconds), ckpt.with_suffix(".tmp"))
        ckpt.with_suffix(".tmp").replace(ckpt)  # a kill mid-save leaves the previous epoch's checkpoint
    return model.to(memory_format=torch.contiguous_format).eval(), epoch_seconds


# ---------------------------------------------------------------- evaluation


def run_frames(fn, x_u8: np.ndarray, bs: int = 4):
    """fn(float32 [n, 1, 512, 640] raw pixels) -> (heat, size, offset) numpy; concatenated."""
    outs = [[], [], []]
    for i in range(0, len(x_u8), bs):
        r = fn(x_u8[i : i + bs, None].astype(np.float32))
        for o, v in zip(outs, r):
            o.append(v)
    return [np.concatenate(o) for o in outs]


def torch_fn(model):
    def fn(xb):
        with torch.no_grad():
            return [t.numpy() for t in model(torch.from_numpy(xb))]
    return fn


def evaluate(heat, size, offset, labels, names) -> dict:
    """AP50 on whole frames, breakdowns, and frame scores."""
    dets = [decode(heat[i], size[i], offset[i]) for i in range(len(heat))]
    gts = person_boxes(labels)
    res = dict(ap50=ap50(dets, gts), persons=int(sum(len(g) for g in gts)), frames=len(gts))
    _, tp30, n30 = match(dets, gts, 0.3)
    res["ap30_diagnostic"] = average_precision(tp30, n30)  # localisation slack: same rule at IoU >= 0.3
    _, tp50, _ = match(dets, gts, 0.5)
    res["recall_top%d" % TOPK] = float(tp50.sum() / max(1, res["persons"]))
    meta = [parse_name(n) for n in names]
    by_alt, by_dn = {}, {}
    for alt in sorted({m["altitude"] for m in meta}):
        idx = [i for i, m in enumerate(meta) if m["altitude"] == alt]
        g = [gts[i] for i in idx]
        by_alt[str(alt)] = dict(ap50=ap50([dets[i] for i in idx], g), frames=len(idx), persons=int(sum(map(len, g))))
    for key, night in (("day", False), ("night", True)):
        idx = [i for i, m in enumerate(meta) if m["night"] == night]
        g = [gts[i] for i in idx]
        by_dn[key] = dict(ap50=ap50([dets[i] for i in idx], g), frames=len(idx), persons=int(sum(map(len, g))))
    res["ap50_by_altitude_m"] = by_alt
    res["ap50_by_daynight"] = by_dn
    frame_score = heat.reshape(len(heat), -1).max(1).astype(np.float64)
    return res, dets, gts, frame_score


def box_pr(dets, gts, thr: float) -> dict:
    """Precision/recall of the boxes scoring >= thr (same matching rule as AP)."""
    kept = [d[d[:, 4] >= thr] for d in dets]
    _, tp, n_gt = match(kept, gts)
    n_det = len(tp)
    return dict(score_threshold=float(thr), detections=n_det, true_positives=int(tp.sum()), persons=n_gt,
                precision=float(tp.sum() / n_det) if n_det else None, recall=float(tp.sum() / n_gt) if n_gt else None)


# ---------------------------------------------------------------- main


def logger():
    LOGS.mkdir(parents=True, exist_ok=True)
    logf = open(LOGS / f"{RUN}.log", "a")

    def log(msg):
        print(msg, flush=True)
        logf.write(msg + "\n")
        logf.flush()

    return log


def export_onnx(model, path: Path) -> Path:
    model.eval()
    torch.onnx.export(
        model,
        torch.zeros(1, 1, FRAME_H, FRAME_W),
        str(path),
        dynamo=False,
        opset_version=17,
        input_names=["frame"],
        output_names=["heatmap", "size", "offset"],
    )
    return path


def ort_session(path: Path, threads: int = 2):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def cmd_train(args):
    log = logger()
    log(f"{NAME}: seed {args.seed}, {args.epochs} epochs, batch {args.batch}, crop {args.crop}, {args.threads} thread(s) "
        f"(started {time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC)")
    ts = time.time()
    model, epoch_seconds = train_one(args.seed, args.epochs, args.batch, args.crop, log, args.limit, args.bf16)
    CACHE.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), CACHE / f"{RUN}_seed{args.seed}.pt")
    (CACHE / f"{RUN}_seed{args.seed}.ckpt").unlink(missing_ok=True)
    secs = time.time() - ts
    xv, lv, nv = load_split("val")
    t0 = time.time()
    # evaluated through onnxruntime (much faster than eager PyTorch on whole frames here)
    sess = ort_session(export_onnx(model, CACHE / f"{RUN}_seed{args.seed}.onnx"), args.threads)
    heat, size, offset = run_frames(lambda xb: sess.run(None, {"frame": xb}), xv, bs=1)
    res, dets, gts, fs = evaluate(heat, size, offset, lv, nv)
    log(f"  seed {args.seed}: val AP50 {res['ap50']:.4f} ({res['persons']} persons, {res['frames']} frames; "
        f"eval {time.time() - t0:.0f} s); train {secs:.0f} s")
    log_json = LOGS / f"{RUN}.json"
    old = json.loads(log_json.read_text()) if log_json.exists() else dict(runs=[])
    runs = [r for r in old["runs"] if r["seed"] != args.seed]
    runs.append(dict(seed=args.seed, epochs=args.epochs, batch=args.batch, crop=args.crop, limit=args.limit, bf16=args.bf16, threads=args.threads,
                     train_seconds=secs, epoch_seconds=epoch_seconds, validation=res))
    runs.sort(key=lambda r: r["seed"])
    log_json.write_text(json.dumps(dict(name=NAME, runs=runs), indent=1) + "\n")


def latency(path: Path, runs: int = 100, threads: int = 2, spinning: bool = True) -> dict:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if not spinning:
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).uniform(0, 255, (1, 1, FRAME_H, FRAME_W)).astype(np.float32)
    for _ in range(10):
        sess.run(None, {"frame": x})
    wall, cpu = [], []
    load0 = os.getloadavg()
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        sess.run(None, {"frame": x})
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    wall = np.array(wall)
    return dict(
        runs=runs,
        warmup=10,
        p50_ms=float(np.percentile(wall, 50)),
        p99_ms=float(np.percentile(wall, 99)),
        min_ms=float(wall.min()),
        mean_ms=float(wall.mean()),
        cpu_ms_per_run_p50=float(np.percentile(cpu, 50)),
        loadavg_1min_before=load0[0],
        loadavg_1min_after=os.getloadavg()[0],
        setting=f"bare onnxruntime call, CPUExecutionProvider, intra-op {threads} thread(s), inter-op 1, sequential, "
        f"graph optimisation all, spinning {'on (default)' if spinning else 'off'}, batch 1, input 1x1x512x640 float32",
    )


def write_reference(sess, a: float, b: float, where: Path) -> Path:
    """Top-5 decoded detections of every 640x512 frame in data-sample/sar_frames_val/{person,none}/
    (validation groups: the model never trained on them), for a Rust test of the decoder."""
    refs = []
    for sub in ("person", "none"):
        for p in sorted((REPO / "data-sample" / "sar_frames_val" / sub).glob("*.jpg")):
            a_u8 = np.asarray(Image.open(p).convert("L"), np.uint8)
            if a_u8.shape != (FRAME_H, FRAME_W):
                continue
            h_, s_, o_ = sess.run(None, {"frame": a_u8[None, None].astype(np.float32)})
            d = decode(h_[0], s_[0], o_[0], k=5)
            refs.append(dict(file=str(p.relative_to(REPO)), has_person=sub == "person", frame_score_raw=float(h_.max()),
                             frame_score_calibrated=float(platt(logit(float(h_.max())), a, b)),
                             top5=[dict(cx=float(r[0]), cy=float(r[1]), w=float(r[2]), h=float(r[3]), score=float(r[4])) for r in d]))
    ref_path = where / f"{NAME}_reference.json"
    ref_path.write_text(json.dumps(dict(
        model=f"models/{NAME}.onnx",
        input="frame = the JPEG decoded to 8-bit gray (PIL convert('L')), as float32 0..255, shape [1, 1, 512, 640] "
        "(the [-1, 1] scaling is inside the graph)",
        decoding=DECODING,
        calibration=dict(a=a, b=b, rule="frame_score_calibrated = sigmoid(a * logit(frame_score_raw) + b)"),
        note="top-5 of the decoder from onnxruntime outputs, for every frame of data-sample/sar_frames_val/person and "
        "/none (validation groups, never trained on; the first two by name are the person frames 0_100_30_0_08067 and "
        "0_120_70_0_09573); labels: the .txt beside each frame (YOLO, class 0 = Person). The detections are what the "
        "model outputs, right or wrong: in those first two (day) frames the top-1 is not a person.",
        frames=refs), indent=1) + "\n")
    return ref_path


def cmd_reference(args):
    """Rewrite the reference file from the exported model and the card's calibration."""
    card = json.loads((MODELS / f"{NAME}.json").read_text())
    sess = ort_session(MODELS / f"{NAME}.onnx", args.threads)
    print(write_reference(sess, card["calibration"]["a"], card["calibration"]["b"], LOGS))


def cmd_export(args):
    import onnx

    log = logger()
    torch.set_num_threads(args.threads)
    runs = json.loads((LOGS / f"{RUN}.json").read_text())["runs"]
    runs = [r for r in runs if args.smoke or not r.get("limit")]
    if not runs:
        raise SystemExit("no full training run in training/logs/sar_detect.json")
    best = max(runs, key=lambda r: r["validation"]["ap50"])  # first on a tie (sorted by seed)
    aps = np.array([r["validation"]["ap50"] for r in runs])
    sd = float(np.std(aps, ddof=1)) if len(aps) > 1 else None
    log(f"{NAME} export: seeds {[r['seed'] for r in runs]} val AP50 {aps.round(4).tolist()} "
        f"mean {aps.mean():.4f} std {sd}; exporting seed {best['seed']}")
    model = Detector()
    model.load_state_dict(torch.load(CACHE / f"{RUN}_seed{best['seed']}.pt", map_location="cpu", weights_only=True))
    model.eval()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{NAME}.onnx"
    export_onnx(model, path)
    m = onnx.load(str(path))
    onnx.checker.check_model(m)
    sess = ort_session(path, args.threads)
    shapes = {o.name: o.shape for o in sess.get_outputs()}
    xv, lv, nv = load_split("val")
    if args.smoke:  # a quick pass over every 8th val frame
        xv, lv, nv = xv[::8], lv[::8], nv[::8]
    # ONNX vs PyTorch on 4 real frames
    probe = xv[:4, None].astype(np.float32)
    max_diff = 0.0
    for i in range(len(probe)):
        ref = torch_fn(model)(probe[i : i + 1])
        got = sess.run(None, {"frame": probe[i : i + 1]})
        max_diff = max(max_diff, *(float(np.abs(a - b).max()) for a, b in zip(ref, got)))
    log(f"  exported {path} ({path.stat().st_size / 1e6:.2f} MB), IR {m.ir_version}, outputs {shapes}, "
        f"max |onnx - torch| {max_diff:.2e}")

    # Everything below is computed from the exported ONNX model on whole val frames.
    t0 = time.time()
    heat, size, offset = run_frames(lambda xb: sess.run(None, {"frame": xb}), xv, bs=1)
    res, dets, gts, raw_score = evaluate(heat, size, offset, lv, nv)
    log(f"  ONNX val AP50 {res['ap50']:.4f} (PyTorch {best['validation']['ap50']:.4f}); {time.time() - t0:.0f} s")
    positive = np.array([len(g) > 0 for g in gts])
    y = positive.astype(np.float64)

    # Calibration of the frame score: Platt scaling on the logit of the max peak, fitted on val.
    z = logit(raw_score)
    a, b = fit_platt(z, y)
    cal = platt(z, a, b)
    # 2-fold cross-fit (even / odd frame index) for an ECE not measured on the frames it was fitted on
    cross = np.empty_like(cal)
    for k in (0, 1):
        tr, te = np.arange(len(z)) % 2 != k, np.arange(len(z)) % 2 == k
        ak, bk = fit_platt(z[tr], y[tr])
        cross[te] = platt(z[te], ak, bk)
    nll = lambda p: float(-np.mean(y * np.log(np.clip(p, 1e-12, 1)) + (1 - y) * np.log(np.clip(1 - p, 1e-12, 1))))  # noqa: E731
    calib = dict(
        method="Platt scaling of the frame score: p = sigmoid(a * logit(s) + b), s = max heatmap value of the frame, "
        "fitted on detect/val (Newton, max likelihood); target = frame has >= 1 Person box",
        a=a,
        b=b,
        frames=int(len(y)),
        ece_bins=10,
        ece_raw=ece(raw_score, y),
        ece_calibrated_in_sample=ece(cal, y),
        ece_calibrated_2fold_crossfit=ece(cross, y),
        nll_raw=nll(raw_score),
        nll_calibrated_in_sample=nll(cal),
        note="in-sample ECE is optimistic (fitted and measured on the same frames); the 2-fold cross-fit (even/odd "
        "frames) is the fairer figure. Platt is monotonic (a > 0), so the ROC points are the same on either score.",
    )
    log(f"  calibration: a {a:.4f} b {b:.4f}; ECE raw {calib['ece_raw']:.4f} -> {calib['ece_calibrated_in_sample']:.4f} "
        f"(in-sample), {calib['ece_calibrated_2fold_crossfit']:.4f} (2-fold)")

    roc = frame_roc(cal, positive, THRESHOLDS)
    raw_of = lambda t: float(1 / (1 + np.exp(-((logit(t) - b) / a))))  # noqa: E731  calibrated -> raw threshold
    for r in roc:
        r["raw_heatmap_threshold"] = raw_of(r["threshold"]) if a > 0 else None
    # Finer search on every distinct calibrated score for the best achievable point (reported, not the grid)
    ok = [r for r in roc if r["false_alarms"] / r["empty_frames"] <= 0.02]
    ok_j = [r for r in roc if r["e_f"] <= 0.02]
    pick = min(ok_j or ok or roc, key=lambda r: (r["e_d"], r["e_f"]))
    # the best point over every distinct score (not on the grid), for reference only
    cands = np.unique(cal)
    exact = [r for r in frame_roc(cal, positive, cands) if r["e_f"] <= 0.02]
    best_exact = min(exact, key=lambda r: (r["e_d"], r["e_f"])) if exact else None
    op = dict(
        best_over_all_thresholds=best_exact,
        rule="threshold on the calibrated frame score minimising e_d subject to e_f (Jeffreys) <= 0.02"
        + ("" if ok_j else "; no grid threshold met e_f <= 0.02, so the lowest-e_d point of the grid is shown"),
        **pick,
        boxes=box_pr(dets, gts, pick["raw_heatmap_threshold"]) if pick["raw_heatmap_threshold"] is not None else None,
        target="e_d <= 0.05 at e_f <= 0.02 (issue 19)",
        meets_target=bool(pick["e_d"] <= 0.05 and pick["e_f"] <= 0.02),
    )
    log(f"  operating point: calibrated threshold {pick['threshold']} (raw {pick['raw_heatmap_threshold']}): "
        f"e_d {pick['e_d']:.4f} ({pick['missed']}/{pick['positive_frames']} missed), e_f {pick['e_f']:.4f} "
        f"({pick['false_alarms']}/{pick['empty_frames']}); boxes P {op['boxes']['precision']} R {op['boxes']['recall']}")

    edges = np.linspace(0, 1, 21)
    hist = dict(
        score="calibrated frame score (Platt, see calibration)",
        bin_edges=edges.tolist(),
        positive_frames=np.histogram(cal[positive], edges)[0].astype(int).tolist(),
        empty_frames=np.histogram(cal[~positive], edges)[0].astype(int).tolist(),
        raw_score_positive_frames=np.histogram(raw_score[positive], edges)[0].astype(int).tolist(),
        raw_score_empty_frames=np.histogram(raw_score[~positive], edges)[0].astype(int).tolist(),
        note="20 equal bins on [0, 1], the last one closed; counts of detect/val frames (positive = >= 1 Person box). "
        "raw_score_* are the same frames binned on the uncalibrated max heatmap value.",
    )

    import onnxruntime as ort

    lat = latency(path, args.latency_runs, 2, True)
    lat_nospin = latency(path, args.latency_runs, 2, False)
    lat_1 = latency(path, args.latency_runs, 1, True)
    for name_, l_ in (("2 threads", lat), ("2 threads, no spinning", lat_nospin), ("1 thread", lat_1)):
        log(f"  latency (bare onnxruntime, {name_}, 1x1x512x640): p50 {l_['p50_ms']:.1f} ms p99 {l_['p99_ms']:.1f} ms "
            f"min {l_['min_ms']:.1f} ms, CPU {l_['cpu_ms_per_run_p50']:.1f} ms/run (load {l_['loadavg_1min_before']:.1f})")
    lat = dict(
        lat,
        variants=dict(two_threads_no_spinning=lat_nospin, one_thread=lat_1),
        machine="2-vCPU AMD EPYC (lscpu), shared with another developer's Rust compilation (load average in each "
        "entry); the process ran under nice -n 19, so the wall times include the waits for the CPU and are an upper "
        "bound of what the model costs on two free cores",
        onnxruntime=ort.__version__,
        budget="<= 50 ms per frame for the whole detector stage on 2 cores; bare call aimed well under 40 ms",
    )

    ref_path = write_reference(sess, a, b, out if args.smoke else LOGS)

    per_seed = [dict(seed=r["seed"], ap50=r["validation"]["ap50"], train_seconds=r["train_seconds"],
                     epoch_seconds=r["epoch_seconds"], ap50_by_altitude_m={k: v["ap50"] for k, v in r["validation"]["ap50_by_altitude_m"].items()},
                     ap50_by_daynight={k: v["ap50"] for k, v in r["validation"]["ap50_by_daynight"].items()}) for r in runs]
    card = dict(
        name=NAME,
        kind="detector",
        description=f"Whole-frame person detector (CenterNet-style heads at stride {STRIDE} on a truncated, ImageNet-pretrained "
        "EfficientNet-Lite0), for 640x512 gray thermal frames; one pass per frame",
        architecture=dict(
            backbone=BACKBONE,
            backbone_layers=f"stem + MBConv blocks 0..{LAST_BLOCK} of 16 (stride-32 stages and the 1280 head dropped); "
            "gray stem = the 3 RGB stem filters summed",
            neck="FPN-lite: 1x1 conv+BN of the stride-8 features (block 4, 40 ch) to 64 ch + nearest-upsampled 1x1 conv+BN "
            "of the stride-16 features (block %d, 112 ch) to 64 ch, ReLU, 2 x (depthwise 3x3 + pointwise 1x1, BN, ReLU); "
            "then 1x1 conv+BN of that map to 32 ch, nearest-upsampled, + 1x1 conv+BN of the stride-4 features (block 2, "
            "24 ch) to 32 ch, ReLU, 1 x separable conv" % LAST_BLOCK,
            heads="on the 32-ch stride-4 map: heatmap = sep-conv + 1x1 -> 1 (sigmoid); regression = sep-conv + 1x1 -> 4 "
            "(log size w, h; offset x, y)",
            stride=STRIDE,
            parameters=int(sum(p.numel() for p in model.parameters())),
        ),
        input=dict(
            name="frame",
            shape=[1, 1, FRAME_H, FRAME_W],
            layout="NCHW",
            dtype="float32",
            color="gray (thermal JPEG decoded to 8-bit luminance)",
            values="raw pixel values 0..255 as float32; the scaling (x / 255 - 0.5) / 0.5 to [-1, 1] is INSIDE the graph",
            resize="none: the frame at native 640x512",
        ),
        outputs=dict(
            heatmap=dict(shape=[1, 1, FRAME_H // STRIDE, FRAME_W // STRIDE], meaning="sigmoid probability that a person's "
                         f"centre lies in the {STRIDE}x{STRIDE}-pixel cell (row = y, column = x); uncalibrated"),
            size=dict(shape=[1, 2, FRAME_H // STRIDE, FRAME_W // STRIDE], meaning="channel 0 = box width, 1 = box height, "
                      "in input pixels (16 * exp(raw), raw clamped to [-4, 4])"),
            offset=dict(shape=[1, 2, FRAME_H // STRIDE, FRAME_W // STRIDE], meaning="channel 0 = x, 1 = y offset of the "
                        "centre inside its cell, in cells (trained on [0, 1))"),
        ),
        decoding=DECODING,
        frame_score="max of the heatmap over the frame (raw), then the calibration below; a frame alarms when "
        "the calibrated score >= the threshold",
        classes=["Person"],
        data=dict(
            train="sar/detect/train (1,949 frames of 18 HIT-UAV groups)",
            validation="sar/detect/val (532 whole frames of 9 other groups: 195 with a person, 1,037 person boxes); "
            "model selection and calibration on it; the test groups are not in shared/data",
            source="shared/data/sar/detect (see its README.md)",
            attribution=[ATTRIBUTION["sar"].replace("sar/ 256x256 thermal tiles", "sar/detect 640x512 thermal frames")],
        ),
        training=dict(
            script="training/detect.py",
            framework=f"PyTorch {torch.__version__}",
            precision=("bfloat16 autocast, " if best.get("bf16") else "float32, ") + "channels_last; evaluation and export in float32",
            optimizer="AdamW, backbone lr 5e-4, new layers 2e-3, weight decay 1e-4, grad-norm clip 10",
            schedule="linear warm-up (min(1 epoch, 100 steps)), then cosine decay to 0",
            loss="CenterNet penalty-reduced focal loss (alpha 2, beta 4) on Gaussian centre targets (radius from "
            "CenterNet's gaussian_radius with IoU 0.7, at least 1 cell), normalised by the centres; L1 on log(w/16), "
            "log(h/16) and on the offsets at the centres (weights 1); DontCare boxes: heatmap loss ignored over their cells",
            epochs=best["epochs"],
            batch_size=best["batch"],
            crops_per_epoch=f"{(1949 // best['batch']) * best['batch']} crops of {best['crop']}x{best['crop']}: one for each training "
            "frame of a random permutation, the last incomplete batch dropped",
            augmentation="square crop of side crop/scale, scale log-uniform in [0.8, 1.25], resized bilinear to the crop "
            "size; half of the crops placed around a random person, the others uniform; horizontal and vertical flips, "
            "transpose (all 8 quarter turns / mirrors); gain U(0.75, 1.25), offset U(-20, 20), gamma exp(U(-0.2, 0.2))",
            boxes_in_crop="a person box is kept when its centre is inside the crop (then clipped)",
            seeds=[r["seed"] for r in runs],
            exported_seed=best["seed"],
            selection="the seed with the best val AP50 (first on a tie); its own val figures are therefore slightly optimistic",
            machine="2-vCPU AMD EPYC (AVX2, no AVX-512/AMX: so float32, bf16 would be emulated), shared with another "
            "developer's Rust build; training under nice -n 19, the two seeds side by side with 1 torch thread each "
            "(2 threads in all; one process with 2 threads ran several times slower on the contended cores)",
            epoch_seconds_exported_seed=best["epoch_seconds"],
        ),
        matching_rule=MATCHING_RULE,
        validation=dict(
            onnx_ap50=res["ap50"],
            ap50=best["validation"]["ap50"],
            persons=res["persons"],
            frames=res["frames"],
            ap50_by_altitude_m=res["ap50_by_altitude_m"],
            ap50_by_daynight=res["ap50_by_daynight"],
            ap30_diagnostic=res["ap30_diagnostic"],
            max_recall_iou50=res["recall_top%d" % TOPK],
            target_ap50=0.85,
            meets_ap50_target=bool(res["ap50"] >= 0.85),
            note="computed from the exported ONNX model on whole 640x512 detect/val frames, top-%d peaks per frame" % TOPK,
        ),
        seeds=dict(
            per_seed=per_seed,
            ap50_mean=float(aps.mean()),
            ap50_std=sd,
            std="sample standard deviation (ddof 1) over the seeds" if sd is not None else "one seed only: no std",
        ),
        calibration=calib,
        roc=roc,
        operating_point=op,
        # What the planner and the detector stage read: the rates at the threshold (Jeffreys estimates, as the ROC);
        # `planner operating-point --write` replaces the threshold and adds the ground-check level it chooses.
        planner=dict(e_d=op["e_d"], e_f=op["e_f"], threshold=op["threshold"]),
        score_histograms=hist,
        latency=lat,
        onnx=dict(ir_version=m.ir_version, opset=m.opset_import[0].version, checker="onnx.checker.check_model passed",
                  max_abs_diff_vs_pytorch=max_diff, diff_probe="4 val frames, all three outputs"),
        reference=str(ref_path.relative_to(REPO)) if not args.smoke else str(ref_path),
    )
    (out / f"{NAME}.json").write_text(json.dumps(card, indent=2) + "\n")
    log(f"  wrote {out / (NAME + '.json')} and {ref_path}")


DECODING = (
    "peaks = cells whose heatmap value equals the 3x3 max-pool (stride 1, padding 1) of the heatmap; the top %d "
    "peaks by value (ties by row-major index); box centre cx = (col + offset[0]) * %d, cy = (row + offset[1]) * %d in "
    "input pixels, width = size[0], height = size[1] at the peak's cell; score = the heatmap value" % (TOPK, STRIDE, STRIDE)
)


def main():
    global RUN
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--selftest", action="store_true", help="check AP / decoding / ROC code on hand-made cases")
    sub = ap.add_subparsers(dest="cmd")
    t = sub.add_parser("train", help="train one seed, evaluate on whole val frames, log")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--epochs", type=int, default=8)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--crop", type=int, default=192, help="square crop side, a multiple of 32")
    t.add_argument("--limit", type=int, default=0, help="smoke test: only N training frames")
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--bf16", action="store_true", help="bfloat16 autocast (only worth it on CPUs with AVX-512-BF16/AMX)")
    e = sub.add_parser("export", help="best seed -> ONNX, calibration, ROC, histograms, latency, card")
    e.add_argument("--threads", type=int, default=2)
    e.add_argument("--latency-runs", type=int, default=100)
    e.add_argument("--out", default=str(MODELS))
    r = sub.add_parser("reference", help="rewrite training/logs/sar_detect_reference.json from the exported model")
    r.add_argument("--threads", type=int, default=2)
    e.add_argument("--smoke", action="store_true", help="export the --limit smoke runs (use with --out elsewhere)")
    args = ap.parse_args()
    if args.selftest:
        selftest()
        if not args.cmd:
            return
    if args.cmd == "train":
        if args.limit:
            RUN = NAME + "_smoke"
        torch.set_num_threads(args.threads)
        cmd_train(args)
    elif args.cmd == "export":
        if args.smoke:
            RUN = NAME + "_smoke"
        cmd_export(args)
    elif args.cmd == "reference":
        cmd_reference(args)
    elif not args.selftest:
        ap.print_help()


if __name__ == "__main__":
    sys.exit(main())
