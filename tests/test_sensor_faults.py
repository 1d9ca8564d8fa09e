"""Sensor fault channels in the closed loop: dropout, stuck sensor, noise burst."""

import numpy as np

from dtaas import Params, simulate
from dtaas.control.layout import FAULT_NONFINITE, FAULT_STALE
from dtaas.scenario import _parse

P = Params()


def _hold_with(channel: str, amplitude: float, controller: str = "asmc"):
    data = {"name": f"hold-{channel}", "duration": 3.0,
            "reference": {"front": {"kind": "constant", "value": 0.3},
                          "rear": {"kind": "constant", "value": 0.3}},
            "disturbance": [{"channel": channel, "cylinder": "front", "shape": "pulse",
                             "amplitude": amplitude, "start": 1.0, "stop": 1.5}],
            "window": [{"name": "all", "start": 0.0, "band": 0.002}]}
    return simulate(_parse(data, "test", P), controller, params=P)


def test_dropout_gives_fault_and_zero_command_only_on_the_faulty_cylinder():
    r = _hold_with("sensor_dropout", 1.0)
    during = (r.t >= 1.0 + 0.002) & (r.t < 1.5)      # the command lags one sample
    assert np.all(np.isnan(r.x_meas[(r.t >= 1.0) & (r.t < 1.5), 0]))
    assert np.all(r.fault[(r.t >= 1.0) & (r.t < 1.5), 0] == FAULT_NONFINITE)
    assert np.all(r.u[during, 0] == 0.0)
    assert np.all(r.fault[:, 1] == 0.0)
    assert np.all(np.isfinite(r.u)) and np.all(np.isfinite(r.x))
    assert np.max(np.abs(r.error[:, 0])) < 1e-3      # the closed centre held the rod
    assert np.all(r.fault[r.t >= 1.6, 0] == 0.0)     # recovered


def test_stuck_sensor_trips_the_watchdog():
    r = _hold_with("sensor_stuck", 1.0)
    stuck = (r.t >= 1.0) & (r.t < 1.5)
    assert np.all(r.x_meas[stuck, 0] == r.x_meas[np.argmax(stuck) - 1, 0])
    tripped = r.fault[stuck, 0] == FAULT_STALE
    first = np.argmax(tripped)
    assert tripped.any() and np.all(tripped[first:])
    assert abs(r.t[stuck][first] - 1.0 - 0.25) < 0.01       # after the 0.25 s watchdog


def test_noise_burst_raises_the_measurement_noise():
    r = _hold_with("sensor_noise", 9.0)               # ten times the nominal noise
    burst = (r.t >= 1.0) & (r.t < 1.5)
    calm = (r.t >= 0.3) & (r.t < 0.8)
    spread = lambda m: np.std(r.x_meas[m, 0] - r.x[m, 0])   # noqa: E731
    assert 7.0 < spread(burst) / spread(calm) < 13.0
