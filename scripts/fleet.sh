#!/usr/bin/env bash
# Three vehicles, one search, on this machine: a zenoh router (`ground router`), a ground station
# following the whole fleet (http://127.0.0.1:8080), and one `launch` per vehicle with its own
# mission file (missions/fleet/uav1.toml, uav2.toml, uav3.toml). The vehicles share every look
# through the router and stop together when one of them finds the hiker. Ctrl-C stops all.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup.sh
cargo build --release --quiet -p camera -p detector -p planner -p telemetry -p ground -p launch --bins
mkdir -p out/fleet
pids=()
stop() {
    for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
    wait 2>/dev/null || true
}
trap stop EXIT
target/release/ground router --listen tcp/127.0.0.1:7446 > out/fleet/router.log 2>&1 &
pids+=($!)
target/release/ground --mode client --connect tcp/127.0.0.1:7446 --http 127.0.0.1:8080 \
    > out/fleet/ground.log 2>&1 &
pids+=($!)
echo "ground station: http://127.0.0.1:8080 (logs in out/fleet/)"
vehicles=(uav1 uav2 uav3)
launches=()
for v in "${vehicles[@]}"; do
    target/release/launch --no-progress "missions/fleet/$v.toml" > "out/fleet/$v.log" 2>&1 &
    launches+=($!)
    pids+=($!)
done
status=0
for i in "${!vehicles[@]}"; do
    wait "${launches[$i]}" || status=$?
    echo "== ${vehicles[$i]} (out/fleet/${vehicles[$i]}.log)"
    sed -n '/^mission /,$p' "out/fleet/${vehicles[$i]}.log"
done
exit "$status"
