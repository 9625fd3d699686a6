#!/usr/bin/env python3
"""Inference cost of the paper's ResNet at several widths (the paper gives none).

Exports an untrained network per width set (speed does not depend on the weights) and times
batch-1 inference with onnxruntime 1.31.1 (the library the Rust detector loads), 2 threads.
Prints parameters, multiply-accumulates and latency. Run with no training in the background:
    training/.venv/bin/python training/width_study.py
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import Net  # noqa: E402

WIDTHS = [
    [4, 8, 16, 16, 32, 32],
    [8, 16, 32, 32, 64, 64],
    [16, 32, 64, 64, 128, 128],
    [32, 64, 128, 128, 256, 256],
]


def macs(model, x):
    total = 0

    def hook(m, inp, out):
        nonlocal total
        if isinstance(m, torch.nn.Conv2d):
            total += out.numel() * m.in_channels * m.kernel_size[0] * m.kernel_size[1] // m.groups
        elif isinstance(m, torch.nn.Linear):
            total += m.in_features * m.out_features

    hs = [m.register_forward_hook(hook) for m in model.modules()]
    with torch.no_grad():
        model(x)
    for h in hs:
        h.remove()
    return total


def main():
    torch.manual_seed(0)
    print("| input | widths | residual | parameters | MMAC | ORT p50 ms | ORT frames/s |")
    print("|---|---|---|---|---|---|---|")
    for c, h, w in [(3, 256, 512), (1, 256, 256)]:
        for widths in WIDTHS:
            for residual in (True, False):
                model = Net(c, 3, widths, residual=residual).eval()
                x = torch.zeros(1, c, h, w)
                with tempfile.TemporaryDirectory() as d:
                    p = Path(d) / "m.onnx"
                    torch.onnx.export(model, x, str(p), dynamo=False, opset_version=17, input_names=["input"], output_names=["logits"])
                    so = ort.SessionOptions()
                    so.intra_op_num_threads = 2
                    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
                    s = ort.InferenceSession(str(p), so)
                    xa = np.random.default_rng(0).standard_normal((1, c, h, w)).astype(np.float32)
                    for _ in range(5):
                        s.run(None, {"input": xa})
                    ts = []
                    for _ in range(30):
                        t = time.perf_counter()
                        s.run(None, {"input": xa})
                        ts.append(time.perf_counter() - t)
                p50 = float(np.median(ts)) * 1e3
                n = sum(q.numel() for q in model.parameters())
                print(f"| {c}x{h}x{w} | {'-'.join(map(str, widths))} | {'yes' if residual else 'no'} | {n:,} | {macs(model, x) / 1e6:.0f} | {p50:.2f} | {1e3 / p50:.0f} |", flush=True)


if __name__ == "__main__":
    main()
