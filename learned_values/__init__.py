"""Value functions and policies: the exact grid DP and the ISAACS trainer (later issues)."""

__all__: list[str] = ["load"]


def load(name: str, scenario=None):
    """A bundled trained game, e.g. ``load("crossing-18d/deception-game")`` (see
    ``learned_values.isaacs.policies.load``); imports torch on first use."""
    from .isaacs.policies import load as _load

    return _load(name, scenario)
