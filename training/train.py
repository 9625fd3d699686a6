#!/usr/bin/env python3
"""Train and export the detector's classifiers (the paper's ResNet and its plain-CNN baseline).

Runs on the CPU. Every image is decoded once, resized to the model input (bilinear, antialiased,
aspect ratio NOT kept, exactly like the Rust detector's preprocessing) and cached as uint8 in
memory (and in training/cache/ between runs), so an epoch is only the network's work.

Usage (from the repository root):
    nice -n 19 training/.venv/bin/python training/train.py --model fire --seeds 0 1 2
    nice -n 19 training/.venv/bin/python training/train.py --model sar_cnn --seeds 0 1 2

Writes models/<name>.onnx (the best seed by validation accuracy) and models/<name>.json (the
model card), and training/logs/<name>.json with every seed's figures.
"""

from __future__ import annotations

import argparse
import hashlib
import json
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

REPO = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("DETECTOR_DATA", REPO.parent / "shared" / "data"))
CACHE = REPO / "training" / "cache"
MODELS = REPO / "models"
LOGS = REPO / "training" / "logs"

# Model presets: which data sets, classes, input geometry, and which targets count for e_d / e_f.
PRESETS = {
    "fire": dict(
        arch="resnet",
        datasets=["fire", "fire_aerial"],
        classes=["fire", "smoke", "spare"],
        targets=["fire", "smoke"],
        height=256,
        width=512,
        channels=3,
        vflip=False,
    ),
    "sar": dict(
        arch="resnet",
        datasets=["sar"],
        classes=["person", "spare"],
        targets=["person"],
        height=256,
        width=256,
        channels=1,
        vflip=True,
    ),
}
PRESETS["fire_cnn"] = dict(PRESETS["fire"], arch="cnn")
PRESETS["sar_cnn"] = dict(PRESETS["sar"], arch="cnn")

ATTRIBUTION = {
    "fire": (
        "fire/ from public GitHub repositories (only images and labels): "
        "cair/Fire-Detection-Image-Dataset@2e5d7e36300b (CAIR, Univ. of Agder), "
        "aiformankind/wildfire-dataset@30bbe5453c36 (MIT (c) 2019 AI for Mankind; Bing/Google images), "
        "supperjoy/FireSmokeDataset@ff0e4d414bc6 (subset of FASDD, Wang et al., doi:10.57760/sciencedb.j00104.00103), "
        "kunge98/MATLAB_fireDetect@49c028a325c4, "
        "plasmapotatos/wildfire-smoke-detection@2099728472f4 (HPWREN FIgLib frames, UCSD HPWREN). "
        "Several sources are web-scraped without a clear license: research use only."
    ),
    "fire_aerial": (
        "fire_aerial/ from ShobitKapila/DisasterManagemet@31e6244664cd (part of AIDER, C. Kyrkou, "
        "T. Theocharides, EmergencyNet, IEEE JSTARS 13 (2020) 1687-1699; non-commercial/academic use) "
        "and 10 HERIDAL frames (Bozic-Stulic et al., IJCV 127 (2019) 1256-1278; research use)."
    ),
    "sar": (
        "sar/ 256x256 thermal tiles from suojiashun/HIT-UAV-Infrared-Thermal-Dataset@f8100db7ce3a, CC BY 4.0. "
        "J. Suo, T. Wang, X. Zhang, H. Chen, W. Zhou, W. Shi, 'HIT-UAV: A high-altitude infrared thermal "
        "dataset for Unmanned Aerial Vehicle-based object detection', Scientific Data 10, 227 (2023), "
        "doi:10.1038/s41597-023-02066-6."
    ),
}


# ---------------------------------------------------------------- the networks (DESIGN.md §6)


class ConvBlock(nn.Sequential):
    """conv 3x3 -> batch norm -> ReLU [-> max-pool 2x2]."""

    def __init__(self, cin: int, cout: int, pool: bool = True):
        layers = [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
        if pool:
            layers.append(nn.MaxPool2d(2))
        super().__init__(*layers)


class ResBlock(nn.Module):
    """Two convolution blocks without pooling, added to the block's input."""

    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(ConvBlock(c, c, pool=False), ConvBlock(c, c, pool=False))

    def forward(self, x):
        return x + self.body(x)


class Net(nn.Module):
    """conv, conv, res, conv, conv, res, conv, conv, res, global pool, dropout 0.3, linear.

    With residual=False it is the paper's plain-CNN baseline: the same six convolution blocks,
    without the residual blocks.
    """

    def __init__(self, cin: int, n_classes: int, widths: list[int], residual: bool = True):
        super().__init__()
        assert len(widths) == 6
        layers: list[nn.Module] = []
        c = cin
        for i, w in enumerate(widths):
            layers.append(ConvBlock(c, w))
            c = w
            if residual and i % 2 == 1:
                layers.append(ResBlock(c))
        self.features = nn.Sequential(*layers)
        self.dropout = nn.Dropout(0.3)
        self.fc = nn.Linear(c, n_classes)

    def forward(self, x):
        x = self.features(x)
        x = torch.flatten(F.adaptive_avg_pool2d(x, 1), 1)
        return self.fc(self.dropout(x))


# ---------------------------------------------------------------- data


def list_split(dataset: str, split: str, classes: list[str]) -> list[tuple[Path, int]]:
    items = []
    for ci, cname in enumerate(classes):
        d = DATA / dataset / split / cname
        if not d.is_dir():
            raise SystemExit(f"missing class folder {d} (set DETECTOR_DATA to the data root)")
        items += [(p, ci) for p in sorted(d.iterdir()) if p.suffix.lower() in (".jpg", ".jpeg", ".png")]
    return items


def load_cached(dataset: str, split: str, classes, h: int, w: int, c: int):
    """Decode + resize every image once; cache as uint8 NCHW in training/cache/."""
    items = list_split(dataset, split, classes)
    key = hashlib.sha1(
        ("|".join(f"{p.relative_to(DATA)}:{y}" for p, y in items) + f"|{h}x{w}x{c}|bilinear-v1").encode()
    ).hexdigest()[:12]
    CACHE.mkdir(parents=True, exist_ok=True)
    f = CACHE / f"{dataset}_{split}_{h}x{w}x{c}_{key}.npz"
    if f.exists():
        z = np.load(f)
        return z["x"], z["y"]
    x = np.empty((len(items), c, h, w), dtype=np.uint8)
    y = np.empty(len(items), dtype=np.int64)
    for i, (p, lab) in enumerate(items):
        im = Image.open(p).convert("RGB" if c == 3 else "L").resize((w, h), Image.BILINEAR)
        a = np.asarray(im, dtype=np.uint8)
        x[i] = a.transpose(2, 0, 1) if c == 3 else a[None]
        y[i] = lab
    np.savez(f, x=x, y=y)
    return x, y


def augment(xb: torch.Tensor, pad: int, vflip: bool, gen: torch.Generator) -> torch.Tensor:
    """Reflect-pad, random crop back to size, random horizontal (and vertical) flips; uint8 in/out."""
    n, c, h, w = xb.shape
    xp = F.pad(xb.float(), (pad, pad, pad, pad), mode="reflect")
    out = torch.empty((n, c, h, w), dtype=torch.float32)
    oy = torch.randint(0, 2 * pad + 1, (n,), generator=gen)
    ox = torch.randint(0, 2 * pad + 1, (n,), generator=gen)
    hf = torch.rand(n, generator=gen) < 0.5
    vf = torch.rand(n, generator=gen) < 0.5
    for i in range(n):
        t = xp[i, :, oy[i] : oy[i] + h, ox[i] : ox[i] + w]
        if hf[i]:
            t = t.flip(2)
        if vflip and vf[i]:
            t = t.flip(1)
        out[i] = t
    return out


# ---------------------------------------------------------------- metrics


def metrics(cm: np.ndarray, classes: list[str], targets: list[str]) -> dict:
    """Per-class precision/recall/F1/support, accuracy and the planner's e_d / e_f.

    cm[i][j] = number of images of true class i predicted as class j.
    """
    per = {}
    for i, c in enumerate(classes):
        tp = cm[i, i]
        p = tp / cm[:, i].sum() if cm[:, i].sum() else 0.0
        r = tp / cm[i].sum() if cm[i].sum() else 0.0
        f1 = 2 * p * r / (p + r) if p + r else 0.0
        per[c] = dict(precision=float(p), recall=float(r), f1=float(f1), support=int(cm[i].sum()))
    ti = [classes.index(t) for t in targets]
    si = classes.index("spare")
    # e_d: a target image not reported as (any) target; e_f: a spare image reported as a target.
    tgt_rows = cm[ti].sum()
    missed = cm[np.ix_(ti, [si])].sum()
    e_d = missed / tgt_rows if tgt_rows else 0.0
    e_f = cm[si, ti].sum() / cm[si].sum() if cm[si].sum() else 0.0
    return dict(
        accuracy=float(np.trace(cm) / cm.sum()),
        per_class=per,
        confusion_matrix=cm.astype(int).tolist(),
        e_d=float(e_d),
        e_f=float(e_f),
    )


def predict(model, x_u8: np.ndarray, mean, std, bs: int = 64) -> np.ndarray:
    model.eval()
    m = torch.tensor(mean).view(1, -1, 1, 1)
    s = torch.tensor(std).view(1, -1, 1, 1)
    preds = []
    with torch.no_grad():
        for i in range(0, len(x_u8), bs):
            xb = (torch.from_numpy(x_u8[i : i + bs]).float() / 255.0 - m) / s
            preds.append(model(xb).argmax(1).numpy())
    return np.concatenate(preds)


def confusion(y, p, k) -> np.ndarray:
    cm = np.zeros((k, k), dtype=np.int64)
    for a, b in zip(y, p):
        cm[a, b] += 1
    return cm


# ---------------------------------------------------------------- training


def train_one(cfg, widths, xtr, ytr, mean, std, seed, epochs, bs, log):
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = Net(cfg["channels"], len(cfg["classes"]), widths, residual=cfg["arch"] == "resnet")
    # channels_last + bfloat16 autocast: oneDNN uses the CPU's AMX/AVX-512 BF16 units, about 3x
    # faster than float32 here. The weights stay float32; evaluation and export are float32.
    model = model.to(memory_format=torch.channels_last)
    steps = (len(xtr) + bs - 1) // bs
    opt = torch.optim.Adam(model.parameters(), lr=5e-4, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=5e-4, total_steps=epochs * steps)
    m = torch.tensor(mean).view(1, -1, 1, 1)
    s = torch.tensor(std).view(1, -1, 1, 1)
    xt = torch.from_numpy(xtr)
    yt = torch.from_numpy(ytr)
    for ep in range(epochs):
        model.train()
        t0 = time.time()
        perm = torch.randperm(len(xt), generator=gen)
        tot, correct, n = 0.0, 0, 0
        for b in range(steps):
            idx = perm[b * bs : (b + 1) * bs]
            xb = (augment(xt[idx], 16, cfg["vflip"], gen) / 255.0 - m) / s
            xb = xb.contiguous(memory_format=torch.channels_last)
            yb = yt[idx]
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=BF16):
                out = model(xb).float()
            loss = F.cross_entropy(out, yb)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_value_(model.parameters(), 0.1)
            opt.step()
            sched.step()
            tot += loss.item() * len(idx)
            correct += (out.argmax(1) == yb).sum().item()
            n += len(idx)
        log(f"  seed {seed} epoch {ep + 1}/{epochs} loss {tot / n:.4f} train-acc {correct / n:.3f} ({time.time() - t0:.0f} s)")
    return model.to(memory_format=torch.contiguous_format)


BF16 = True


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, choices=sorted(PRESETS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--widths", type=int, nargs=6, default=[8, 16, 32, 32, 64, 64])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-export", action="store_true")
    ap.add_argument("--tag", default="", help="suffix for the log file (e.g. for width studies)")
    ap.add_argument("--limit", type=int, default=0, help="smoke test: use only N random training images")
    ap.add_argument("--out", default=str(MODELS), help="where to write <name>.onnx and <name>.json")
    ap.add_argument("--append", action="store_true", help="merge with the seeds already in training/logs/<name>.json")
    ap.add_argument("--fp32", action="store_true", help="train in float32 instead of bfloat16 autocast")
    args = ap.parse_args()
    global BF16
    BF16 = not args.fp32
    torch.set_num_threads(args.threads)
    cfg = PRESETS[args.model]
    name = args.model
    LOGS.mkdir(parents=True, exist_ok=True)
    logf = open(LOGS / f"{name}{args.tag}.log", "a")

    def log(msg):
        print(msg, flush=True)
        logf.write(msg + "\n")
        logf.flush()

    h, w, c, classes = cfg["height"], cfg["width"], cfg["channels"], cfg["classes"]
    t0 = time.time()
    xs, ys, vals = [], [], {}
    for ds in cfg["datasets"]:
        x, y = load_cached(ds, "train", classes, h, w, c)
        xs.append(x)
        ys.append(y)
        vals[ds] = load_cached(ds, "val", classes, h, w, c)
    xtr, ytr = np.concatenate(xs), np.concatenate(ys)
    if args.limit:
        keep = np.random.default_rng(0).permutation(len(xtr))[: args.limit]
        xtr, ytr = xtr[keep], ytr[keep]
    xva = np.concatenate([v[0] for v in vals.values()])
    yva = np.concatenate([v[1] for v in vals.values()])
    log(f"{name}: train {len(xtr)} val {len(xva)} images, input {c}x{h}x{w}, cached in {time.time() - t0:.0f} s")
    # Z-normalisation statistics of the training split (pixel / 255).
    f = xtr.reshape(len(xtr), c, -1).astype(np.float64) / 255.0
    mean = f.mean(axis=(0, 2)).tolist()
    std = f.std(axis=(0, 2)).tolist()
    del f
    log(f"  mean {mean} std {std}")

    # Seeds of earlier invocations (--append) are merged, so seeds can be trained one at a time
    # (interleaved between models on a shared CPU); after every seed the logs and the card are
    # rewritten, and the ONNX file is replaced when the new seed is the best so far.
    log_json = LOGS / f"{name}{args.tag}.json"
    prev = []
    if args.append and log_json.exists():
        old = json.loads(log_json.read_text())
        if old.get("widths") != args.widths or old.get("epochs", args.epochs) != args.epochs:
            raise SystemExit(f"{log_json} holds runs with other widths/epochs; not appending")
        prev = old["runs"]
    runs = list(prev)
    for seed in args.seeds:
        if any(r["seed"] == seed for r in runs):
            raise SystemExit(f"seed {seed} is already in {log_json}")
        ts = time.time()
        model = train_one(cfg, args.widths, xtr, ytr, mean, std, seed, args.epochs, args.batch, log)
        secs = time.time() - ts
        pred = predict(model, xva, mean, std)
        met = metrics(confusion(yva, pred, len(classes)), classes, cfg["targets"])
        by_ds = {}
        for ds, (xv, yv) in vals.items():
            by_ds[ds] = metrics(confusion(yv, predict(model, xv, mean, std), len(classes)), classes, cfg["targets"])
        log(f"  seed {seed}: val accuracy {met['accuracy']:.4f} e_d {met['e_d']:.3f} e_f {met['e_f']:.3f} ({secs:.0f} s)")
        run = dict(seed=seed, train_seconds=secs, validation=met, validation_by_dataset=by_ds)
        runs.append(run)
        accs = np.array([r["validation"]["accuracy"] for r in runs])
        log(f"{name}: val accuracy over {len(runs)} seeds {accs.mean():.4f} +- {accs.std(ddof=1) if len(accs) > 1 else 0:.4f}")
        summary = dict(
            seeds=[r["seed"] for r in runs],
            accuracy_per_seed=accs.tolist(),
            accuracy_mean=float(accs.mean()),
            accuracy_std=float(accs.std(ddof=1)) if len(accs) > 1 else 0.0,
            train_seconds_per_seed=[r["train_seconds"] for r in runs],
        )
        log_json.write_text(json.dumps(dict(widths=args.widths, epochs=args.epochs, summary=summary, runs=runs), indent=1))
        if args.no_export:
            continue
        best_run = max(runs, key=lambda r: r["validation"]["accuracy"])
        n_params = sum(p.numel() for p in model.parameters())
        if best_run is run:
            export(name, cfg, args, (run, model), mean, std, summary, n_params, len(xtr), {k: len(v[0]) for k, v in vals.items()})
        else:
            card_path = Path(args.out) / f"{name}.json"
            card = json.loads(card_path.read_text())
            card["seeds"] = summary
            card_path.write_text(json.dumps(card, indent=2) + "\n")
            log(f"  seed {seed} is not the best; {card_path} keeps seed {card['training']['exported_seed']}, seeds updated")


def export(name, cfg, args, best, mean, std, summary, n_params, n_train, n_val):
    import onnx

    run, model = best
    model.eval()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.onnx"
    dummy = torch.zeros(1, cfg["channels"], cfg["height"], cfg["width"])
    torch.onnx.export(
        model,
        dummy,
        str(path),
        dynamo=False,
        opset_version=17,
        input_names=["input"],
        output_names=["logits"],
        dynamic_axes={"input": {0: "batch"}, "logits": {0: "batch"}},
    )
    m = onnx.load(str(path))
    onnx.checker.check_model(m)
    if m.ir_version > 13:
        raise SystemExit(f"IR version {m.ir_version} > 13")
    # Check the exported graph against PyTorch with onnxruntime when it is installed.
    max_diff = None
    try:
        import onnxruntime as ort

        x = torch.randn(2, cfg["channels"], cfg["height"], cfg["width"])
        with torch.no_grad():
            ref = model(x).numpy()
        got = ort.InferenceSession(str(path)).run(None, {"input": x.numpy()})[0]
        max_diff = float(np.abs(ref - got).max())
    except ImportError:
        pass
    card = dict(
        name=name,
        description=(
            "The paper's ResNet (6 convolution blocks, 3 residual blocks)" if cfg["arch"] == "resnet"
            else "The paper's plain-CNN baseline (the same 6 convolution blocks, no residual blocks)"
        ),
        architecture=dict(kind=cfg["arch"], widths=args.widths, parameters=n_params, dropout=0.3),
        classes=cfg["classes"],
        target_classes=cfg["targets"],
        input=dict(
            name="input",
            layout="NCHW",
            dtype="float32",
            channels=cfg["channels"],
            height=cfg["height"],
            width=cfg["width"],
            color="rgb" if cfg["channels"] == 3 else "gray",
            resize="bilinear (antialiased, Pillow-style convolution), aspect ratio not kept",
            scale=1.0 / 255.0,
            mean=mean,
            std=std,
        ),
        output=dict(name="logits", kind="logits", softmax=False),
        data=dict(
            datasets=cfg["datasets"],
            train_images=n_train,
            val_images=n_val,
            source="shared/data (see its README.md); validation = the val/ split, other locations/groups than train",
            attribution=[ATTRIBUTION[d] for d in cfg["datasets"]],
        ),
        training=dict(
            framework=f"PyTorch {torch.__version__}",
            precision="bfloat16 autocast, channels_last (float32 weights)" if BF16 else "float32",
            optimizer="Adam",
            lr=5e-4,
            schedule="one-cycle (max lr 5e-4)",
            weight_decay=1e-4,
            grad_clip_value=0.1,
            loss="cross entropy",
            epochs=args.epochs,
            batch_size=args.batch,
            augmentation=(
                "reflect padding 16 px + random crop back to the input size, horizontal flips"
                + (", vertical flips" if cfg["vflip"] else "")
            ),
            normalisation="Z-normalisation with the per-channel mean/std of the training split (pixels / 255)",
            machine=f"{platform.processor() or platform.machine()}, {args.threads} CPU threads",
            exported_seed=run["seed"],
            exported_seed_train_seconds=run["train_seconds"],
        ),
        validation=run["validation"],
        validation_by_dataset=run["validation_by_dataset"],
        seeds=summary,
        planner=dict(
            e_d=run["validation"]["e_d"],
            e_f=run["validation"]["e_f"],
            definition="e_d = 1 - recall of the target classes (target image classified spare); "
            "e_f = share of spare images classified as a target; from the validation confusion matrix",
        ),
        onnx=dict(ir_version=m.ir_version, opset=m.opset_import[0].version, max_abs_diff_vs_pytorch=max_diff),
    )
    (out / f"{name}.json").write_text(json.dumps(card, indent=2) + "\n")
    print(f"exported {path} ({path.stat().st_size / 1e6:.2f} MB), IR {m.ir_version}, max diff {max_diff}")


if __name__ == "__main__":
    sys.exit(main())
