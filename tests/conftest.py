"""Shared fixtures and Hypothesis settings for the test suite.

Scenarios are immutable (frozen dataclasses), so one instance per session is shared by every test.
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


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
