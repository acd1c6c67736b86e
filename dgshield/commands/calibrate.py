"""``dgshield calibrate``: choose the belief thresholds epsilon from logged opponent behaviour.

Reads a ``dgshield record`` log of ``--scenario`` and chooses one threshold per hypothesis
family so that a uniformly drawn step of a fresh trajectory leaves the inferred bound with
probability at most ``--alpha`` (split conformal over one random step per trajectory, on a joint
score whose threshold sets every family's epsilon as the same fraction of its uniform belief:
``games.calibration``). ``--holdout FILE`` (another log, e.g. another seed)
reports the out-of-bound rates there, at the calibrated thresholds and at the scenario's own.
``--json`` writes the record (thresholds, method, both rates). Build the scenario with the
result: ``games.scenario(NAME).with_thresholds(thresholds)``.
"""

from __future__ import annotations

import json
from pathlib import Path

from games import scenario as make_scenario

NAME = "calibrate"
HELP = "choose the belief thresholds epsilon from a dgshield record log (split conformal)"
DESCRIPTION = """Choose the belief thresholds epsilon from logged opponent behaviour.

Reads a dgshield record log of --scenario and chooses one threshold per hypothesis family so
that a uniformly drawn step of a fresh trajectory leaves the inferred bound with probability at
most --alpha: split conformal over one random step per trajectory, on a joint score whose
threshold sets every family's epsilon as the same fraction of its uniform belief (a guarantee
for exchangeable trajectories). --holdout reports the out-of-bound rates on another log, at the
calibrated thresholds and at the scenario's own. Use the result with
Scenario.with_thresholds in Python."""


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", required=True, help="scenario name (dgshield scenarios)")
    parser.add_argument("--data", required=True, metavar="FILE.npz",
                        help="a dgshield record log of the scenario")
    parser.add_argument("--alpha", type=float, required=True,
                        help="out-of-bound rate to allow, 0 < alpha < 1")
    parser.add_argument("--holdout", metavar="FILE.npz", default=None,
                        help="another log to report the rates on")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the random step drawn per trajectory (default 0)")
    parser.add_argument("--json", metavar="PATH", default=None,
                        help="write the calibration record as JSON")


def _arrays(path, scenario):
    from .record import load_log

    arrays, meta = load_log(path)
    if meta["scenario"] != scenario.name:
        raise ValueError(f"{path}: a log of {meta['scenario']!r}, expected {scenario.name!r}")
    if meta.get("projected"):
        raise ValueError(f"{path}: the opponent {meta['opponent']!r} was projected onto the "
                         f"inferred bound, so its log cannot show where it leaves the bound; "
                         f"record an unprojected opponent")
    return arrays, meta


def calibrate(scenario, data, alpha: float, *, holdout=None, seed: int = 0) -> dict:
    from games.calibration import calibrate_thresholds, out_of_bound_rates

    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha: expected 0 < alpha < 1, got {alpha}")
    space = scenario.hypotheses
    arrays, meta = _arrays(data, scenario)
    fields = [arrays[k] for k in ("physical", "belief", "opponent_action", "trajectory")]
    chosen = calibrate_thresholds(space, *fields, alpha, seed=seed)
    out = {"scenario": scenario.name, "data": str(data), "data_metadata": meta,
           "calibration": chosen.as_dict(),
           "scenario_thresholds": [float(f.threshold) for f in space.families],
           "calibration_rates": out_of_bound_rates(space, *fields, chosen.thresholds)}
    if holdout is not None:
        held, held_meta = _arrays(holdout, scenario)
        h_fields = [held[k] for k in ("physical", "belief", "opponent_action", "trajectory")]
        out["holdout"] = {"data": str(holdout), "seed": held_meta["seed"],
                          "calibrated": out_of_bound_rates(space, *h_fields, chosen.thresholds),
                          "scenario": out_of_bound_rates(space, *h_fields)}
    return out


def run(args) -> int:
    scenario = make_scenario(args.scenario)
    out = calibrate(scenario, args.data, args.alpha, holdout=args.holdout, seed=args.seed)
    cal = out["calibration"]
    print(f"{scenario.name}: alpha {cal['alpha']} ({cal['method']}; {cal['samples']} samples)")
    for name, eps, own in zip(cal["families"], cal["thresholds"], out["scenario_thresholds"],
                              strict=True):
        print(f"  epsilon[{name}] = {eps:.4f}   (scenario: {own})")
    if not cal["feasible"]:
        print("  infeasible: more than alpha of the actions lie outside every set of a family; "
              "epsilon = 0 (every hypothesis plausible)")
    elif cal["capped"]:
        print("  capped at lambda = 1 (a larger epsilon could empty a family's bound)")
    rates = out["calibration_rates"]
    print(f"  out-of-bound rate on the calibration log: {rates['per_trajectory_step']:.4f} "
          f"per step of a trajectory, {rates['pooled_step']:.4f} pooled")
    if "holdout" in out:
        h = out["holdout"]
        print(f"  held-out log (seed {h['seed']}): {h['calibrated']['per_trajectory_step']:.4f} "
              f"at the calibrated thresholds ({h['calibrated']['pooled_step']:.4f} pooled), "
              f"{h['scenario']['per_trajectory_step']:.4f} at the scenario's")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0
