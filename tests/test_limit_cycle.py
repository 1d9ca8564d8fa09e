"""The limit-cycle classifier: sustained rod oscillation while the reference holds is flagged,
drift, slow approaches, short transients, moves and healthy holds are not."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dtaas import Params, load_gains, load_scenario, simulate
from dtaas.control.gains import GainSet
from dtaas.limit_cycle import (ARRIVAL_BAND, LIMIT_SPEED, SETTLE_TIME, SUSTAIN_TIME,
                               limit_cycle, result_limit_cycle)

TS = 1.0e-3


def _hold(duration: float = 10.0, ts: float = TS):
    """Sample times and a reference holding at 0.3 m on both cylinders."""
    t = np.arange(int(round(duration / ts))) * ts
    x_ref = np.full((len(t), 2), 0.3)
    return t, x_ref, np.zeros_like(x_ref)


def _oscillation(t, amplitude: float, frequency: float, on=None):
    """Rod positions and speeds: a sine of ``amplitude`` [m/s] around 0.3 m where ``on``."""
    w = 2.0 * np.pi * frequency
    on = np.ones_like(t, dtype=bool) if on is None else on
    v = np.where(on, amplitude * np.cos(w * t), 0.0)
    x = 0.3 + np.where(on, amplitude / w * np.sin(w * t), 0.0)
    return np.column_stack([x, np.full_like(x, 0.3)]), np.column_stack([v, np.zeros_like(v)])


def test_a_bang_bang_oscillation_while_holding_is_a_limit_cycle():
    t, x_ref, v_ref = _hold()
    x, v = _oscillation(t, 0.3, 12.0)
    lc = limit_cycle(t, x, x_ref, v, v_ref)
    assert lc.cycling.tolist() == [True, False]
    assert lc.speed[0] == pytest.approx(0.3 / np.sqrt(2.0), rel=0.02)     # RMS of the sine
    assert lc.speed[1] == 0.0


def test_the_verdict_does_not_depend_on_the_sample_time():
    for ts in (5.0e-4, 2.0e-3):
        t, x_ref, v_ref = _hold(ts=ts)
        x, v = _oscillation(t, 0.3, 12.0)
        lc = limit_cycle(t, x, x_ref, v, v_ref)
        assert lc.cycling[0] and lc.speed[0] == pytest.approx(0.3 / np.sqrt(2.0), rel=0.02)


def test_an_oscillation_wider_than_the_arrival_band_is_still_judged():
    t, x_ref, v_ref = _hold()
    x, v = _oscillation(t, 2.0 * np.pi * 5.0 * 3.0 * ARRIVAL_BAND, 5.0)   # +/-30 mm at 5 Hz
    assert np.abs(x[:, 0] - 0.3).max() > 2.5 * ARRIVAL_BAND
    assert limit_cycle(t, x, x_ref, v, v_ref).cycling[0]


def test_a_short_transient_is_not_sustained():
    t, x_ref, v_ref = _hold()
    burst = (t >= 5.0) & (t < 5.0 + 0.5 * SUSTAIN_TIME)       # 0.5 s of ringing at 0.5 m/s
    x, v = _oscillation(t, 0.5, 15.0, burst)
    lc = limit_cycle(t, x, x_ref, v, v_ref)
    assert not lc.cycling[0] and lc.speed[0] < 1e-12
    longer = (t >= 5.0) & (t < 5.0 + 1.5 * SUSTAIN_TIME)      # the same, lasting longer
    x, v = _oscillation(t, 0.5, 15.0, longer)
    assert limit_cycle(t, x, x_ref, v, v_ref).cycling[0]


def test_a_steady_drift_and_a_slow_approach_are_not_limit_cycles():
    t, x_ref, v_ref = _hold()
    drift = np.column_stack([np.full_like(t, 0.05), np.zeros_like(t)])   # a stuck valve
    x = 0.3 + np.cumsum(drift, axis=0) * TS
    x[:, 0] = np.minimum(x[:, 0], 0.3 + 0.5 * ARRIVAL_BAND)             # ... within the band
    assert not limit_cycle(t, x, x_ref, drift, v_ref).cycling.any()
    # a step of the reference at 1 s; the rod, jerking at 3 Hz on its way (35 mm/s RMS about
    # 0.2 m/s), arrives only after 5 s
    x_ref[t >= 1.0] = 1.1
    on_the_way = (t >= 1.0) & (t < 5.0)
    jerk = 0.05 * np.sin(2.0 * np.pi * 3.0 * (t - 1.0))
    v = np.column_stack([np.where(on_the_way, 0.2 + jerk, 0.0), np.zeros_like(t)])
    assert np.std(jerk[on_the_way]) > LIMIT_SPEED
    x = 0.3 + np.cumsum(v, axis=0) * TS
    x[:, 1] = x_ref[:, 1]
    lc = limit_cycle(t, x, x_ref, v, v_ref)
    assert not lc.cycling.any() and lc.speed[0] < 1e-9
    # ... while an oscillation once the rod has arrived is judged
    wobble_x, wobble_v = _oscillation(t, 0.3, 12.0, t >= 5.0)
    lc = limit_cycle(t, x + wobble_x - 0.3, x_ref, v + wobble_v, v_ref)
    assert lc.cycling[0]


def test_oscillation_during_a_move_or_before_the_settling_allowance_is_not_judged():
    t, x_ref, v_ref = _hold(duration=SETTLE_TIME + SUSTAIN_TIME)
    x, v = _oscillation(t, 0.3, 12.0)
    v_ref[:, 0] = 0.1                                        # the reference never holds
    lc = limit_cycle(t, x, x_ref, v, v_ref)
    assert np.isnan(lc.speed[0]) and not lc.cycling[0]
    assert lc.speed[1] == 0.0                                # the rear holds long enough
    t, x_ref, v_ref = _hold(duration=SETTLE_TIME + 0.5 * SUSTAIN_TIME)
    x, v = _oscillation(t, 0.3, 12.0)
    assert np.isnan(limit_cycle(t, x, x_ref, v, v_ref).speed).all()


@pytest.fixture(scope="module")
def step():
    return load_scenario("step-disturbance", Params())


@pytest.mark.parametrize("controller", ["pid", "smc", "asmc"])
@pytest.mark.parametrize("gains", ["paper", "tuned"])
def test_healthy_holds_on_the_nominal_plant_are_far_below_the_limit(step, controller, gains):
    """Sensor noise on; the holds after the steps and through the valve null shift."""
    r = simulate(step, controller, params=Params(), gains=load_gains(gains), seed=3)
    lc = result_limit_cycle(r)
    assert np.all(lc.speed < LIMIT_SPEED / 4), lc.speed
    assert not lc.cycling.any()


def test_a_pid_with_twenty_times_the_paper_gain_is_caught(step):
    """kp = 4 V/mm (paper 0.19) without derivative action: +/-10 V bang-bang."""
    values = copy.deepcopy(load_gains("paper").values)
    values["pid"].update(kp=4.0, kd=0.0)
    r = simulate(step, "pid", params=Params(), gains=GainSet("hot", values), seed=3)
    lc = result_limit_cycle(r)
    assert lc.cycling.all() and np.all(lc.speed > 4 * LIMIT_SPEED), lc.speed
    assert np.abs(r.u[r.t > 3.0]).max() == pytest.approx(10.0)
