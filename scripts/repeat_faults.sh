#!/usr/bin/env bash
# Runs the fault tests (tests/tests/faults.rs) RUNS times in a row and prints, per test, how
# many runs it failed, and the kills each kill test made and how many of them left a half-made
# iceoryx2 service (the window the recovery is for). Not part of the suite: it shows the fault
# tests hold. Each run's log stays in target/repeat-faults/. Figures: docs/recovery.md.
# Usage: bash scripts/repeat_faults.sh [RUNS] [STARTUP_KILLS] [END_KILLS] [TEST FILTER...]
#   (run it alone on the machine: the fault tests compare /dev/shm before and after)
#   RUNS           runs of the whole file (default 20)
#   STARTUP_KILLS  kills per stage while it starts, per run (default 12, as in the suite)
#   END_KILLS      missions per stage killed as they end, per run (default 2, as in the suite)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup.sh
runs="${1:-20}"
export SAR_STARTUP_KILLS="${2:-12}" SAR_END_KILLS="${3:-2}"
shift $(($# < 3 ? $# : 3))
cargo build --workspace --bins --tests --quiet
logs="target/repeat-faults"
rm -rf "$logs" && mkdir -p "$logs"
started=$SECONDS
for run in $(seq 1 "$runs"); do
  if cargo test -p vehicle-tests --test faults -- --test-threads 1 --nocapture "$@" \
    > "$logs/run$run.log" 2>&1; then
    echo "run $run: passed ($((SECONDS - started)) s so far)"
  else
    echo "run $run: FAILED ($((SECONDS - started)) s so far); its log follows"
    grep -E "^test .* FAILED|panicked" "$logs/run$run.log" | head -20 || true
  fi
done
python3 - "$logs" "$runs" <<'PY'
import collections, pathlib, re, sys
logs, runs = pathlib.Path(sys.argv[1]), int(sys.argv[2])
failed, passed = collections.Counter(), collections.Counter()
kills = collections.defaultdict(lambda: [0, 0])
leaked = collections.Counter()
for f in sorted(logs.glob("run*.log")):
    text = f.read_text(errors="replace")
    # --nocapture interleaves the tests' own lines with the harness's, so no line anchors.
    names = set(re.findall(r"test (\S+) \.\.\. ", text))
    failing = set(re.findall(r"^---- (\S+) stdout ----", text, re.M))
    for name in names:
        (failed if name in failing else passed)[name] += 1
    for stage, n, hit in re.findall(r"(\w+): (\d+) kills in start-up .*?, (\d+) left a half-made service", text, re.M):
        kills[f"{stage} start-up"][0] += int(n)
        kills[f"{stage} start-up"][1] += int(hit)
    for stage, n in re.findall(r"(\w+): killed in (\d+) of \d+ mission ends", text, re.M):
        kills[f"{stage} mission end"][0] += int(n)
    for stage, n in re.findall(r"(\w+): start-up kills leaked (\d+) listener event segment", text, re.M):
        leaked[stage] += int(n)
print(f"\n{runs} runs of tests/tests/faults.rs")
print(f"{'test':58} {'failed':>6} {'passed':>6}")
for name in sorted(set(failed) | set(passed)):
    print(f"{name:58} {failed[name]:6} {passed[name]:6}")
print(f"\n{'kills':24} {'made':>6} {'left half-made':>15}")
for what, (n, hit) in sorted(kills.items()):
    print(f"{what:24} {n:6} {hit:15}")
for stage, n in sorted(leaked.items()):
    print(f"{stage}: start-up kills leaked {n} listener event segment(s) in /dev/shm (docs/recovery.md)")
sys.exit(1 if failed else 0)
PY
