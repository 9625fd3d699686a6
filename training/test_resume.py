#!/usr/bin/env python3
"""The resume check of issue 33: a two-epoch run cut after epoch one and resumed from its
checkpoint file gives exactly the weights and optimiser state of an uninterrupted two-epoch run.
A small configuration (24 training frames, 64-px crops, batches of 4) keeps it to a minute.
Usage: training/.venv/bin/python training/test_resume.py   (exits 1 on a difference)"""

import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import detect_run  # noqa: E402


def tensors(state: dict) -> dict:
    """Every tensor of a run's state (model and optimiser), by a path-like key."""
    out = {f"model.{k}": v for k, v in state["model"].items()}
    for i, s in state["opt"]["state"].items():
        for k, v in s.items():
            out[f"opt.{i}.{k}"] = v
    return out


def main() -> int:
    torch.set_num_threads(1)
    cfg = dict(detect_run.default_config(0), batch=4, crop=64, limit=24, warmup_steps=2, first_cycle_epochs=1)
    with tempfile.TemporaryDirectory() as tmp:
        whole, cut = Path(tmp) / "whole.pt", Path(tmp) / "cut.pt"
        a = detect_run.run_epochs(detect_run.Run(cfg), whole, None, 2, None, 1)
        detect_run.run_epochs(detect_run.Run(cfg), cut, None, 1, None, 1)
        b = detect_run.run_epochs(detect_run.Run.load(cut, cfg), cut, None, 1, None, 1)
        ta, tb = tensors(a.state()), tensors(b.state())
        diff = [k for k in ta if not torch.equal(ta[k], tb[k])]
        same_counters = (a.epoch, a.step) == (b.epoch, b.step) == (2, 2 * (24 // 4))
        if diff or not same_counters or ta.keys() != tb.keys():
            print(f"resume check FAILED: {len(diff)} of {len(ta)} tensors differ (first {diff[:3]}); "
                  f"epochs/steps {(a.epoch, a.step)} against {(b.epoch, b.step)}")
            return 1
        print(f"resume check passed: {len(ta)} tensors identical after 2 epochs, uninterrupted and cut after epoch 1")
    return 0


if __name__ == "__main__":
    sys.exit(main())
