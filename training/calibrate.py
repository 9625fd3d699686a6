#!/usr/bin/env python3
"""Calibrates an exported model on validation and writes its ROC into the card.

For each named model it runs the ONNX file (onnxruntime, no PyTorch) on the validation split of
every data set in its card, preprocessed as the training scripts do, and writes into
models/<name>.json:
  * `calibration`: the temperature T minimising the validation negative log-likelihood of
    softmax(logits / T) (temperature scaling, Guo et al. 2017), with NLL and expected
    calibration error (ECE, 10 bins of top-class confidence) before and after, the reliability
    bins, and a reliability figure training/figures/<name>_reliability.png;
  * `roc`: per threshold on the calibrated sum of the target classes' probabilities, the
    counts (targets missed, spares alarmed) and the rates e_d and e_f the search study flies.
    The rates are Jeffreys estimates (k + 1/2) / (n + 1): a finite validation set that saw no
    false alarm does not prove e_f = 0, and a planner told e_f = 0 takes every report as proof.
  * `planner.e_d` / `planner.e_f` at the card's threshold (0.5 when it has none), until
    `planner operating-point --write` chooses the threshold by the search.

Usage: training/.venv/bin/python training/calibrate.py fire_effnet sar_effnet fire sar
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import MODELS, REPO, load_cached  # noqa: E402

FIGURES = REPO / "training" / "figures"
THRESHOLDS = sorted(
    {round(float(t), 3) for t in np.concatenate([np.linspace(0.05, 0.95, 19), [0.01, 0.02, 0.03, 0.97, 0.98, 0.99]])}
)


def logits_of(card: dict, session: ort.InferenceSession, x_u8: np.ndarray, bs: int = 64) -> np.ndarray:
    inp = card["input"]
    mean = np.array(inp["mean"], np.float32)[None, :, None, None]
    std = np.array(inp["std"], np.float32)[None, :, None, None]
    out = []
    for i in range(0, len(x_u8), bs):
        x = (x_u8[i : i + bs].astype(np.float32) * np.float32(inp["scale"]) - mean) / std
        out.append(session.run(None, {inp["name"]: x})[0])
    return np.concatenate(out)


def softmax(logits: np.ndarray, temperature: float) -> np.ndarray:
    z = logits / temperature
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def nll(p: np.ndarray, y: np.ndarray) -> float:
    return float(-np.log(np.clip(p[np.arange(len(y)), y], 1e-12, 1)).mean())


def fit_temperature(logits: np.ndarray, y: np.ndarray) -> float:
    """Golden-section search of log T in [-3, 3] (T in [0.05, 20]); the NLL is convex in 1/T."""
    f = lambda lt: nll(softmax(logits, float(np.exp(lt))), y)  # noqa: E731
    a, b = -3.0, 3.0
    g = (np.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    for _ in range(80):
        if f(c) < f(d):
            b, d = d, c
            c = b - g * (b - a)
        else:
            a, c = c, d
            d = a + g * (b - a)
    return float(np.exp((a + b) / 2))


def reliability(p: np.ndarray, y: np.ndarray, bins: int = 10) -> dict:
    """Top-class confidence against accuracy in equal-width bins, and the ECE."""
    conf = p.max(axis=1)
    hit = p.argmax(axis=1) == y
    edges = np.linspace(0, 1, bins + 1)
    rows, ece = [], 0.0
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (conf > lo) & (conf <= hi)
        if m.sum():
            rows.append(dict(lo=float(lo), hi=float(hi), count=int(m.sum()), confidence=float(conf[m].mean()), accuracy=float(hit[m].mean())))
            ece += m.sum() / len(y) * abs(conf[m].mean() - hit[m].mean())
    return dict(ece=float(ece), bins=rows)


def roc(score: np.ndarray, is_target: np.ndarray) -> list[dict]:
    n_t, n_s = int(is_target.sum()), int((~is_target).sum())
    out = []
    for t in THRESHOLDS:
        pos = score >= t
        missed, alarms = int((~pos[is_target]).sum()), int(pos[~is_target].sum())
        out.append(
            dict(
                threshold=t,
                e_d=(missed + 0.5) / (n_t + 1),
                e_f=(alarms + 0.5) / (n_s + 1),
                missed=missed,
                targets=n_t,
                false_alarms=alarms,
                spares=n_s,
            )
        )
    return out


def figure(name: str, before: dict, after: dict, temperature: float) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    FIGURES.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=120)
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect")
    for rel, lab, mk in [(before, "raw softmax", "o-"), (after, f"temperature {temperature:.2f}", "s-")]:
        ax.plot([b["confidence"] for b in rel["bins"]], [b["accuracy"] for b in rel["bins"]], mk, label=f"{lab} (ECE {rel['ece']:.3f})")
    ax.set_xlabel("confidence of the top class")
    ax.set_ylabel("accuracy")
    ax.set_title(f"{name}: reliability on validation")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = FIGURES / f"{name}_reliability.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def calibrate(name: str) -> None:
    card_path = MODELS / f"{name}.json"
    card = json.loads(card_path.read_text())
    inp, classes = card["input"], card["classes"]
    session = ort.InferenceSession(str(MODELS / f"{name}.onnx"))
    xs, ys = [], []
    for ds in card["data"]["datasets"]:
        x, y = load_cached(ds, "val", classes, inp["height"], inp["width"], inp["channels"])
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    logits = logits_of(card, session, x)
    temperature = fit_temperature(logits, y)
    raw, cal = softmax(logits, 1.0), softmax(logits, temperature)
    before, after = reliability(raw, y), reliability(cal, y)
    fig = figure(name, before, after, temperature)
    targets = [classes.index(t) for t in card["target_classes"]]
    points = roc(cal[:, targets].sum(axis=1), np.isin(y, targets))
    card["calibration"] = dict(
        temperature=temperature,
        method="temperature scaling on the validation logits (NLL, golden-section search over log T)",
        validation_images=int(len(y)),
        nll_before=nll(raw, y),
        nll_after=nll(cal, y),
        ece_before=before["ece"],
        ece_after=after["ece"],
        reliability_before=before["bins"],
        reliability_after=after["bins"],
        figure=str(fig.relative_to(REPO)),
    )
    card["roc"] = points
    threshold = card["planner"].get("threshold", 0.5)
    at = min(points, key=lambda p: abs(p["threshold"] - threshold))
    card["planner"].update(
        e_d=at["e_d"],
        e_f=at["e_f"],
        threshold=at["threshold"],
        definition="e_d / e_f: Jeffreys estimates (k + 1/2) / (n + 1) of target images whose calibrated "
        "target probability is below the threshold / spare images at or above it, on validation (see roc)",
    )
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    print(
        f"{name}: T {temperature:.3f}, NLL {card['calibration']['nll_before']:.3f} -> {card['calibration']['nll_after']:.3f}, "
        f"ECE {before['ece']:.3f} -> {after['ece']:.3f}; at threshold {at['threshold']}: e_d {at['e_d']:.3f} e_f {at['e_f']:.3f}"
    )


def main():
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    for name in sys.argv[1:]:
        calibrate(name)


if __name__ == "__main__":
    main()
