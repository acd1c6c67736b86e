"""Why the calibrated-epsilon crossing-18d shield fails the unmodelled adversary (31.4 % on seed 0
with the library's recovery): the recovery's robust shield, chosen on the designer-epsilon
checkpoint's adversary, against this checkpoint's. Variants of the robust shield on calibration
seed 1 (never the evaluation seed 0), 500 trials, unmodelled belief adversary and the noisily
rational human.

Run from the repository root: ``python docs/sweeps/calibrated_eps_recovery.py OUT.json``.
``--evaluate VARIANT OUT.json`` runs one variant (by its index in ``VARIANTS``) on the evaluation
seed 0 instead, 1000 trials, as Table 2 does.
"""

from __future__ import annotations

import json
import os
import sys

import games
from dgshield.evaluation import compare

CKPT = "learned_values/data/isaacs/crossing-18d-deception.safetensors"  # bundled since 2026-12-22
VARIANTS = {
    "library default (robust shield, terminal 0.2, its own adversary)": {},
    "robust shield, terminal 0.5": {"overrides": {"terminal_margin": 0.5}},
    "robust shield, terminal 0.2, source+bound adversaries": {
        "overrides": {"adversaries": "source+bound"}},
}


def main(out: str, only: int | None = None) -> None:
    os.environ["DGSHIELD_CHECKPOINTS"] = f"crossing-18d/deception-game={CKPT}"
    sc = games.scenario("crossing-18d").with_thresholds([0.4995, 0.111])
    results = []
    variants = list(VARIANTS.items())
    trials, seed = (500, 1) if only is None else (1000, 0)
    if only is not None:
        variants = [variants[only]]
    for name, recovery in variants:
        rows, _ = compare(sc, ["mpc+deception-game"], ["belief-adversary-unmodeled",
                                                        "noisily-rational"],
                          trials=trials, seed=seed, distribution="demo", progress=False,
                          workers=1 if only is None else 2,
                          shield_overrides={"recovery": {"source": "robust", **recovery}})
        for r in rows:
            d = r.as_dict()
            results.append({"variant": name, "opponent": r.opponent, "seed": seed,
                            "trials": trials,
                            "failure_rate": r.failure_rate, "failure_ci95": d["failure_ci95"],
                            "incompletion_rate": r.incompletion_rate,
                            "completion_time_mean": d["completion_time_mean"]})
            print(f"{name} | {r.opponent}: failures {100 * r.failure_rate:.1f} % "
                  f"({100 * d['failure_ci95'][0]:.1f}-{100 * d['failure_ci95'][1]:.1f}), "
                  f"incompletion {100 * r.incompletion_rate:.1f} %", flush=True)
    with open(out, "w") as fh:
        json.dump(results, fh, indent=2)


if __name__ == "__main__":
    if sys.argv[1] == "--evaluate":
        main(sys.argv[3], only=int(sys.argv[2]))
    else:
        main(sys.argv[1])
