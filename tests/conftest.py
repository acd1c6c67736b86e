"""Shared fixtures and Hypothesis settings for the test suite.

Scenarios are immutable (frozen dataclasses), so one instance per session is shared by every test.
``neural`` is intersection-neural with the bundled predictor (skipped without it);
``tiny_mode_checkpoint`` a tiny mode-network checkpoint trained on it once per session (about
35 s, ``tests/test_isaacs_modes.tiny_config``), and ``named_mode_checkpoint`` points
``DGSHIELD_CHECKPOINTS`` at it for the name ``intersection-neural/deception``.
Hypothesis runs without deadlines (the 2-core machine is shared, timings vary) and with its usual
100 examples per property; ``HYPOTHESIS_PROFILE=thorough`` runs 1000.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

import games

_QUIET = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
settings.register_profile("library", deadline=None, max_examples=100, suppress_health_check=_QUIET)
settings.register_profile("thorough", deadline=None, max_examples=1000,
                          suppress_health_check=_QUIET)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "library"))


@pytest.fixture(scope="session")
def crossing18d():
    return games.scenario("crossing-18d")


@pytest.fixture(scope="session")
def crossing5d():
    return games.scenario("crossing-5d")


@pytest.fixture(scope="session")
def neural():
    from learned_values.predictor import load_updater
    from learned_values.predictor.updater import bundled_path

    if not bundled_path().exists():
        pytest.skip("no bundled predictor (dgshield train-predictor --bundle)")
    return games.scenario("intersection-neural", updater=load_updater())


@pytest.fixture(scope="session")
def tiny_mode_checkpoint(neural, tmp_path_factory):
    from learned_values.isaacs.trainer import Trainer
    from tests.test_isaacs_modes import tiny_config

    out = tmp_path_factory.mktemp("isect-tiny")
    result = Trainer(neural, tiny_config(), out, progress=False, tensorboard=False).run()
    return result.artifact


@pytest.fixture
def named_mode_checkpoint(tiny_mode_checkpoint, monkeypatch):
    from learned_values.isaacs import policies

    monkeypatch.setenv(policies.CHECKPOINTS_ENV,
                       f"intersection-neural/deception={tiny_mode_checkpoint}")
    return tiny_mode_checkpoint


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
