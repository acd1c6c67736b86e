"""``dgshield table2``: the paper's Table 2 (crossing-18d, learned policies) on seeded trials.

Ego policies (rows of the JSON, ``ego``): ``map``, ``contingency``, ``robust``, ``deception-game``
(the learned ISAACS policies, as the paper), ``mpc`` (the MPC planner unshielded) and
``mpc+deception-game`` (the MPC shielded by the learned Deception Game value with the shield
configuration stored in its checkpoint by ``dgshield calibrate-shield``: the same shield as
``dgshield compare --ego mpc+deception-game``; ``--terminal-margin`` / ``--horizon`` /
``--monitor`` override it explicitly, and every row records what ran). Opponents
(``opponent``): ``belief-adversary`` (learned, projected onto the inferred bound: modelled),
``belief-adversary-unmodeled`` (the same, unprojected), ``physical-adversary`` (the learned
non-belief adversary of the robust game) and ``noisily-rational``.

Every cell runs the same ``--trials`` starts of the demo distribution (seeded), 10 s time limit.
The printed table shows failure rate (incompletion rate) and completion time mean +- std; the JSON
rows are those of ``dgshield compare``.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

from games import scenario as make_scenario

from ..evaluation import compare, format_ci
from ..registry import ego_names
from ..runlog import EvaluationInterrupted, add_log_arguments, interrupted_message, open_log
from .compare import (
    add_backend_arguments,
    add_shield_override_arguments,
    backend_options,
    shield_overrides,
)
from .scenario_options import add_thresholds_argument, apply_thresholds

NAME = "table2"
HELP = "reproduce the paper's Table 2 on crossing-18d with the bundled learned policies"
DESCRIPTION = """The paper's Table 2 (crossing-18d, learned policies) on seeded trials.

Ego policies: map, contingency, robust, deception-game (the learned ISAACS policies, as in the
paper), mpc (the MPC planner unshielded) and mpc+deception-game (the MPC shielded by the learned
Deception Game value with the shield configuration stored in its checkpoint by dgshield
calibrate-shield, the same shield as dgshield compare --ego mpc+deception-game; the override
flags replace parts of it, and every row records what ran) and, when named in --egos, mpc-vc
(the MPC whose first control must keep the learned Q(z, u_0) >= margin, the critic linearised
per solve, with the same shield behind it). Opponents: belief-adversary
(learned, projected onto the inferred bound: modelled), belief-adversary-unmodeled (the same,
unprojected), physical-adversary (the learned non-belief adversary of the robust game) and
noisily-rational.

Every cell runs the same --trials seeded starts of the demo distribution, with a 10 s time
limit. The table shows the failure rate (incompletion rate) and the completion time mean +- std;
the JSON rows are those of dgshield compare."""

EGOS = ("map", "contingency", "robust", "deception-game", "mpc", "mpc+deception-game")
# on request only: the value-constrained MPC is not one of the paper's rows (a few ms per solve
# with the critic linearised outside the NLP, docs/value_constraint.md)
OPTIONAL_EGOS = ("mpc-vc",)
OPPONENTS = ("belief-adversary", "belief-adversary-unmodeled", "physical-adversary",
             "noisily-rational")


def _subset(text: str | None, allowed: tuple[str, ...], what: str,
            optional: tuple[str, ...] = ()) -> list[str]:
    if text is None:
        return list(allowed)
    allowed = allowed + optional
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise ValueError(f"{what}: expected a comma-separated subset of {list(allowed)}, got "
                         f"{text!r}")
    return names


def add_cell_arguments(parser, egos_help: str, opponents: tuple[str, ...]) -> None:
    """``--trials``, ``--seed``, ``--egos`` (``egos_help``), ``--opponents`` (a subset of
    ``opponents``), ``--json``, ``--workers`` and the backend's of the paper-table commands."""
    parser.add_argument("--trials", type=int, default=1000, help="trials per cell (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials (default 0)")
    parser.add_argument("--egos", default=None, help=egos_help)
    parser.add_argument("--opponents", default=None,
                        help="comma-separated subset of " + ", ".join(opponents)
                        + " (default: all)")
    parser.add_argument("--json", metavar="PATH",
                        help="write the rows as a JSON list (default: not written)")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    add_backend_arguments(parser)


def add_arguments(parser) -> None:
    add_cell_arguments(parser, "comma-separated subset of " + ", ".join(EGOS + OPTIONAL_EGOS)
                       + " (default: all but " + ", ".join(OPTIONAL_EGOS) + ", the value-"
                       "constrained MPC, not one of the paper's rows)", OPPONENTS)
    parser.add_argument("--distribution", default="demo",
                        help="initial-state distribution (default demo, the authors' evaluation "
                             "starts)")
    add_shield_override_arguments(parser)  # mpc+deception-game: the checkpoint's shield
    add_thresholds_argument(parser)  # a checkpoint trained with dgshield train --thresholds
    parser.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                        help="evaluate this checkpoint in place of a bundled one, e.g. "
                             "crossing-18d/deception-game=runs/18d/model.safetensors "
                             "(repeatable; sets DGSHIELD_CHECKPOINTS for the workers too; "
                             "default: the bundled checkpoints)")
    add_log_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def format_table2(rows, egos, opponents) -> str:
    cells = {(r.ego, r.opponent): r for r in rows}
    width = 22
    head = f"{'opponent':<28}" + "".join(f"{e:>{width}}" for e in egos)
    lines = ["failure rate (incompletion rate)", head, "-" * len(head)]
    for o in opponents:
        line = f"{o:<28}"
        for e in egos:
            r = cells.get((e, o))
            text = "-" if r is None else (f"{100 * r.failure_rate:.1f}% "
                                          f"({100 * r.incompletion_rate:.1f}%)")
            line += f"{text:>{width}}"
        lines.append(line)
    lines += ["", "failure rate, Wilson 95 % interval (%)", head, "-" * len(head)]
    for o in opponents:
        line = f"{o:<28}"
        for e in egos:
            r = cells.get((e, o))
            line += f"{'-' if r is None else format_ci(r.failure_ci95):>{width}}"
        lines.append(line)
    lines += ["", "completion time (s), mean +- std over completed trials", head, "-" * len(head)]
    for o in opponents:
        line = f"{o:<28}"
        for e in egos:
            r = cells.get((e, o))
            if r is None or math.isnan(r.completion_time_mean):
                text = "-"
            elif math.isnan(r.completion_time_std):
                text = f"{r.completion_time_mean:.2f}"
            else:
                text = f"{r.completion_time_mean:.2f} +- {r.completion_time_std:.2f}"
            line += f"{text:>{width}}"
        lines.append(line)
    return "\n".join(lines)


def use_checkpoints(entries: list[str]) -> dict:
    """Put the ``NAME=PATH`` entries into ``DGSHIELD_CHECKPOINTS`` (over any already there) after
    checking them; returns the overrides in force."""
    from learned_values.isaacs.policies import CHECKPOINTS_ENV, checkpoint_overrides

    current = checkpoint_overrides()
    new = checkpoint_overrides(os.pathsep.join(entries))
    for name in new:
        if not name.startswith("crossing-18d/"):
            raise ValueError(f"--checkpoint: expected a crossing-18d name, got {name!r}")
    current.update(new)
    os.environ[CHECKPOINTS_ENV] = os.pathsep.join(f"{k}={v}" for k, v in current.items())
    return current


def run(args) -> int:
    scenario = apply_thresholds(make_scenario("crossing-18d"), args.thresholds)
    if args.checkpoint:
        for name, path in use_checkpoints(args.checkpoint).items():
            print(f"{name}: {path}")
    egos = _subset(args.egos, EGOS, "egos", OPTIONAL_EGOS)
    opponents = _subset(args.opponents, OPPONENTS, "opponents")
    known = set(ego_names())
    missing = [e for e in egos if e.split("+")[0] not in known]
    if missing:
        print(f"skipping {missing}: ego {sorted({e.split('+')[0] for e in missing})} is not "
              f"registered")
        egos = [e for e in egos if e not in missing]
    try:
        rows, _ = compare(scenario, egos, opponents, trials=args.trials, seed=args.seed,
                          distribution=args.distribution, progress=not args.no_progress,
                          workers=args.workers, shield_overrides=shield_overrides(args),
                          log=open_log(args, NAME), chunk=args.chunk,
                          **backend_options(args))
    except EvaluationInterrupted as exc:
        print(format_table2(exc.rows, egos, opponents))
        print(interrupted_message(exc), file=sys.stderr)
        raise
    for row in rows:
        if row.shield_record is not None:
            print(f"{row.ego}: shield {_short(row.shield_record)}")
            break
    print(format_table2(rows, egos, opponents))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump([r.as_dict() for r in rows], fh, indent=2)
    return 0


def _short(record: dict) -> str:
    cfg = record["config"]
    text = f"{cfg['mode']}, {cfg['monitor']} monitor"
    if cfg["monitor"] == "rollout":
        text += f", horizon {cfg['horizon']}, terminal margin {cfg['terminal_margin']}"
    else:
        text += f", margin {cfg['margin']}"
    return f"{text} ({record.get('config_from')})"
