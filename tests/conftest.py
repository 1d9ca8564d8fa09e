"""Shared test settings and the fixtures of the physics and numerics tests."""

from __future__ import annotations

import collections

import numpy as np
import pytest
from hypothesis import settings

from dtaas.params import Params
from dtaas.plant.layout import N_STATE
from dtaas.plant.integrate import rk4_steps
from dtaas.plant.model import zero_disturbance

# Property tests explore a fixed, seeded sequence of examples: CI is reproducible, and a
# failure seen once is seen again. Explore further on purpose with
# `pytest --hypothesis-profile explore`.
settings.register_profile("reproducible", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile("reproducible")


@pytest.fixture(scope="session")
def clean_params() -> Params:
    """Nominal plant with sensor noise and quantisation off (deterministic measurements)."""
    return Params().replace(sensors={"noise": False, "quantisation": False})


@pytest.fixture(scope="session")
def hold():
    """``hold(y, u, k, duration, h=1e-4, dist=None)``: advance ``y`` in place by RK4 with the
    commands ``u`` [V] (one per cylinder) held over ``duration`` [s]; returns ``y``."""
    work = np.empty((5, N_STATE))

    def run(y, u, k, duration, h=1.0e-4, dist=None):
        n = int(round(duration / h))
        rk4_steps(y, np.asarray(u, dtype=np.float64), zero_disturbance() if dist is None
                  else dist, k, h, n, work)
        return y

    return run


def pytest_collection_modifyitems(config, items):
    """The regression fingerprint runs first, so a change of results shows within a minute;
    then the modules with the most tests, which balances the two workers (pyproject.toml:
    xdist's own reordering is off, as it would put the fingerprint anywhere)."""
    module = lambda item: getattr(item.module, "__name__", "")   # noqa: E731
    counts = collections.Counter(module(item) for item in items)
    items.sort(key=lambda item: (module(item) != "test_fingerprint", -counts[module(item)]))
