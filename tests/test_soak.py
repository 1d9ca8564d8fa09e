"""One simulated hour of `sine` (slow: run with `pytest -m slow`): no drift, no NaN."""

import numpy as np
import pytest

from dtaas import Params, load_scenario, simulate
from dtaas.scenario import _parse

P = Params()


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["pid", "smc", "asmc"])
def test_one_hour_sine_shows_no_drift_and_no_nan(controller):
    base = load_scenario("sine", P)
    data = {"name": "sine-soak", "duration": 3600.0,
            "reference": {name: dict(profile) for name, profile in base.profiles.items()},
            "window": [{"name": "all", "start": 0.0, "band": 0.002}]}
    r = simulate(_parse(data, "soak", P), controller, params=P)
    for arr in (r.x, r.v, r.p1, r.p2, r.u, r.disturbance_estimate):
        assert np.all(np.isfinite(arr))
    err = np.abs(r.error)
    first, last = r.t < 600.0, r.t >= 3000.0
    for i in range(2):
        assert err[last, i].mean() <= 1.2 * err[first, i].mean() + 5e-6   # 5 um: noise floor
        assert err[last, i].max() <= 1.5 * err[first, i].max()
    assert r.fault.max() == 0.0
