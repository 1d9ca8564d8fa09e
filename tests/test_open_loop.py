"""Open-loop command segments in scenario files (docs/scenarios.md): the valve plays the
file's commands instead of the controller, inside a safe stroke, and the controller takes the
cylinder back from a fresh state."""

import copy
import json

import numpy as np
import pytest

from dtaas import Params, simulate
from dtaas.cli import main
from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.errors import InputError
from dtaas.scenario import _parse, load_scenario

P = Params()
TS = P.simulation.sample_time

PLAN = {"name": "ol", "duration": 6.0, "controller": "pid", "ranked": False,
        "reference": {"front": {"kind": "constant", "value": 0.4},
                      "rear": {"kind": "constant", "value": 0.4}},
        "open_loop": [
            {"start": 1.0, "stop": 3.0, "safe_stroke": [0.3, 0.5],
             "front": {"shape": "steps", "times": [1.0, 1.5, 2.0], "values": [2.0, 0.0, -2.5]}},
            {"start": 3.5, "stop": 5.0, "safe_stroke": [0.39, 0.41],
             "rear": {"shape": "linear", "times": [3.5, 5.0], "values": [0.0, 4.0]}}],
        "window": [{"name": "all", "start": 0.0, "band": 0.001}]}


def _index(t):
    return int(round(t / TS))


@pytest.fixture(scope="module")
def run():
    return simulate(_parse(PLAN, "test", P), "pid", params=P)


def test_the_valve_plays_the_commands_one_sample_late_as_the_controllers_output(run):
    # the command computed at t_k is applied over [t_k+1, t_k+2) (the computation delay)
    for t, volts in ((1.2, 2.0), (1.7, 0.0), (2.2, -2.5), (2.999, -2.5)):
        assert run.u[_index(t) + 1, 0] == volts
    k = np.arange(_index(3.6), _index(4.0))
    assert np.allclose(run.u[k + 1, 1], 4.0 * (k * TS - 3.5) / 1.5, atol=1e-12)


def test_the_controller_holds_the_cylinder_without_commands(run):
    before = run.u[_index(0.5):_index(3.5), 1]
    assert np.all(np.abs(before) < 0.5)           # PID holding, not a played command
    assert np.abs(run.x[:_index(3.5), 1] - 0.4).max() < 1e-3


def test_a_cylinder_leaving_its_safe_stroke_ends_its_segment(run):
    k_out = int(np.argmax(run.x_meas[:, 1] > 0.41))      # the rear ramp pushes it out
    assert _index(3.5) < k_out < _index(5.0)
    # from the next sample on the controller acts, with a command that pulls it back
    assert run.u[k_out + 2, 1] < 0.0
    assert np.all(run.u[k_out + 2:_index(5.0), 1] != 4.0 * ((np.arange(
        k_out + 1, _index(5.0) - 1) * TS) - 3.5) / 1.5)
    assert run.x[:, 1].max() < 0.41 + 0.002     # it stopped near the limit, not at the end
    assert run.x[-1, 1] < run.x[:, 1].max() - 0.005     # and pulled back toward 0.4 m


def test_the_controller_takes_over_from_a_fresh_state(run):
    # from the first sample after the front segment, the run's commands are those of a
    # controller reset at that sample and fed the same measurements (one sample later: delay)
    fresh = Controller("pid", "paper", P)
    k0 = _index(3.0)
    for k in range(k0, k0 + 300):
        u = fresh.update(Measurement(run.x_meas[k, 0], run.p1_meas[k, 0], run.p2_meas[k, 0]),
                         Reference(run.x_ref[k, 0], run.v_ref[k, 0]))
        assert run.u[k + 1, 0] == u
    # one that kept its state from before the segment would not give them
    held = Controller("pid", "paper", P)
    for k in range(0, _index(1.0)):
        held.update(Measurement(run.x_meas[k, 0], run.p1_meas[k, 0], run.p2_meas[k, 0]),
                    Reference(run.x_ref[k, 0], run.v_ref[k, 0]))
    u = held.update(Measurement(run.x_meas[k0, 0], run.p1_meas[k0, 0], run.p2_meas[k0, 0]),
                    Reference(run.x_ref[k0, 0], run.v_ref[k0, 0]))
    assert u != run.u[k0 + 1, 0]


def test_scenarios_without_segments_are_unchanged():
    sc = load_scenario("step", P)
    assert sc.open_loop == () and sc.controller is None
    seg, cmd, safe = sc.open_loop_samples(sc.sample_times(TS))
    assert seg.shape == (0, 2) and cmd.shape == (0, 2) and safe.shape == (0, 2)


def test_run_uses_the_controller_the_file_names(tmp_path):
    path = tmp_path / "plan.toml"
    path.write_text("""name = "ol"
duration = 2.0
controller = "smc"
ranked = false
[reference]
front = { kind = "constant", value = 0.4 }
rear = { kind = "constant", value = 0.4 }
[[open_loop]]
start = 0.5
stop = 1.0
safe_stroke = [0.3, 0.5]
front = { shape = "steps", times = [0.5, 0.7], values = [2.0, -2.0] }
[[window]]
name = "all"
start = 0.0
band = 0.001
""", encoding="utf-8")
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["smc"]


def _bad(change):
    data = copy.deepcopy(PLAN)
    change(data)
    with pytest.raises(InputError) as err:
        _parse(data, "plan.toml", P)
    return str(err.value)


@pytest.mark.parametrize("change, words", [
    (lambda d: d.update(controller="lqr"), "controller = 'lqr'"),
    (lambda d: d["open_loop"][0].update(stop=0.5), "start < stop"),
    (lambda d: d["open_loop"][1].update(start=2.0), "previous segment"),
    (lambda d: d["open_loop"][0].update(safe_stroke=[0.3, 0.9]), "safe_stroke"),
    (lambda d: d["open_loop"][0].update(safe_stroke=0.3), "safe_stroke must be"),
    (lambda d: d["open_loop"][0]["front"].update(values=[2.0, 0.0, -12.0]), "-12"),
    (lambda d: d["open_loop"][0]["front"].update(shape="spline"), "shape = 'spline'"),
    (lambda d: d["open_loop"][0]["front"].update(times=[1.0, 1.0, 2.0]), "increase strictly"),
    (lambda d: d["open_loop"][0].pop("front"), "plays no command"),
    (lambda d: d["open_loop"][0].update(middle={}), "unknown key"),
])
def test_bad_segments_are_named(change, words):
    message = _bad(change)
    assert message.startswith("plan.toml: ") and words in message and "\n" not in message
