"""The scenario a command runs on, built from its arguments: ``--scenario``, ``--predictor`` (the
intersection scenarios' learning dynamics: the bundled neural predictor unless another checkpoint
is named; refused elsewhere) and ``--thresholds``. Shared by ``train``, ``calibrate-shield`` and
``compare``, so that a checkpoint trained on the predictor scenario runs under every one of them
(its recorded learning dynamics are checked against the scenario's)."""

from __future__ import annotations

from pathlib import Path

from games import scenario as make_scenario

MODE_SCENARIOS = ("intersection-neural", "intersection-neural-free")


def add_predictor_argument(parser) -> None:
    parser.add_argument("--predictor", default=None, metavar="PATH",
                        help="intersection-neural(-free): predictor checkpoint of the learning "
                             "dynamics (default: the bundled one)")


def predictor_path(args) -> Path | None:
    """The predictor checkpoint of an intersection run (``--predictor`` or the bundled one),
    None on the other scenarios (where ``--predictor`` is refused)."""
    given = getattr(args, "predictor", None)
    if args.scenario not in MODE_SCENARIOS:
        if given is not None:
            raise ValueError(f"--predictor: expected it only with {MODE_SCENARIOS}, got "
                             f"--scenario {args.scenario}")
        return None
    from learned_values.predictor.updater import bundled_path

    path = Path(given) if given is not None else bundled_path()
    if not path.exists():
        raise FileNotFoundError(f"--predictor: expected a predictor checkpoint at {path}, got no "
                                f"such file")
    return path


def scenario_from_args(args):
    """``--scenario`` (with the predictor as its updater on the intersection scenarios) with
    ``--thresholds`` when given."""
    from .compare import apply_thresholds  # compare builds its scenario here

    predictor = predictor_path(args)
    if predictor is None:
        scenario = make_scenario(args.scenario)
    else:
        from learned_values.predictor import load_updater

        scenario = make_scenario(args.scenario, updater=load_updater(predictor))
    return apply_thresholds(scenario, getattr(args, "thresholds", None))
