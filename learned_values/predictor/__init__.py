"""The trajectory predictor of ``intersection-neural`` (paper section 4.3): its data generator
(``drivers``, ``generator``; numpy), the network, training and checkpoints (``model``,
``training``, ``checkpoint``; torch, imported by those modules only) and the learning dynamics
built on it (``updater.load_updater``). ``import learned_values.predictor`` imports no torch.
"""

from __future__ import annotations

__all__ = ["load_updater", "DEFAULT_CHECKPOINT"]

DEFAULT_CHECKPOINT = "intersection-neural-predictor.safetensors"


def load_updater(path=None, **options):
    """The bundled (or ``path``'s) predictor as a ``games.belief.BeliefUpdater`` for
    ``games.scenario("intersection-neural", updater=...)``; imports torch."""
    from .updater import load_updater as _load

    return _load(path, **options)
