"""When a trial ends, in one place: every rollout of the library (the simulator, the Gymnasium
environments, the trainer's environments and evaluation, the rollout monitor, the best-response
learner) uses these.

After a step to ``x_{t+1}``::

    failed    = alive and not g(x_{t+1}) >= 0       (a NaN margin counts as a failure)
    completed = alive and not failed and l(x_{t+1}) >= 0

A trial that failed or completed has ended; a rollout that keeps stepping a batch holds the ended
rows' state fixed from then on (``freeze``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .joint import JointState

__all__ = ["StepOutcome", "step_outcome", "freeze"]


@dataclass(frozen=True)
class StepOutcome:
    """The margins of the state reached and what they mean for each row (batch ``(N,)``)."""

    failure_margin: np.ndarray  # g(x_{t+1})
    target_margin: np.ndarray  # l(x_{t+1})
    failed: np.ndarray
    completed: np.ndarray

    @property
    def ended(self) -> np.ndarray:
        return self.failed | self.completed


def step_outcome(margins, physical_next: np.ndarray, alive: np.ndarray | None = None
                 ) -> StepOutcome:
    """Failure and completion of the rows still ``alive`` (default: all) at ``physical_next``."""
    g = np.asarray(margins.failure(physical_next))
    target = np.asarray(margins.target(physical_next))
    live = np.ones(g.shape, dtype=bool) if alive is None else np.asarray(alive, dtype=bool)
    failed = live & ~(g >= 0)
    completed = live & ~failed & (target >= 0)
    return StepOutcome(g, target, failed, completed)


def freeze(z_next: JointState, z: JointState, alive: np.ndarray) -> JointState:
    """``z_next`` with the rows that are no longer ``alive`` held at ``z`` (in place)."""
    frozen = ~np.asarray(alive, dtype=bool)
    if np.any(frozen):
        z_next.physical[frozen] = z.physical[frozen]
        z_next.belief[frozen] = z.belief[frozen]
    return z_next
