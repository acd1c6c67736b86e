"""Why the recovering shielded MPC still fails against the unmodelled adversary.

Usage (repository root): python docs/sweeps/recovery_diagnosis.py TRIALS SEED [OVERRIDES_JSON]
e.g. `python docs/sweeps/recovery_diagnosis.py 200 1 {"recovery": {"hold_steps": 20}}`
(the 2026-12-18 diagnosis ran the then-default hold of 20 steps on seed 1)."""
import json
import sys

import numpy as np

import games
from dgshield.registry import make_ego, make_opponent
from dgshield.threads import limit_blas_threads
from games.simulate import simulate

limit_blas_threads()
sc = games.scenario("crossing-18d")
n, seed = int(sys.argv[1]), int(sys.argv[2])
overrides = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
ego = make_ego("mpc+deception-game", sc, shield_overrides=overrides)
opp = make_opponent("belief-adversary-unmodeled", sc)
rec_hist = []
orig_act = ego.act
def act(z, t):
    d = orig_act(z, t)
    rec_hist.append(np.asarray(ego.last_decision.recovering).copy())
    return d
ego.act = act
res = simulate(sc, ego, opp, seed=seed, trials=np.arange(n), record=True)
R = np.stack(rec_hist, axis=1)  # (N, T)
failed = res.failed
print("fail", failed.mean(), "complete", res.completed.mean())
fv = res.first_violation_step
for k in np.flatnonzero(failed)[:40]:
    e = int(res.end_step[k]) - 1
    released = int(np.sum(np.diff(R[k, :e + 1].astype(int)) == -1))
    print(f"trial {k}: first violation {fv[k]}, first recovery {res.first_recovery_step[k]}, "
          f"end {e}, recovering at end {bool(R[k, e])}, recovering steps "
          f"{int(R[k, :e + 1].sum())}, released then re-entered {released}, "
          f"v_end {res.physical[k, e, 2]:.1f}")
