#!/usr/bin/env python3
"""Markdown tables for detector/README.md from the model cards and `detector eval --json` files.

Usage: python3 training/report.py   (standard library only)
"""

import json
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RES = REPO / "detector" / "results"


def load(p):
    p = Path(p)
    return json.loads(p.read_text()) if p.exists() else None


def seeds(card):
    s = card["seeds"]
    n = len(s["seeds"])
    return f"{s['accuracy_mean']:.3f} ± {s['accuracy_std']:.3f} (n={n})" if n > 1 else f"{s['accuracy_mean']:.3f} (n=1)"


def quantiles(timing):
    """A benchmark timing's p50 / p90 / p99 in milliseconds, as the tables print it."""
    return f"{timing['p50_ms']:.2f} / {timing['p90_ms']:.2f} / {timing['p99_ms']:.2f}"


def per_class_table(ev):
    rows = ["| class | precision | recall | F1 | support |", "|---|---|---|---|---|"]
    for name, m in ev["per_class"]:
        rows.append(f"| {name} | {m['precision']:.3f} | {m['recall']:.3f} | {m['f1']:.3f} | {m['support']} |")
    rows.append(f"| accuracy | | | {ev['accuracy']:.3f} | {ev['images']} |")
    cm = ev["confusion_matrix"]
    rows.append("")
    rows.append("| true \\ predicted | " + " | ".join(cm["classes"]) + " |")
    rows.append("|---|" + "---|" * len(cm["classes"]))
    for c, r in zip(cm["classes"], cm["counts"]):
        rows.append(f"| {c} | " + " | ".join(map(str, r)) + " |")
    return "\n".join(rows)


MODELS = ["fire", "fire_cnn", "fire_effnet", "sar", "sar_cnn", "sar_effnet", "sar_rgb_effnet"]


def f1s(card):
    """Per-class F1 of the shipped seed, and mean ± std over seeds when the card has them."""
    per = card["validation"]["per_class"]
    s = card["seeds"]
    if "f1_mean" in s and len(s["seeds"]) > 1:
        return ", ".join(f"{c} {per[c]['f1']:.2f} ({s['f1_mean'][c]:.2f} ± {s['f1_std'][c]:.2f})" for c in per)
    return ", ".join(f"{c} {per[c]['f1']:.2f}" for c in per)


def main():
    out = []
    out.append(
        "| model | data (val) | seeds: val accuracy mean ± std | shipped seed: accuracy | F1 per class: shipped (seeds) "
        "| with snow (white) | with snow (thermal) | threshold | e_d | e_f | T; ECE before → after | paper |"
    )
    out.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    paper = {
        "fire": "F1 0.96 each class (test); val acc. 93.8 % mean of 30 seeds",
        "fire_effnet": "F1 0.96 each class (test)",
        "sar": "accuracy 0.943, 0.897 with snow",
        "sar_effnet": "accuracy 0.943 (RGB), 0.897 with snow",
        "sar_rgb_effnet": "accuracy 0.943, 0.897 with snow",
        "sar_cnn": "accuracy 0.731, 0.582 with snow",
    }
    for name in MODELS:
        card = load(REPO / "models" / f"{name}.json")
        if card is None:
            continue
        ev = load(RES / f"{name}_val.json")
        sw = load(RES / f"{name}_val_snow.json")
        st = load(RES / f"{name}_val_snow_thermal.json")
        f = lambda e: f"{e['accuracy']:.3f}" if e else "—"  # noqa: E731
        val = card["data"]["val_images"]
        data = " + ".join(f"{k}/val" for k in val) + f" ({sum(val.values()) if isinstance(val, dict) else val})"
        cal = card.get("calibration")
        cal_s = f"{cal['temperature']:.2f}; {cal['ece_before']:.3f} → {cal['ece_after']:.3f}" if cal else "—"
        pl = card["planner"]
        out.append(
            f"| {name} | {data} | {seeds(card)} | {f(ev)} (seed {card['training']['exported_seed']}) | {f1s(card)} | {f(sw)} | {f(st)} | "
            f"{pl.get('threshold', 0.5)} | {pl['e_d']:.3f} | {pl['e_f']:.3f} | {cal_s} | {paper.get(name, '—')} |"
        )
    out.append("")
    for name in MODELS:
        for suffix, label in [("", ""), ("_snow", " with white snow"), ("_snow_thermal", " with thermal snow")]:
            ev = load(RES / f"{name}{suffix}.json".replace(f"{name}{suffix}", f"{name}_val{suffix}"))
            if ev:
                out.append(f"**{name}{label}** (`detector eval`, {ev['dataset'].replace('/work/shared/data/', 'data/')}; e_d {ev['e_d']:.3f}, e_f {ev['e_f']:.3f})\n")
                out.append(per_class_table(ev))
                out.append("")
    for b in sorted(RES.glob("bench_*.json")):
        rows = json.loads(b.read_text())
        if "classify_frame" in rows[0]:
            out.append(f"**{b.stem}** (`detector bench --tile-overlap`, {rows[0]['format']} frames)\n")
            out.append("| frame | tiles | classify_frame p50 / p90 / p99 ms | frames/s | one run per tile p50 / p90 / p99 ms |")
            out.append("|---|---|---|---|---|")
            for r in rows:
                c, t = r["classify_frame"], r["per_tile"]
                out.append(
                    f"| {r['width']}x{r['height']} | {r['tiles']} | {quantiles(c)} | "
                    f"{c['per_second']:.1f} | {quantiles(t)} |"
                )
            out.append("")
            continue
        out.append(f"**{b.stem}** (`detector bench`, {rows[0]['format']} frames)\n")
        out.append("| frame | preprocess p50 / p90 / p99 ms | preprocess /s | classify p50 / p90 / p99 ms | classified frames/s |")
        out.append("|---|---|---|---|---|")
        for r in rows:
            p, c = r["preprocess"], r["classify"]
            out.append(
                f"| {r['width']}x{r['height']} | {quantiles(p)} | {p['per_second']:.0f} | "
                f"{quantiles(c)} | {c['per_second']:.1f} |"
            )
        out.append("")
    print("\n".join(out))


if __name__ == "__main__":
    main()
