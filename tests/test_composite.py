"""The ASMC's composite adaptation (asmc.prediction_gain): the weights also follow the
prediction error, the measured rod speed minus the design model's under the held command.

The paper's law (gain 0) hunts while a rod holds: its estimate swings by about 18 mm/s
without any sensor noise, a stick-slip cycle through the band the dead-zone inverse
swallows. The prediction error sees that the valve does not open there.
"""

import numpy as np
import pytest

from dtaas import Params, load_scenario, simulate
from dtaas.control.gains import GainSet, load_gains
from dtaas.metrics import disturbance_speed_equivalents

QUIET = Params().replace(sensors={"noise": False, "quantisation": False})


def _gains(**asmc):
    paper = load_gains("paper")
    return GainSet("test", {**paper.values, "asmc": {**paper.values["asmc"], **asmc}})


def _hold(gain: float):
    """Estimate range [mm/s] and the largest rod speed [mm/s] per cylinder, once `step`'s
    rods hold (after 5 s), noise off."""
    r = simulate(load_scenario("step", QUIET), "asmc", params=QUIET,
                 gains=_gains(prediction_gain=gain))
    late = r.t > 5.0
    est = r.disturbance_estimate[late] * 1e3
    return est.max(axis=0) - est.min(axis=0), np.abs(r.v[late]).max(axis=0) * 1e3


def test_gain_zero_is_the_papers_law_bit_for_bit():
    sc = load_scenario("step-disturbance")
    a, b = simulate(sc, "asmc"), simulate(sc, "asmc", gains=_gains(prediction_gain=0.0,
                                                                   prediction_filter=0.5))
    assert np.array_equal(a.u, b.u) and np.array_equal(a.disturbance_estimate,
                                                       b.disturbance_estimate)


def test_composite_adaptation_stops_the_hunting_at_a_hold():
    width0, speed0 = _hold(0.0)
    width, speed = _hold(10.0)
    assert width0[0] > 15.0                   # the paper's law, front: about -9..+9 mm/s
    assert width[0] < 0.1 * width0[0]
    assert np.all(speed < 0.5) and speed0[0] > 2.0  # the front rod's stick-slip is gone


def test_the_null_shift_estimate_stays_right():
    r = simulate(load_scenario("step-disturbance"), "asmc", gains=_gains(prediction_gain=10.0))
    injected = disturbance_speed_equivalents(r)["spool_offset"]
    late = (r.t >= 9.0) & (r.t < 10.0)             # the last second of the null shift
    for i in range(2):
        err = np.mean(np.abs(r.disturbance_estimate[late, i] - injected[late, i]))
        assert err < 0.2 * np.mean(np.abs(injected[late, i]))


def test_too_much_of_it_destabilises_and_the_margins_say_so():
    from dtaas.tuning import design_margins
    values = dict(load_gains("paper").values["asmc"])
    pm = {}
    for gain in (0.0, 30.0, 100.0):
        values["prediction_gain"] = gain
        pm[gain] = design_margins("asmc", values)[0].phase_margin_deg
    assert pm[100.0] < 0.0 < pm[30.0] < pm[0.0]
    run = simulate(load_scenario("step"), "asmc", gains=_gains(prediction_gain=100.0))
    assert np.mean(np.abs(np.diff(run.u, axis=0))) > 0.3      # V per sample: it chatters


@pytest.mark.parametrize("bad", [-1.0, float("nan")])
def test_a_negative_or_nan_gain_is_refused(bad, tmp_path):
    from dtaas.control.gains import load_gains as load
    from dtaas.errors import InputError
    path = tmp_path / "g.toml"
    path.write_text(f"[asmc]\nprediction_gain = {bad}\n", encoding="utf-8")
    with pytest.raises(InputError, match="asmc.prediction_gain"):
        load(path)
