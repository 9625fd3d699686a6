#!/usr/bin/env bash
# Trains and exports every shipped model, one after another, at the lowest CPU priority.
# (Baselines: 2 seeds, as the shared 2-core CPU allowed in the first session.)
# Usage: nohup training/run_all.sh > training/logs/run_all.out 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
py=training/.venv/bin/python
mkdir -p training/logs
nice -n 19 $py training/train.py --model fire --seeds 0 1 2
nice -n 19 $py training/train.py --model sar --seeds 0 1 2
nice -n 19 $py training/train.py --model fire_cnn --seeds 0 1
nice -n 19 $py training/train.py --model sar_cnn --seeds 0 1
