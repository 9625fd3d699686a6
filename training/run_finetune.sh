#!/usr/bin/env bash
# Fine-tunes and exports the pretrained-backbone models (finetune.py), one after another, at the
# lowest CPU priority. Seeds and epochs are what the shared 2-core CPU allowed in one session
# (sar_effnet's second seed was stopped once its first fell well below the thermal ResNet).
# Usage: nohup training/run_finetune.sh > training/logs/run_finetune.out 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
py=training/.venv/bin/python
mkdir -p training/logs
nice -n 19 $py training/finetune.py --model fire_effnet --seeds 0 1 2 --epochs 5
nice -n 19 $py training/finetune.py --model sar_effnet --seeds 0 --epochs 5
nice -n 19 $py training/finetune.py --model sar_rgb_effnet --seeds 0 1 --epochs 6
