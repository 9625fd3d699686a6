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


def main():
    out = []
    out.append("| model | data (val) | seeds: val accuracy mean ± std | shipped seed: accuracy | with snow (white) | with snow (thermal) | e_d | e_f | paper |")
    out.append("|---|---|---|---|---|---|---|---|---|")
    paper = {
        "fire": "F1 0.96 each class (test); val acc. 93.8 % mean of 30 seeds",
        "fire_cnn": "—",
        "sar": "accuracy 0.943, 0.897 with snow",
        "sar_cnn": "accuracy 0.731, 0.582 with snow",
    }
    for name in ["fire", "fire_cnn", "sar", "sar_cnn"]:
        card = load(REPO / "models" / f"{name}.json")
        if card is None:
            out.append(f"| {name} | not trained | | | | | | | {paper[name]} |")
            continue
        ev = load(RES / f"{name}_val.json")
        sw = load(RES / f"{name}_val_snow.json")
        st = load(RES / f"{name}_val_snow_thermal.json")
        f = lambda e: f"{e['accuracy']:.3f}" if e else "—"
        data = "fire/val + fire_aerial/val (247)" if name.startswith("fire") else "sar/val (569)"
        out.append(
            f"| {name} | {data} | {seeds(card)} | {f(ev)} (seed {card['training']['exported_seed']}) | {f(sw)} | {f(st)} | "
            f"{card['planner']['e_d']:.3f} | {card['planner']['e_f']:.3f} | {paper[name]} |"
        )
    out.append("")
    for name in ["fire", "fire_cnn", "sar", "sar_cnn"]:
        for suffix, label in [("", ""), ("_snow", " with white snow"), ("_snow_thermal", " with thermal snow")]:
            ev = load(RES / f"{name}{suffix}.json".replace(f"{name}{suffix}", f"{name}_val{suffix}"))
            if ev:
                out.append(f"**{name}{label}** (`detector eval`, {ev['dataset'].replace('/work/shared/data/', 'data/')}; e_d {ev['e_d']:.3f}, e_f {ev['e_f']:.3f})\n")
                out.append(per_class_table(ev))
                out.append("")
    for b in sorted(RES.glob("bench_*.json")):
        rows = json.loads(b.read_text())
        out.append(f"**{b.stem}** (`detector bench`, {rows[0]['format']} frames)\n")
        out.append("| frame | preprocess p50 / p90 / p99 ms | preprocess /s | classify p50 / p90 / p99 ms | classified frames/s |")
        out.append("|---|---|---|---|---|")
        for r in rows:
            p, c = r["preprocess"], r["classify"]
            out.append(
                f"| {r['width']}x{r['height']} | {p['p50_ms']:.2f} / {p['p90_ms']:.2f} / {p['p99_ms']:.2f} | {p['per_second']:.0f} | "
                f"{c['p50_ms']:.2f} / {c['p90_ms']:.2f} / {c['p99_ms']:.2f} | {c['per_second']:.1f} |"
            )
        out.append("")
    print("\n".join(out))


if __name__ == "__main__":
    main()
