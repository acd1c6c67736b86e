#!/usr/bin/env bash
# Issue 21's target: a 1000-trial shielded-MPC table2 cell on the Ray backend with 2 workers
# within 1.15x of --workers 2's wall time, measured in the same run (one machine, back to back).
# Measured 2026-12-18: ratio 0.963, identical rows (docs/benchmarks.md). Needs the Ray extra (pip install -c constraints.txt -e ".[ray]") and a quiet
# machine with 2 free cores; takes the wall time of four 1000-trial cells.
# Usage: bash docs/sweeps/ray_vs_workers.sh [TRIALS] [OPPONENT]
# Each wall time is the whole command's (the Ray instance's start included), in the order
# workers, ray, ray, workers, so that a drift of the machine's load falls on both sides alike;
# the rows of all four runs must be equal in every result field.
set -euo pipefail
cd "$(dirname "$0")/../.."
trials=${1:-1000}
opponent=${2:-belief-adversary}
out=${OUT:-/tmp/ray_vs_workers}
mkdir -p "$out"
.venv/bin/dgshield build > /dev/null  # the C builds happen here, not inside the first timed run
cell=(table2 --egos mpc+deception-game --opponents "$opponent" --trials "$trials" --no-progress)
declare -A wall
for run in workers-1 ray-1 ray-2 workers-2; do
  case $run in
    workers-*) flags=(--workers 2) ;;
    ray-*) flags=(--backend ray --workers 2) ;;
  esac
  s=$(date +%s.%N)
  .venv/bin/dgshield "${cell[@]}" "${flags[@]}" --json "$out/$run.json" --log "$out/$run.log.jsonl" \
    > "$out/$run.txt" 2> "$out/$run.err"
  wall[$run]=$(echo "$(date +%s.%N) - $s" | bc)
  echo "$run wall_s ${wall[$run]}"
done
.venv/bin/python - "$out" "${wall[workers-1]}" "${wall[workers-2]}" "${wall[ray-1]}" "${wall[ray-2]}" <<'PY'
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
w1, w2, r1, r2 = map(float, sys.argv[2:])


def results(name):
    rows = json.loads((out / f"{name}.json").read_text())
    return [{k: v for k, v in r.items() if k not in ("timing", "backend")} for r in rows]


same = all(results(n) == results("workers-1") for n in ("workers-2", "ray-1", "ray-2"))
ratio = (r1 + r2) / (w1 + w2)
print(json.dumps({"workers_wall_s": [w1, w2], "ray_wall_s": [r1, r2], "ratio": round(ratio, 3),
                  "target": 1.15, "passed": ratio <= 1.15, "identical_results": same}))
PY
