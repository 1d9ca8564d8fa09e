"""Fault injection: every built-in fault scenario ends "in spec" or "fault detected and safe"."""

import numpy as np
import pytest

from dtaas import Params, load_gains, load_scenario, simulate
from dtaas.cli import main
from dtaas.faults import RELIEF_MARGIN, judge
from dtaas.scenario import builtin_names

P = Params()
FAULTS = builtin_names("faults")


def test_the_fault_set_covers_the_issue():
    assert set(FAULTS) == {"fault-sensor-dropout", "fault-sensor-stuck", "fault-sensor-spikes",
                           "fault-noise-burst", "fault-valve-stuck", "fault-supply-drop",
                           "fault-internal-leak", "fault-load-step"}


@pytest.mark.parametrize("name", FAULTS)
@pytest.mark.parametrize("controller, gains", [("asmc", "paper"), ("pid", "tuned"),
                                               ("smc", "tuned"), ("asmc", "tuned")])
def test_fault_outcome_is_in_spec_or_detected_and_safe(name, controller, gains):
    r = simulate(load_scenario(name, P), controller, params=P, gains=load_gains(gains))
    o = judge(r)
    assert o.acceptable, o
    assert o.finite and o.stroke_ok and o.peak_pressure_ratio <= RELIEF_MARGIN


def test_each_fault_channel_changes_the_run():
    """A fault scenario must differ from the same run without its fault."""
    for name in FAULTS:
        sc = load_scenario(name, P)
        faulty = simulate(sc, "asmc", params=P)
        clean = simulate(load_scenario(name, P).__class__(**{**sc.__dict__, "disturbances": ()}),
                         "asmc", params=P)
        assert not np.array_equal(faulty.x_meas, clean.x_meas), name


def test_valve_stuck_is_detected_by_the_tracking_supervision():
    r = simulate(load_scenario("fault-valve-stuck", P), "asmc", params=P)
    assert "tracking error not decreasing" in judge(r).faults


def test_supply_drop_slows_the_full_opening_speed():
    sc = load_scenario("fault-supply-drop", P)
    r = simulate(sc, "asmc", params=P)
    assert judge(r).outcome == "in spec"
    # with 60 % supply the rod needs a wider opening for the same 0.1 m/s move
    clean = simulate(sc.__class__(**{**sc.__dict__, "disturbances": ()}), "asmc", params=P)
    moving = (r.t > 1.6) & (r.t < 2.0)
    assert np.mean(np.abs(r.spool[moving, 0])) > 1.1 * np.mean(np.abs(clean.spool[moving, 0]))


def test_faults_command_prints_the_table(capsys):
    assert main(["faults", "--controller", "asmc"]) == 0
    out = capsys.readouterr().out
    for name in FAULTS:
        assert name in out
    assert "UNSAFE" not in out and "out of spec" not in out


@pytest.mark.parametrize("channel, amplitude", [("supply_drop", 1.0), ("supply_drop", -1.5),
                                                ("leak_scale", -2.0), ("sensor_noise", -1.0)])
def test_fault_channel_values_outside_their_range_are_rejected(channel, amplitude):
    from dtaas.errors import InputError
    from dtaas.scenario import _parse
    data = {"name": "bad", "duration": 1.0,
            "reference": {"front": {"kind": "constant", "value": 0.3},
                          "rear": {"kind": "constant", "value": 0.3}},
            "disturbance": [{"channel": channel, "cylinder": "both", "shape": "step",
                             "amplitude": amplitude, "start": 0.5}],
            "window": [{"name": "all", "start": 0.0, "band": 0.002}]}
    with pytest.raises(InputError, match=channel):
        _parse(data, "test", P)
