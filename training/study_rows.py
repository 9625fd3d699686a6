#!/usr/bin/env python3
"""README rows: the study's mean time to find with each model card's own rates.

Reads `planner bench --json` outputs (one per card, and optionally one at the paper's assumed
rates) and prints one Markdown row per scenario and rate set. Standard library only.

Usage: python3 training/study_rows.py paper=out/study/paper.json fire_effnet=out/study/card-fire_effnet.json ...
"""

import json
import sys

PLANNERS = ["zigzag", "lin-goodrich", "windowing-w3", "gain-rate"]


def main():
    print("| rates | scenario | e_d | e_f | floor s | " + " | ".join(f"{p} s" for p in PLANNERS) + " | gain-rate / floor | gain-rate found |")
    print("|---|---|---|---|---|" + "---|" * len(PLANNERS) + "---|---|")
    for arg in sys.argv[1:]:
        label, path = arg.split("=", 1)
        doc = json.load(open(path))
        for name, sc in doc["scenarios"].items():
            sensor = sc["parameters"]["sensor"]
            pl = sc["planners"]
            cells = [f"{pl[p]['censored_mean_time_s']:.0f}" if p in pl else "–" for p in PLANNERS]
            g = pl["gain-rate"]
            ratio = g["ratio_to_floor"]
            print(
                f"| {label} | {name.split('+')[0]} | {sensor['e_d']:.3f} | {sensor['e_f']:.3f} | {sc['floor']['censored_mean_time_s']:.0f} | "
                + " | ".join(cells)
                + f" | {ratio['ratio']:.3f} ± {ratio['std_error']:.3f} | {100 * g['found_rate']:.1f} % |"
            )


if __name__ == "__main__":
    main()
