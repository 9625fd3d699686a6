#!/usr/bin/env python3
"""Writes trail-prior.csv: a synthetic lost-hiker prior over a 2 x 2 km area, 100 x 100 values,
first line the northern edge. Mass concentrates along a winding trail (lost hikers are most often
found near trails and drainages), with a hot spot at a trail junction, a drainage line running
south-east, and a lake in which nobody is found (value 0). Values are relative; the planner
normalises them. Pure Python, no dependencies: `python3 make_trail_prior.py > trail-prior.csv`."""
import math

N = 100
rows = []
for y in range(N):  # y = 0 is the northern edge
    row = []
    for x in range(N):
        u, v = x / N, 1 - y / N  # v = 0 at the southern edge
        trail_v = 0.5 + 0.25 * math.sin(2 * math.pi * u * 1.3)
        trail = math.exp(-((v - trail_v) ** 2) / (2 * 0.04 ** 2))
        drainage = 0.6 * math.exp(-((v - (0.9 - 0.8 * u)) ** 2) / (2 * 0.03 ** 2)) * (u > 0.3)
        junction = 3.0 * math.exp(-((u - 0.62) ** 2 + (v - trail_v) ** 2) / (2 * 0.05 ** 2))
        value = 0.02 + trail + drainage + junction
        if (u - 0.25) ** 2 + (v - 0.2) ** 2 < 0.1 ** 2:
            value = 0.0
        row.append(f"{value:.5f}")
    rows.append(",".join(row))
print("\n".join(rows))
