"""``dgshield record``: log opponent behaviour for calibrating the belief thresholds.

Runs ``--ego`` against ``--opponent`` (any registry names) on ``--trials`` seeded trials and
writes every step a trial was running: the physical state and belief the opponent acted from, the
opponent's applied action (unprojected: record an opponent the simulator does not project, or
the log only shows the bound), the trial id and the step, and per trial the opponent's true
type and goal when it has them (``hidden_type`` / ``hidden_goal``; -1 otherwise).

The file is a NumPy ``.npz`` without pickles (``numpy.load(..., allow_pickle=False)``) with a
``metadata`` entry (JSON: scenario, its families and thresholds, ego, opponent, seed, trials,
library version and commit). ``dgshield calibrate --data FILE`` reads it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from games import scenario as make_scenario

NAME = "record"
HELP = "log states, beliefs and opponent actions of seeded trials (for dgshield calibrate)"
DESCRIPTION = """Log opponent behaviour for calibrating the belief thresholds epsilon.

Runs --ego against --opponent on --trials seeded trials and writes, for every step a trial was
running, the physical state and belief the opponent acted from, the opponent's applied action,
the trial and the step, and per trial the opponent's true type and goal when it has them (-1
otherwise). Record an opponent the simulator does not project onto the inferred bound (a
projected one never leaves it). The file is a NumPy .npz without pickles, with a metadata entry
(scenario, families and thresholds, ego, opponent, seed, trials, library version and commit);
dgshield calibrate reads it."""
FORMAT = "dgshield-opponent-log-1"


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", required=True, help="scenario name (dgshield scenarios)")
    parser.add_argument("--ego", default="lane-keep", help="the ego driving (default lane-keep)")
    parser.add_argument("--opponent", default="noisily-rational",
                        help="the opponent to record (default noisily-rational)")
    parser.add_argument("--trials", type=int, default=1000,
                        help="number of seeded trials (default 1000)")
    parser.add_argument("--seed", type=int, default=1,
                        help="seed of the trials (default 1; keep the tables' seed 0 for "
                             "evaluation)")
    parser.add_argument("--out", required=True, metavar="FILE.npz", help="the log to write")


def record(scenario, ego_name: str, opponent_name: str, *, trials: int, seed: int) -> dict:
    """The arrays and metadata of a log (see the module docstring)."""
    from games.simulate import simulate

    from ..evaluation import library_info
    from ..registry import make_ego, make_opponent

    if int(trials) < 1:
        raise ValueError(f"trials: expected >= 1, got {trials}")
    ego, opponent = make_ego(ego_name, scenario), make_opponent(opponent_name, scenario)
    result = simulate(scenario, ego, opponent, seed=seed, trials=np.arange(int(trials)),
                      record=True)
    steps = result.active_steps
    rows = [(k, t) for k in range(result.num_trials) for t in range(int(steps[k]))]
    k_idx, t_idx = (np.array(a, dtype=np.int64) for a in zip(*rows, strict=True))
    n = result.num_trials
    hidden = {name: np.asarray(getattr(opponent, f"hidden_{name}", np.full(n, -1)),
                               dtype=np.int64).reshape(n) for name in ("type", "goal")}
    space = scenario.hypotheses
    meta = {"format": FORMAT, "scenario": scenario.name, "ego": ego_name,
            "opponent": opponent_name, "projected": bool(opponent.projected), "seed": int(seed),
            "trials": int(n),
            "families": [{"name": f.name, "hypotheses": list(f.names),
                          "threshold": float(f.threshold)} for f in space.families],
            "library": library_info()}
    return {"physical": result.physical[k_idx, t_idx], "belief": result.belief[k_idx, t_idx],
            "opponent_action": result.opponent_controls[k_idx, t_idx],
            "trajectory": result.trials[k_idx], "step": t_idx,
            "trial": result.trials, "true_type": hidden["type"], "true_goal": hidden["goal"],
            "outcome": result.outcome, "metadata": np.array(json.dumps(meta))}


def load_log(path) -> tuple[dict, dict]:
    """``(arrays, metadata)`` of a ``dgshield record`` file, with a clear error otherwise."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(str(arrays.pop("metadata")))
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{path}: expected a dgshield record file (.npz with metadata), got an "
                         f"unreadable file ({exc})") from exc
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: expected format {FORMAT!r}, got {meta.get('format')!r}")
    needed = ("physical", "belief", "opponent_action", "trajectory")
    missing = [k for k in needed if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    return arrays, meta


def run(args) -> int:
    scenario = make_scenario(args.scenario)
    log = record(scenario, args.ego, args.opponent, trials=args.trials, seed=args.seed)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **log)
    meta = json.loads(str(log["metadata"]))
    if meta["projected"]:
        print("note: the opponent is projected onto the inferred bound by the simulator; its "
              "log never leaves the bound")
    print(f"recorded {log['trajectory'].size} steps of {meta['trials']} trials "
          f"({args.ego} vs {args.opponent}, seed {args.seed}) -> {out}")
    return 0
