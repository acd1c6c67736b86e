"""ISAACS: adversarial soft actor-critic for (belief-space) safety games, and its checkpoints.

See ``sac`` for the algorithm and the Bellman backup, ``leaderboard`` for the selection,
``trainer`` for the phases and resumable runs, ``config`` for the presets, ``policies``
for loaded networks as value functions and policies. Importing this package imports only its
configurations; torch comes with ``checkpoint``, ``networks``, ``trainer`` and ``policies``.
"""

from .config import (
    GameConfig,
    LeaderboardConfig,
    NetworkConfig,
    PhaseConfig,
    SACConfig,
    TrainConfig,
    preset,
)

_LAZY = {"Artifact": "checkpoint", "load_artifact": "checkpoint", "save_artifact": "checkpoint",
         "Trainer": "trainer", "TrainResult": "trainer"}

__all__ = ["Artifact", "load_artifact", "save_artifact", "GameConfig", "LeaderboardConfig",
           "NetworkConfig", "PhaseConfig", "SACConfig", "TrainConfig", "preset", "Trainer",
           "TrainResult"]


def __getattr__(name: str):
    """The torch parts (checkpoints, the trainer) are imported on first use: importing this
    package (e.g. for its configurations) does not import torch."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
