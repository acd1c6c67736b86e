"""ISAACS: adversarial soft actor-critic for (belief-space) safety games, and its checkpoints.

See ``trainer`` for the algorithm and the Bellman backup, ``config`` for the presets, ``policies``
for loaded networks as value functions and policies.
"""

from .checkpoint import Artifact, load_artifact, save_artifact
from .config import (
    GameConfig,
    LeaderboardConfig,
    NetworkConfig,
    PhaseConfig,
    SACConfig,
    TrainConfig,
    preset,
)
from .trainer import Trainer, TrainResult

__all__ = ["Artifact", "load_artifact", "save_artifact", "GameConfig", "LeaderboardConfig",
           "NetworkConfig", "PhaseConfig", "SACConfig", "TrainConfig", "preset", "Trainer",
           "TrainResult"]
