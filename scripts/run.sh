#!/usr/bin/env bash
# The main job on shipped defaults: flies the default mission (missions/default.toml) with the
# vehicle's stages under launch: the shipped thermal model on real validation frames.
# Extra arguments go to launch (e.g. another mission file). The study is `planner bench`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup.sh
cargo build --release --quiet -p camera -p detector -p planner -p telemetry -p ground -p launch --bins
exec target/release/launch "$@"
