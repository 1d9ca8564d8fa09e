"""Sensor fault channels in the closed loop: dropout, stuck sensor, noise burst."""

import numpy as np
import pytest

from dtaas import Params, load_gains, load_scenario, simulate
from dtaas.control.kernel import STALE_OPEN_MARGIN
from dtaas.control.layout import FAULT_NONFINITE, FAULT_STALE
from dtaas.scenario import _parse

P = Params()
WATCHDOG = round(load_gains("paper").values["safety"]["watchdog_time"]
                 / P.simulation.sample_time)                       # samples
UVR, UVS = P.valve.deadzone_lower, P.valve.deadzone_upper          # V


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


def _frozen_with_move(controller: str, freeze: tuple[float, float], move_at: float,
                      params: Params = P):
    """Front sensors frozen over ``freeze`` [s]; front reference 0.30 -> 0.40 m from
    ``move_at`` [s] (0.1 m/s, 0.2 m/s^2, as the fault scenarios); rear held."""
    data = {"name": "frozen-move", "duration": 4.0,
            "reference": {"front": {"kind": "moves", "initial": 0.30, "max_velocity": 0.1,
                                    "max_acceleration": 0.2,
                                    "moves": [{"time": move_at, "position": 0.40}]},
                          "rear": {"kind": "constant", "value": 0.3}},
            "disturbance": [{"channel": "sensor_stuck", "cylinder": "front", "shape": "pulse",
                             "amplitude": 1.0, "start": freeze[0], "stop": freeze[1]}],
            "window": [{"name": "all", "start": 0.0, "band": 0.002}]}
    return simulate(_parse(data, "test", params), controller, params=params)


def _first_stale(r) -> int:
    stale = np.flatnonzero(r.fault[:, 0] == FAULT_STALE)
    assert len(stale), "the watchdog never tripped"
    return int(stale[0])


@pytest.mark.parametrize("controller", ["pid", "smc", "asmc"])
def test_sensor_frozen_mid_move_trips_after_the_watchdog_time(controller):
    """The valve is open at 0.1 m/s when the readings freeze at 1.6 s: the 250th repeat
    (0.249 s after the first, the reading of 1.599 s) is the fault, held to the freeze's end."""
    r = _frozen_with_move(controller, (1.6, 2.5), 1.0)
    frozen = np.flatnonzero((r.t >= 1.6) & (r.t < 2.5))
    assert np.all(r.x_meas[frozen, 0] == r.x_meas[frozen[0] - 1, 0])
    first = _first_stale(r)
    assert first == frozen[0] + WATCHDOG - 1
    assert np.all(r.fault[first:frozen[-1] + 1, 0] == FAULT_STALE)
    assert np.all(r.u[first + 1:frozen[-1] + 2, 0] == 0.0)     # the command lags one sample
    assert not np.any(r.fault[frozen[-1] + 1:, 0] == FAULT_STALE)


@pytest.mark.parametrize("controller", ["pid", "smc", "asmc"])
def test_sensor_frozen_at_a_hold_trips_once_a_move_is_commanded(controller):
    """Frozen from 1.0 s while holding: the valve stays closed and nothing trips until the
    move starts at 1.5 s. Then the watchdog trips exactly one watchdog time after the command
    first leaves the dead-zone band, and within ALLOWANCE + the watchdog time of the move:
    the weakest loop, the paper PID (0.19 V/mm), opens beyond the band once the reference has
    run (1.2 + 1) V / 0.19 V/mm = 11.6 mm ahead of the frozen reading, 0.34 s at 0.2 m/s^2."""
    allowance = 0.4                                             # s
    r = _frozen_with_move(controller, (1.0, 3.0), 1.5)
    hold = (r.t >= 1.0) & (r.t < 1.5)
    assert np.all(r.fault[hold, 0] == 0)
    band = (UVS + STALE_OPEN_MARGIN, UVR - STALE_OPEN_MARGIN)   # V
    opened = np.flatnonzero((r.t >= 1.5) & ((r.u[:, 0] > band[0]) | (r.u[:, 0] < band[1])))[0]
    first = _first_stale(r)
    assert first == opened - 1 + WATCHDOG             # r.u[k] is the command of sample k - 1
    assert r.t[first] - 1.5 <= WATCHDOG * P.simulation.sample_time + allowance
    assert np.all(r.fault[first:np.searchsorted(r.t, 3.0), 0] == FAULT_STALE)


@pytest.mark.parametrize("scenario", ["target", "step"])
@pytest.mark.parametrize("controller", ["pid", "smc", "asmc"])
def test_noise_free_sensors_at_rest_are_not_stale(scenario, controller):
    """Without sensor noise the readings repeat exactly whenever the rod is still; the valve
    is closed then, so the watchdog must not trip (it did, on 2-5 % of the samples)."""
    p = Params().replace(sensors={"noise": False})
    r = simulate(load_scenario(scenario, p), controller, params=p)
    changes = np.flatnonzero(np.diff(r.x_meas[:, 0]) != 0.0)
    assert np.max(np.diff(changes)) > WATCHDOG      # the premise: a still reading outlasts it
    assert np.all(r.fault == 0)


def test_noise_burst_raises_the_measurement_noise():
    r = _hold_with("sensor_noise", 9.0)               # ten times the nominal noise
    burst = (r.t >= 1.0) & (r.t < 1.5)
    calm = (r.t >= 0.3) & (r.t < 0.8)
    spread = lambda m: np.std(r.x_meas[m, 0] - r.x[m, 0])   # noqa: E731
    assert 7.0 < spread(burst) / spread(calm) < 13.0
