#!/usr/bin/env bash
# Seeds one at a time, interleaved between models, each merged into its card (--append), so an
# interrupted run still leaves every finished model exported. Used when the CPU is shared.
set -euo pipefail
cd "$(dirname "$0")/.."
py="nice -n 19 training/.venv/bin/python training/train.py"
$py --model sar --seeds 0
$py --model fire_cnn --seeds 0
$py --model sar_cnn --seeds 0
$py --model sar --seeds 1 --append
$py --model fire_cnn --seeds 1 --append
$py --model sar_cnn --seeds 1 --append
$py --model sar --seeds 2 --append
$py --model fire_cnn --seeds 2 --append
$py --model sar_cnn --seeds 2 --append
