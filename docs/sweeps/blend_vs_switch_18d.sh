#!/bin/bash
cd "$(dirname "$0")/../.."
for spec in '{"mode": "blend"}' '{}'; do
  echo "== $spec"
  OPENBLAS_NUM_THREADS=1 .venv/bin/python - "$spec" <<'PY'
import sys, json, time
import games
from dgshield.evaluation import compare
sc = games.scenario("crossing-18d")
ov = json.loads(sys.argv[1])
t = time.time()
rows = compare(sc, ["mpc+deception-game"], ["belief-adversary", "noisily-rational"], trials=200, seed=1, progress=False, shield_overrides=ov)[0]
for r in rows:
    print(r.opponent, f"fail {r.failure_rate:.3f} incompl {r.incompletion_rate:.3f} interv {r.intervention_rate:.3f} time {r.completion_time_mean:.2f}", round(time.time() - t))
PY
done
