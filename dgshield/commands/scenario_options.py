"""The scenario a command runs on, built from its arguments: ``--scenario``, ``--predictor`` (the
intersection scenarios' learning dynamics: the bundled neural predictor unless another checkpoint
is named; refused elsewhere) and ``--thresholds`` (other belief thresholds epsilon). Shared by
``train``, ``calibrate-shield``, ``compare``, ``table2`` and ``exploit``, so that a checkpoint
trained on the predictor scenario runs under every one of them (its recorded learning dynamics
are checked against the scenario's)."""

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


def scenario_artifacts(args) -> dict:
    """The files the scenario of ``args`` is built from, as the rows' ``artifacts`` entries:
    ``{"intersection-neural/predictor": {"path", "sha256"}}`` on the intersection scenarios,
    ``{}`` elsewhere."""
    predictor = predictor_path(args)
    if predictor is None:
        return {}
    from learned_values.isaacs.checkpoint import content_hash

    return {"intersection-neural/predictor": {"path": str(predictor),
                                              "sha256": content_hash(predictor)}}


def with_artifacts(rows, files: dict) -> list:
    """``rows`` (``ComparisonRow``s) with ``files`` added to their ``artifacts``."""
    from dataclasses import replace

    return [replace(r, artifacts={**r.artifacts, **files}) for r in rows] if files else rows


def scenario_from_args(args):
    """``--scenario`` (with the predictor as its updater on the intersection scenarios) with
    ``--thresholds`` when given."""
    predictor = predictor_path(args)
    if predictor is None:
        scenario = make_scenario(args.scenario)
    else:
        from learned_values.predictor import load_updater

        scenario = make_scenario(args.scenario, updater=load_updater(predictor))
    return apply_thresholds(scenario, getattr(args, "thresholds", None))


def add_thresholds_argument(parser) -> None:
    """``--thresholds``: build the scenario with other belief thresholds epsilon."""
    parser.add_argument("--thresholds", default=None, metavar="EPS[,EPS...]",
                        help="belief thresholds epsilon of the scenario's hypothesis families, "
                             "in their order (crossing-18d: type,goal), e.g. dgshield "
                             "calibrate's; values and checkpoints record the thresholds they "
                             "were made for and refuse a scenario with others (default: the "
                             "scenario's own)")


def parse_thresholds(text: str | None) -> tuple[float, ...]:
    """``"0.5,0.11"`` -> ``(0.5, 0.11)``; None -> ``()`` (the scenario's own thresholds)."""
    if text is None:
        return ()
    try:
        values = tuple(float(t) for t in str(text).split(","))
    except ValueError:
        raise ValueError(f"--thresholds: expected comma-separated numbers in (0, 1), got "
                         f"{text!r}") from None
    if not all(0.0 < v < 1.0 for v in values):
        raise ValueError(f"--thresholds: expected each in (0, 1), got {text!r}")
    return values


def apply_thresholds(scenario, text: str | None):
    """``scenario`` with the ``--thresholds`` of ``text`` (unchanged when None)."""
    thresholds = parse_thresholds(text)
    if not thresholds:
        return scenario
    families = scenario.hypotheses.families
    if len(thresholds) != len(families):
        raise ValueError(f"--thresholds: expected {len(families)} values (one per family of "
                         f"{scenario.name}: {', '.join(f.name for f in families)}), got "
                         f"{len(thresholds)}")
    return scenario.with_thresholds(thresholds)
