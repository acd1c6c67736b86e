"""Replay buffer as preallocated arrays (float32), FIFO, sampled uniformly.

A transition is ``(obs, u_ego, u_opponent, margin_next, obs_next, terminal, target_next)``:
``u_opponent`` is the opponent's *raw* action (its projection onto the inferred bound is part of the
dynamics), ``margin_next = g(x')``, ``target_next = l(x')`` (used by the reach-avoid game) and
``terminal`` is 1 when the episode ended in failure or completion at ``x'`` (a time-out is not
terminal: it is bootstrapped).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

__all__ = ["Batch", "ReplayBuffer"]


class Batch(NamedTuple):
    obs: torch.Tensor
    u_ego: torch.Tensor
    u_opponent: torch.Tensor
    margin_next: torch.Tensor
    obs_next: torch.Tensor
    terminal: torch.Tensor
    target_next: torch.Tensor | None = None


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, ego_dim: int, opponent_dim: int):
        if int(capacity) < 1:
            raise ValueError(f"capacity: expected >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.u_ego = np.zeros((capacity, ego_dim), np.float32)
        self.u_opponent = np.zeros((capacity, opponent_dim), np.float32)
        self.margin_next = np.zeros(capacity, np.float32)
        self.obs_next = np.zeros((capacity, obs_dim), np.float32)
        self.terminal = np.zeros(capacity, np.float32)
        self.target_next = np.zeros(capacity, np.float32)
        self.size = 0
        self.position = 0

    def __len__(self) -> int:
        return self.size

    def clear(self) -> None:
        """Forget every transition (the arrays are kept)."""
        self.size = 0
        self.position = 0

    def add(self, obs, u_ego, u_opponent, margin_next, obs_next, terminal,
            target_next=0.0) -> None:
        """Add a batch of ``k`` transitions (arrays with a leading axis of length k)."""
        k = np.shape(obs)[0]
        if k > self.capacity:
            raise ValueError(f"expected at most {self.capacity} transitions, got {k}")
        idx = (self.position + np.arange(k)) % self.capacity
        self.obs[idx] = obs
        self.u_ego[idx] = u_ego
        self.u_opponent[idx] = u_opponent
        self.margin_next[idx] = margin_next
        self.obs_next[idx] = obs_next
        self.terminal[idx] = terminal
        self.target_next[idx] = target_next
        self.position = int((self.position + k) % self.capacity)
        self.size = int(min(self.size + k, self.capacity))

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        if self.size == 0:
            raise ValueError("expected a non-empty replay buffer, got an empty one")
        idx = rng.integers(0, self.size, batch_size)
        return Batch(*(torch.from_numpy(a[idx]) for a in (
            self.obs, self.u_ego, self.u_opponent, self.margin_next, self.obs_next,
            self.terminal, self.target_next)))

    def state_dict(self) -> dict:
        n = self.size
        return {"obs": self.obs[:n], "u_ego": self.u_ego[:n], "u_opponent": self.u_opponent[:n],
                "margin_next": self.margin_next[:n], "obs_next": self.obs_next[:n],
                "terminal": self.terminal[:n], "target_next": self.target_next[:n],
                "position": np.array(self.position)}

    def load_state_dict(self, data: dict) -> None:
        n = int(data["obs"].shape[0])
        if n > self.capacity:
            raise ValueError(f"expected at most {self.capacity} stored transitions, got {n}")
        for name in ("obs", "u_ego", "u_opponent", "margin_next", "obs_next", "terminal",
                     "target_next"):
            getattr(self, name)[:n] = data[name]
        self.size = n
        self.position = int(data["position"])
