"""Regression fingerprint checks (they run first, conftest.py): the compiled plant's derivative
at seeded probes, and every shipped run (every built-in scenario x every law x both shipped
gain sets), against tests/data/fingerprint.json. A change that moves them is either a bug or
a change of results that is updated on purpose (``python tests/fingerprint.py --update``,
the reason in the commit; docs/testing.md)."""

from __future__ import annotations

import numpy as np
import pytest

import fingerprint

UPDATE = "if the change is meant, run `python tests/fingerprint.py --update` (docs/testing.md)"


@pytest.fixture(scope="module")
def stored():
    return fingerprint.load()


@pytest.fixture(scope="module")
def runs():
    return fingerprint.runs()


def test_fingerprint_stores_every_scenario_law_and_gain_set(stored):
    """The stored fingerprint covers what the module says it does (no run dropped)."""
    expected = {f"{g}/{s}/{law}" for g in fingerprint.GAIN_SETS for s in fingerprint.scenarios()
                for law in fingerprint.LAWS}
    assert set(stored["runs"]) == expected
    assert len(stored["plant_probe"]) == fingerprint.PROBES


def test_fingerprint_plant_probe_matches_the_stored_derivatives(stored):
    """The compiled derivative at the seeded probes equals the stored one to 1e-10 relative
    (per state, relative to that state's largest rate): a 1 % change of any term of the model
    moves some entry by far more (the smallest, viscous friction near the Stribeck velocity,
    by about 1e-5 of the acceleration)."""
    now, ref = fingerprint.plant_probe(), np.array(stored["plant_probe"])
    scale = np.abs(ref).max(axis=0)
    bad = np.abs(now - ref) > 1e-10 * scale
    rows, cols = np.nonzero(bad)
    assert not bad.any(), (f"{bad.sum()} derivative entries moved (probe, state): "
                           f"{list(zip(rows[:5].tolist(), cols[:5].tolist()))}; {UPDATE}")


def test_fingerprint_run_metrics_match_the_stored_ones_at_full_precision(stored, runs):
    """Every metric of every shipped run equals the stored one to 1e-9 relative (a last-bit
    change of the arithmetic is far below it; any change of a plant or gain effect is far
    above it)."""
    moved = []
    for key, run in runs.items():
        ref = stored["runs"][key]["metrics"]
        assert set(run["metrics"]) == set(ref), key
        for name, value in run["metrics"].items():
            if abs(value - ref[name]) > 1e-9 * max(abs(ref[name]), 1e-12):
                moved.append(f"{key} {name}: {ref[name]!r} -> {value!r}")
    assert not moved, f"{len(moved)} metrics moved, e.g. {moved[:3]}; {UPDATE}"


def test_fingerprint_runs_are_bit_for_bit_the_stored_ones(stored, runs):
    """Every shipped run's trajectories hash to the stored SHA-256 (bit for bit)."""
    moved = [key for key, run in runs.items() if run["sha256"] != stored["runs"][key]["sha256"]]
    assert not moved, f"{len(moved)} of {len(runs)} runs changed, e.g. {moved[:4]}; {UPDATE}"
