#!/bin/bash
# recovery variants, calibration seed 1, 200 trials, vs unmodelled and noisily rational
cd "$(dirname "$0")/../.."
for spec in '{"recovery": {"hold_steps": 1000}}' '{"recovery": {"hold_steps": 1000, "overrides": {"terminal_margin": 0.5}}}' '{"recovery": {"hold_steps": 1000, "overrides": {"monitor": "value", "margin": 1e9}}}'; do
  echo "== $spec"
  OPENBLAS_NUM_THREADS=1 .venv/bin/python - "$spec" <<'PY'
import sys, json, time
import games
from dgshield.evaluation import compare
sc = games.scenario("crossing-18d")
ov = json.loads(sys.argv[1])
t = time.time()
rows = compare(sc, ["mpc+deception-game"], ["belief-adversary-unmodeled", "noisily-rational"], trials=200, seed=1, progress=False, shield_overrides=ov)[0]
for r in rows:
    print(r.opponent, f"fail {r.failure_rate:.3f} incompl {r.incompletion_rate:.3f} recov {r.recovery_rate:.3f} time {r.completion_time_mean:.2f}", round(time.time() - t))
PY
done
echo "== baseline recovery off"
OPENBLAS_NUM_THREADS=1 .venv/bin/python - <<'PY'
import time
import games
from dgshield.evaluation import compare
sc = games.scenario("crossing-18d")
t = time.time()
rows = compare(sc, ["mpc+deception-game"], ["belief-adversary-unmodeled", "noisily-rational"], trials=200, seed=1, progress=False, shield_overrides={"recovery": False})[0]
for r in rows:
    print(r.opponent, f"fail {r.failure_rate:.3f} incompl {r.incompletion_rate:.3f} time {r.completion_time_mean:.2f}", round(time.time() - t))
PY
