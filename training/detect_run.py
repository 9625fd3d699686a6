#!/usr/bin/env python3
"""Training that adds up (issue 33): the whole-frame detector of detect.py trained epoch after
epoch over many working stretches of these 2 cores, at low priority beside other work.

* The checkpoint is kept in the repository (training/checkpoint/sar_detect_run.pt, a few MB):
  the weights and optimiser state of the latest epoch only, the random generators' states, the
  step counter, the CPU time spent, and the weights of the epoch that scored best on val. It is
  replaced (atomically) after every epoch, so a run cut off anywhere loses at most one epoch, and
  the same command started again goes on from it. Commit it with the work of a stretch.
* The ledger (training/logs/sar_detect_ledger.jsonl) gets one line per epoch: CPU and wall
  seconds of training and of validation, the losses, the learning-rate factor, the val figures
  (person AP50, day and night, the frame miss rate e_d at a frame false-alarm rate e_f <= 0.02,
  day and night apart) and the CPU-hours spent in all.
* Every label is used: the heatmap has one channel per HIT-UAV object class (Person, Car,
  Bicycle, OtherVehicle), so the hot vehicles the person detector took for people are learned as
  what they are; the exported model gives the person channel only (the Rust detector's input).
* The schedule never ends: a linear warm-up (100 steps), then cosine cycles that restart at the
  base rate (SGDR: 8 epochs, then 16, 32, ...), each ending at 2 % of it. An open-ended run can so
  be cut and continued at any epoch; the ends of cycles are its best snapshots.

Usage (from the repository root):
    nice -n 19 training/.venv/bin/python training/detect_run.py --hours 2.5 &   # or --epochs N
    training/.venv/bin/python training/test_resume.py                           # the resume check
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
import detect  # noqa: E402
from detect import CACHE, LOGS, REPO, Detector  # noqa: E402

CHECKPOINT = REPO / "training" / "checkpoint" / "sar_detect_run.pt"
LEDGER = LOGS / "sar_detect_ledger.jsonl"
OBJECT_CLASSES = (0, 1, 2, 3)  # HIT-UAV: Person, Car, Bicycle, OtherVehicle (DontCare is ignored)
MAX_FALSE_ALARM = 0.02  # the frame false-alarm rate at which the ledger reports the miss rate


def default_config(seed: int) -> dict:
    """What fixes a run: a checkpoint of another configuration is refused, never mixed in."""
    return dict(seed=seed, batch=16, crop=224, classes=list(OBJECT_CLASSES), lr_backbone=5e-4, lr_new=2e-3,
                weight_decay=1e-4, warmup_steps=100, first_cycle_epochs=8, cycle_growth=2, floor=0.02, bf16=False,
                limit=0)


class ObjectDetector(Detector):
    """detect.Detector with one heatmap channel per object class; `forward` (what is exported)
    gives the person channel only, so the ONNX model has the shipped detector's outputs."""

    def __init__(self, n_classes: int):
        super().__init__()
        width4 = self.hm[-1].in_channels
        self.hm[-1] = nn.Conv2d(width4, n_classes, 1)
        nn.init.constant_(self.hm[-1].bias, -4.6)
        nn.init.normal_(self.hm[-1].weight, std=0.01)

    def forward(self, frame: torch.Tensor):
        heat, size, offset = super().forward(frame)
        return heat[:, :1], size, offset


def lr_factor(step: int, steps_per_epoch: int, cfg: dict) -> float:
    """The learning rate at optimiser step `step` as a share of the base rate: warm-up, then
    cosine cycles restarting at the base (SGDR), each `cycle_growth` times the last."""
    if step < cfg["warmup_steps"]:
        return (step + 1) / cfg["warmup_steps"]
    epoch = step / steps_per_epoch
    start, length = 0.0, float(cfg["first_cycle_epochs"])
    while epoch >= start + length:
        start, length = start + length, length * cfg["cycle_growth"]
    frac = (epoch - start) / length
    return cfg["floor"] + (1 - cfg["floor"]) * 0.5 * (1 + math.cos(math.pi * frac))


def training_frames(cfg: dict):
    """detect/train's frames and labels; with `limit`, a fixed subset (for tests)."""
    x, labels, _ = detect.load_split("train")
    if cfg["limit"]:
        keep = np.random.default_rng(cfg["seed"]).permutation(len(x))[: cfg["limit"]]
        x, labels = x[keep], [labels[i] for i in keep]
    return x, labels


class Run:
    """A run's whole state: model, optimiser, generators, counters, best weights."""

    def __init__(self, cfg: dict):
        self.cfg = cfg
        torch.manual_seed(cfg["seed"])
        self.model = ObjectDetector(len(cfg["classes"])).to(memory_format=torch.channels_last)
        new = {id(p) for p in self.model.new_parameters()}
        backbone = [p for p in self.model.parameters() if id(p) not in new]
        self.base_lr = [cfg["lr_backbone"], cfg["lr_new"]]
        self.opt = torch.optim.AdamW(
            [dict(params=backbone, lr=self.base_lr[0]), dict(params=self.model.new_parameters(), lr=self.base_lr[1])],
            weight_decay=cfg["weight_decay"],
        )
        self.rng = np.random.default_rng(cfg["seed"])
        self.epoch = 0
        self.step = 0
        self.cpu_seconds = 0.0
        self.best = None  # dict(epoch, ap50, model) of the best val epoch

    def state(self) -> dict:
        return dict(config=self.cfg, model=self.model.state_dict(), opt=self.opt.state_dict(),
                    rng=self.rng.bit_generator.state, torch_rng=torch.get_rng_state(), epoch=self.epoch,
                    step=self.step, cpu_seconds=self.cpu_seconds, best=self.best)

    def save(self, path: Path) -> None:
        """Writes the checkpoint beside `path` and renames it over: a kill mid-save keeps the last one."""
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(self.state(), tmp)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path, cfg: dict) -> "Run":
        state = torch.load(path, weights_only=False)
        if state["config"] != cfg:
            raise SystemExit(f"{path}: a checkpoint of another run ({state['config']}); asked {cfg}")
        run = cls(cfg)
        run.model.load_state_dict(state["model"])
        run.opt.load_state_dict(state["opt"])
        run.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        run.epoch, run.step, run.cpu_seconds, run.best = state["epoch"], state["step"], state["cpu_seconds"], state["best"]
        return run

    def train_epoch(self, x, labels) -> np.ndarray:
        steps = len(x) // self.cfg["batch"]

        def set_rate():
            for group, base in zip(self.opt.param_groups, self.base_lr):
                group["lr"] = base * lr_factor(self.step, steps, self.cfg)

        def after_step(_):
            self.step += 1
            set_rate()

        set_rate()
        losses = detect.train_epoch(self.model, self.opt, x, labels, self.rng, self.cfg["batch"], self.cfg["crop"],
                                    self.cfg["bf16"], tuple(self.cfg["classes"]), after_step)
        self.epoch += 1
        return losses


def validate(model, threads: int) -> dict:
    """Person AP50 on whole detect/val frames (all, day, night) through ONNX Runtime, and the frame
    miss rate at the lowest threshold whose frame false-alarm rate is <= MAX_FALSE_ALARM."""
    model = model.to(memory_format=torch.contiguous_format).eval()
    CACHE.mkdir(parents=True, exist_ok=True)
    sess = detect.ort_session(detect.export_onnx(model, CACHE / "sar_detect_run_val.onnx"), threads)
    model.to(memory_format=torch.channels_last)
    xv, lv, nv = detect.load_split("val")
    heat, size, offset = detect.run_frames(lambda xb: sess.run(None, {"frame": xb}), xv, bs=1)
    res, _, gts, score = detect.evaluate(heat, size, offset, lv, nv)
    positive = np.array([len(g) > 0 for g in gts])
    night = np.array([detect.parse_name(n)["night"] for n in nv])
    roc = detect.frame_roc(score, positive, np.unique(score))
    point = min((r for r in roc if r["e_f"] <= MAX_FALSE_ALARM), key=lambda r: r["threshold"], default=roc[-1])
    alarm = score >= point["threshold"]
    by = {}
    for key, m in (("day", ~night), ("night", night)):
        by[key] = dict(e_d=detect.jeffreys(int((~alarm[m & positive]).sum()), int((m & positive).sum())),
                       e_f=detect.jeffreys(int(alarm[m & ~positive].sum()), int((m & ~positive).sum())))
    return dict(ap50=res["ap50"], ap50_day=res["ap50_by_daynight"]["day"]["ap50"],
                ap50_night=res["ap50_by_daynight"]["night"]["ap50"], frame_threshold=point["threshold"],
                frame_e_d=point["e_d"], frame_e_f=point["e_f"], frame_by_daynight=by)


def run_epochs(run: Run, checkpoint: Path, ledger: Path | None, epochs: int | None, hours: float | None,
               threads: int, log=print) -> Run:
    """Trains `epochs` more epochs (or until `hours` of wall time would be passed by one more),
    validating, ledgering and checkpointing after each; `ledger=None` skips validation (tests)."""
    x, labels = training_frames(run.cfg)
    t_start, last = time.time(), 0.0
    done = 0
    while (epochs is None or done < epochs) and (hours is None or time.time() - t_start + last < hours * 3600):
        t0, c0 = time.time(), time.process_time()
        losses = run.train_epoch(x, labels)
        wall, cpu = time.time() - t0, time.process_time() - c0
        entry = dict(epoch=run.epoch, utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                     lr_factor=round(lr_factor(run.step, len(x) // run.cfg["batch"], run.cfg), 5),
                     loss=dict(heatmap=float(losses[0]), size=float(losses[1]), offset=float(losses[2])),
                     train_cpu_s=round(cpu, 1), train_wall_s=round(wall, 1))
        if ledger is not None:
            v0 = time.process_time()
            entry["val"] = validate(run.model, threads)
            entry["val_cpu_s"] = round(time.process_time() - v0, 1)
            if run.best is None or entry["val"]["ap50"] > run.best["ap50"]:
                run.best = dict(epoch=run.epoch, ap50=entry["val"]["ap50"],
                                model={k: v.clone() for k, v in run.model.state_dict().items()})
        run.cpu_seconds += time.process_time() - c0
        entry["cpu_hours_total"] = round(run.cpu_seconds / 3600, 4)
        run.save(checkpoint)
        if ledger is not None:
            with open(ledger, "a") as f:
                f.write(json.dumps(entry) + "\n")
            v = entry["val"]
            log(f"epoch {run.epoch}: loss {losses.round(4).tolist()}, val AP50 {v['ap50']:.4f} (day {v['ap50_day']:.4f},"
                f" night {v['ap50_night']:.4f}), frame e_d {v['frame_e_d']:.3f} at e_f {v['frame_e_f']:.3f};"
                f" {cpu:.0f} s CPU; {entry['cpu_hours_total']:.2f} CPU-h in all")
        last = time.time() - t0
        done += 1
    return run


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, help="train this many more epochs")
    ap.add_argument("--hours", type=float, help="or: stop before an epoch would end past this much wall time")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint", type=Path, default=CHECKPOINT)
    args = ap.parse_args()
    if args.epochs is None and args.hours is None:
        ap.error("give --epochs or --hours")
    torch.set_num_threads(args.threads)
    cfg = default_config(args.seed)
    run = Run.load(args.checkpoint, cfg) if args.checkpoint.exists() else Run(cfg)
    print(f"sar_detect run: from epoch {run.epoch} ({run.cpu_seconds / 3600:.2f} CPU-h so far), pid {os.getpid()}",
          flush=True)
    LOGS.mkdir(parents=True, exist_ok=True)
    run_epochs(run, args.checkpoint, LEDGER, args.epochs, args.hours, args.threads)


if __name__ == "__main__":
    sys.exit(main())
