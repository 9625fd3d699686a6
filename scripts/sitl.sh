#!/usr/bin/env bash
# Flies missions/mavlink-sitl.toml with a MAVLink autopilot: the test harness
# (tests/harness/mavlink_vehicle.py, a PX4-like vehicle on MAVSDK's server plug-ins) plays the
# flight controller 50 times faster than real time, sending to udp 14540 as PX4 SITL does, and
# launch runs the vehicle's stages with the autopilot stage beside them. Extra arguments go to
# launch. The harness' event log and output land in out/mavlink-sitl/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup.sh
cargo build --release --quiet -p camera -p detector -p planner -p telemetry -p autopilot -p launch --bins
mission=missions/mavlink-sitl.toml
out=out/mavlink-sitl
mkdir -p "$out"
# The vehicle hovers over the centre of the mission's start cell at 60 m when the search begins
# (latitude, longitude, home altitude above sea level); a test checks it against the mission.
home="42.3869140,-72.5299076,100"
python3 tests/harness/mavlink_vehicle.py --connect udpout://127.0.0.1:14540 --home "$home" \
  --altitude 60 --speed 20 --time-scale 50 --log "$out/harness.jsonl" >"$out/harness.out" 2>&1 &
harness=$!
trap 'kill "$harness" 2>/dev/null || true; wait "$harness" 2>/dev/null || true' EXIT
for _ in $(seq 100); do
  grep -q ready "$out/harness.out" 2>/dev/null && break
  kill -0 "$harness" 2>/dev/null || { cat "$out/harness.out" >&2; exit 1; }
  sleep 0.1
done
grep -q ready "$out/harness.out" || { echo "sitl: the harness did not start" >&2; exit 1; }
target/release/launch "$mission" "$@"
