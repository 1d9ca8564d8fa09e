"""Validation of parameter, scenario and gain files (issue 4, point 1).

Every bad input must give an :class:`InputError` with a one-line message naming the file, the
key and the value; nothing may be accepted silently, nothing may raise another exception.
The first half checks each class of bad input by hand; the second half is a property test
(hypothesis) that mutates valid files and checks each outcome against an oracle written from
the documented ranges (the ``lo``/``hi`` metadata of the parameter fields, the gain schema,
the scenario format). ``test_malformed_input_count`` asserts at least 10,000 of the generated
inputs were malformed and rejected.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import math
import os
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dtaas.control.gains import SCHEMA, load_gains
from dtaas.control.layout import RBF_MAX_NODES
from dtaas.errors import InputError
from dtaas.params import Params, group_classes, load_params
from dtaas.plant.layout import CYLINDERS, DISTURBANCE_CHANNELS
from dtaas.scenario import builtin_names, load_scenario

# A warning while loading (e.g. a numpy overflow while sampling a reference) is a failure too;
# the plausibility warnings of valid values are tested in tests/test_plausibility.py.
pytestmark = [pytest.mark.filterwarnings("error"),
              pytest.mark.filterwarnings("ignore::dtaas.params.PlausibilityWarning")]

NAN, INF = math.nan, math.inf
DELETE = object()                       # marker: remove the key at this path

# --------------------------------------------------------------------------- TOML writing


def _toml_str(s: str) -> str:
    out = []
    for c in s:
        if c in '"\\':
            out.append("\\" + c)
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, datetime.date):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_str(str(k))} = {_toml_value(x)}"
                               for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def dumps(data: dict[str, Any]) -> str:
    """A TOML document: one line per top-level key, tables inline."""
    return "# written by test_validation\n" + "".join(
        f"{_toml_str(str(k))} = {_toml_value(v)}\n" for k, v in data.items())


# --------------------------------------------------------------------------- valid inputs

NOMINAL = {table: {f.name: getattr(getattr(Params(), table), f.name)
                   for f in dataclasses.fields(cls)}
           for table, cls in group_classes().items()}
META = {table: {f.name: f.metadata for f in dataclasses.fields(cls)}
        for table, cls in group_classes().items()}


def _builtin_text(kind: str, name: str) -> str:
    return resources.files("dtaas").joinpath("data", kind, f"{name}.toml").read_text("utf-8")


GAINS_PAPER = tomllib.loads(_builtin_text("gains", "paper"))
SCENARIOS = {name: tomllib.loads(_builtin_text("scenarios", name)) for name in builtin_names()}
# Two short scenarios covering what the built-ins do not: table profiles, the platform frame,
# sine/table/step disturbances, per-cylinder window starts.
SCENARIOS["short"] = {
    "name": "short", "description": "table and constant references", "duration": 2.0,
    "reference": {"frame": "cylinders",
                  "front": {"kind": "table", "times": [0.0, 1.0, 2.0], "values": [0.2, 0.3, 0.3]},
                  "rear": {"kind": "constant", "value": 0.5}},
    "disturbance": [
        {"channel": "force", "cylinder": "both", "shape": "sine", "amplitude": 100.0,
         "frequency": 2.0, "start": 0.5, "stop": 1.5, "phase": 0.1},
        {"channel": "sensor_offset", "cylinder": "rear", "shape": "table",
         "times": [0.0, 2.0], "values": [0.0, 0.001]},
        {"channel": "command_offset", "cylinder": "front", "shape": "step", "amplitude": 0.1,
         "start": 1.0}],
    "window": [{"name": "all", "start": 0.0, "band": {"front": 0.002, "rear": 0.003},
                "primary": "rms_error"},
               {"name": "late", "start": {"front": 1.0, "rear": 1.2}, "stop": 2.0,
                "band": 0.001}],
}
SCENARIOS["tilt"] = {
    "name": "tilt", "paper_figure": "-", "duration": 2.0,
    "reference": {"frame": "platform", "lift": {"kind": "constant", "value": 0.4},
                  "pitch": {"kind": "sine", "offset": 0.0, "amplitude": 0.05,
                            "frequency": 0.5}},
    "window": [{"name": "paper", "start": 0.0, "band": 0.002}],
}
STROKE = Params().cylinder.stroke
TS = Params().simulation.sample_time


# --------------------------------------------------------------------------- helpers

def _put(tree: Any, path: tuple, value: Any) -> None:
    node = tree
    for k in path[:-1]:
        node = node[k]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value


def edited(base: dict, *edits: tuple[tuple, Any]) -> dict:
    data = copy.deepcopy(base)
    for path, value in edits:
        _put(data, path, value)
    return data


def check_message(err: InputError, path: Path | None = None) -> str:
    msg = str(err)
    assert msg and "\n" not in msg and "\r" not in msg, repr(msg)
    assert "Traceback" not in msg
    if path is not None:
        assert str(path) in msg, msg
    return msg


def expect_error(load, path: Path, *fragments: str) -> str:
    with pytest.raises(InputError) as info:
        load(path)
    msg = check_message(info.value, path)
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in {msg!r}"
    return msg


def _write(path: Path, content: str | bytes) -> Path:
    if isinstance(content, str):
        content = content.encode("utf-8")
    path.write_bytes(content)
    return path


ALLOWED_WORDS = ("expected", "allowed", "must", "need", "shorter", "too long", "missing")


# =========================================================================== library tests

def test_writer_round_trips_the_valid_inputs(tmp_path):
    """The helpers' TOML writer reproduces the built-in files, so the cases below are fair."""
    p = _write(tmp_path / "params.toml", dumps(NOMINAL))
    assert load_params(p) == Params()
    g = _write(tmp_path / "gains.toml", dumps(GAINS_PAPER))
    assert load_gains(g).values == load_gains("paper").values
    for name, data in SCENARIOS.items():
        s = _write(tmp_path / f"{name}.toml", dumps(data))
        assert tomllib.loads(s.read_text("utf-8")) == data
        sc = load_scenario(s)
        if name in builtin_names():
            assert dataclasses.replace(sc, source="") == dataclasses.replace(
                load_scenario(name), source="")


PARAM_CASES = [
    ("unknown table", {"cylindre": {"bore": 0.08}}, ["[cylindre]", "allowed"]),
    ("unknown key", {"cylinder": {"diameter": 0.08}}, ["cylinder.diameter", "allowed"]),
    ("unprintable key", {"cylinder": {"a\nb": 1.0}}, ["cylinder.'a\\nb'"]),
    ("string for number", {"cylinder": {"bore": "0.08"}}, ["bore", "'0.08'", "[m]"]),
    ("list for number", {"cylinder": {"bore": [0.08]}}, ["bore", "[0.08]"]),
    ("bool for number", {"cylinder": {"bore": True}}, ["bore", "True"]),
    ("table for number", {"cylinder": {"bore": {"value": 0.08}}}, ["bore", "{'value': 0.08}"]),
    ("date for number", {"platform": {"mass": datetime.date(2020, 1, 2)}}, ["mass", "2020"]),
    ("number for bool", {"platform": {"coupled": 1}}, ["coupled = 1", "true or false"]),
    ("string for bool", {"sensors": {"noise": "yes"}}, ["noise = 'yes'", "true or false"]),
    ("number for table", {"cylinder": 0.08}, ["[cylinder]", "0.08"]),
    ("list for table", {"valve": [1, 2]}, ["[valve]", "[1, 2]"]),
    ("nan", {"cylinder": {"bore": NAN}}, ["bore = nan"]),
    ("inf", {"fluid": {"bulk_modulus": INF}}, ["bulk_modulus = inf"]),
    ("-inf", {"platform": {"cg_offset": -INF}}, ["cg_offset = -inf"]),
    ("nan int field", {"simulation": {"substeps": NAN}}, ["substeps = nan"]),
    ("huge integer", {"platform": {"mass": 10 ** 400}}, ["mass = 1000", "..."]),
    ("zero bore", {"cylinder": {"bore": 0.0}}, ["bore = 0.0", "> 0"]),
    ("negative bore", {"cylinder": {"bore": -0.08}}, ["bore = -0.08", "> 0"]),
    ("zero stroke", {"cylinder": {"stroke": 0.0}}, ["stroke = 0.0", "> 0"]),
    ("negative stroke", {"cylinder": {"stroke": -0.8}}, ["stroke = -0.8"]),
    ("zero piston mass", {"cylinder": {"piston_mass": 0}}, ["piston_mass = 0"]),
    ("negative mass", {"platform": {"mass": -2000.0}}, ["mass = -2000.0"]),
    ("zero density", {"fluid": {"density": 0.0}}, ["density = 0.0"]),
    ("negative bulk modulus", {"fluid": {"bulk_modulus": -1e9}}, ["bulk_modulus = -1000000000.0"]),
    ("zero supply", {"supply": {"supply_pressure": 0.0}}, ["supply_pressure = 0.0"]),
    ("negative leakage", {"cylinder": {"internal_leakage": -1e-13}}, ["internal_leakage = -1e-13",
                                                                      ">= 0"]),
    ("zero spool frequency", {"valve": {"spool_frequency": 0.0}}, ["spool_frequency = 0.0"]),
    ("negative stiffness", {"end_stop": {"stiffness": -1.0}}, ["stiffness = -1.0"]),
    ("zero resolution", {"sensors": {"position_resolution": 0.0}}, ["position_resolution"]),
    ("rod equal to bore", {"cylinder": {"rod": 0.08}}, ["rod = 0.08", "bore = 0.08"]),
    ("rod larger than bore", {"cylinder": {"rod": 0.1, "bore": 0.05}}, ["rod = 0.1",
                                                                        "bore = 0.05"]),
    ("dead zone reversed", {"valve": {"deadzone_lower": 1.2, "deadzone_upper": -1.5}},
     ["deadzone_lower = 1.2", "< 0"]),
    ("dead zone lower positive", {"valve": {"deadzone_lower": 0.5}}, ["deadzone_lower = 0.5"]),
    ("dead zone upper negative", {"valve": {"deadzone_upper": -0.5}}, ["deadzone_upper = -0.5"]),
    ("dead zone upper at limit", {"valve": {"deadzone_upper": 10.0}},
     ["deadzone_upper", "10 V", "command_limit"]),
    ("dead zone lower beyond limit", {"valve": {"deadzone_lower": -12.0}},
     ["deadzone_lower", "-12 V", "command_limit"]),
    ("limit inside dead zone", {"valve": {"command_limit": 1.0}}, ["limit 1 V"]),
    ("discharge coefficient > 1", {"valve": {"discharge_coefficient": 1.5}},
     ["discharge_coefficient = 1.5", "<= 1"]),
    ("breakaway below Coulomb", {"friction": {"breakaway_ratio": 0.5}}, ["breakaway_ratio = 0.5"]),
    ("zero sample time", {"simulation": {"sample_time": 0.0}}, ["sample_time = 0.0", "> 0"]),
    ("negative sample time", {"simulation": {"sample_time": -1e-3}}, ["sample_time = -0.001"]),
    ("sample time too long", {"simulation": {"sample_time": 0.5}}, ["sample_time = 0.5",
                                                                   "<= 0.1"]),
    ("zero substeps", {"simulation": {"substeps": 0}}, ["substeps = 0", ">= 1"]),
    ("unknown integrator", {"simulation": {"integrator": "euler"}},
     ["integrator = 'euler'", '"dopri5", "rk4"']),
    ("number integrator", {"simulation": {"integrator": 4}}, ["integrator = 4", "one of"]),
    ("zero rtol", {"simulation": {"rtol": 0.0}}, ["rtol = 0", ">= 1e-13"]),
    ("non-integer substeps", {"simulation": {"substeps": 2.5}}, ["substeps = 2.5", "integer"]),
    ("string substeps", {"simulation": {"substeps": "10"}}, ["substeps = '10'"]),
    ("negative seed", {"simulation": {"seed": -1}}, ["seed = -1"]),
    ("non-integer bits", {"sensors": {"pressure_bits": 12.5}}, ["pressure_bits = 12.5"]),
    ("tank above supply", {"supply": {"tank_pressure": 2.0e7}}, ["tank_pressure", "2e+07 Pa"]),
    ("relief below supply", {"supply": {"relief_pressure": 1.0e7}},
     ["relief_pressure", "1e+07 Pa"]),
    ("centre of gravity outside", {"platform": {"cg_offset": 0.9}}, ["cg_offset = 0.9",
                                                                    "spacing/2 = 0.8"]),
    ("platform too heavy", {"platform": {"mass": 20000.0}},
     ["cannot hold the static load", "front rod", "platform.mass = 20000 kg",
      "supply.supply_pressure = 1.6e+07 Pa", "cylinder.bore = 0.08 m"]),
    ("supply too low for the load", {"supply": {"supply_pressure": 2.0e6}},
     ["cannot hold the static load", "supply.supply_pressure = 2e+06 Pa"]),
    ("bore too small for the load", {"cylinder": {"bore": 0.03, "rod": 0.02}},
     ["cannot hold the static load", "cylinder.bore = 0.03 m"]),
]


@pytest.mark.parametrize("data, fragments", [c[1:] for c in PARAM_CASES],
                         ids=[c[0] for c in PARAM_CASES])
def test_bad_parameter_file(tmp_path, data, fragments):
    path = _write(tmp_path / "plant.toml", dumps(data))
    msg = expect_error(load_params, path, *fragments)
    assert msg.startswith(f"parameter file {path}: ")
    assert any(w in msg for w in ALLOWED_WORDS), msg


def test_params_replace_is_validated():
    with pytest.raises(InputError, match="Params.replace.*rod = 0.09"):
        Params().replace(cylinder={"rod": 0.09})
    with pytest.raises(InputError, match="unknown key valve.gain"):
        Params().replace(valve={"gain": 1.0})


SCENARIO_CASES = [
    # unknown keys
    ("unknown top key", "step", [(("durtion",), 10.0)], ["scenario.durtion", "allowed"]),
    ("unknown profile key", "step", [(("reference", "front", "finale"), 0.35)],
     ["reference.front.finale"]),
    ("unknown reference", "step", [(("reference", "middle"), {"kind": "constant",
                                                              "value": 0.3})],
     ["reference.middle"]),
    ("unknown window key", "step", [(("window", 0, "end"), 5.0)], ["window[0].end"]),
    ("unknown disturbance key", "step-disturbance", [(("disturbance", 0, "amp"), 1.0)],
     ["disturbance[0].amp"]),
    ("unknown move key", "target", [(("reference", "rear", "moves", 2, "speed"), 1.0)],
     ["reference.rear.moves[2].speed"]),
    ("unknown cylinder in window", "target", [(("window", 1, "start", "middle"), 5.5)],
     ["window[1].start.middle"]),
    ("unprintable key", "step", [(("reference", "front", "x\ty"), 0.3)],
     ["reference.front.'x\\ty'"]),
    # missing keys
    ("missing duration", "step", [(("duration",), DELETE)], ["missing key scenario.duration"]),
    ("missing window", "step", [(("window",), DELETE)], ["scenario.window"]),
    ("missing reference", "step", [(("reference",), DELETE)], ["scenario.reference"]),
    ("missing profile key", "step", [(("reference", "front", "final"), DELETE)],
     ["reference.front.final"]),
    ("missing pulse stop", "step-disturbance", [(("disturbance", 1, "stop"), DELETE)],
     ["disturbance[1].stop"]),
    ("missing cylinder", "step", [(("reference", "rear"), DELETE)], ["reference.rear"]),
    # wrong types
    ("string duration", "step", [(("duration",), "10")], ["duration = '10'"]),
    ("list duration", "step", [(("duration",), [10.0])], ["duration = [10.0]"]),
    ("bool duration", "step", [(("duration",), True)], ["duration = True"]),
    ("string final", "step", [(("reference", "front", "final"), "0.35")],
     ["reference.front.final = '0.35'"]),
    ("string band", "sine", [(("window", 0, "band"), "wide")], ["window[0].band = 'wide'"]),
    ("number kind", "step", [(("reference", "front", "kind"), 5)], ["reference.front.kind = 5",
                                                                     "step, sine"]),
    ("list kind", "step", [(("reference", "front", "kind"), ["step"])],
     ["reference.front.kind = ['step']"]),
    ("number name", "step", [(("name",), 5)], ["name = 5", "string"]),
    ("empty name", "step", [(("name",), "")], ["name = ''"]),
    ("number description", "step", [(("description",), 5)], ["description = 5", "string"]),
    ("table paper_figure", "step", [(("paper_figure",), {"a": 1})], ["paper_figure = {'a': 1}"]),
    ("bad window name", "step", [(("window", 0, "name"), "a b")], ["window[0].name = 'a b'"]),
    ("unknown frame", "step", [(("reference", "frame"), "world")],
     ["reference.frame = 'world'", "'cylinders' or 'platform'"]),
    ("unknown metric", "step", [(("window", 0, "primary"), "median")],
     ["window[0].primary = 'median'", "settling_time"]),
    ("profile not a table", "step", [(("reference", "front"), 0.3)],
     ["reference.front must be a table, got 0.3"]),
    ("disturbance not a list", "step", [(("disturbance",), {"channel": "force"})],
     ["disturbance must be a list"]),
    ("window not a list", "step", [(("window",), {"name": "a"})], ["window must be a"]),
    ("table times not a list", "short", [(("reference", "front", "times"), 1.0)],
     ["reference.front.times"]),
    # NaN / inf
    ("nan duration", "step", [(("duration",), NAN)], ["duration = nan"]),
    ("inf duration", "step", [(("duration",), INF)], ["duration = inf"]),
    ("inf final", "step", [(("reference", "front", "final"), INF)],
     ["reference.front.final = inf"]),
    ("nan amplitude", "sine", [(("reference", "rear", "amplitude"), NAN)],
     ["reference.rear.amplitude = nan"]),
    ("-inf band", "sine", [(("window", 0, "band"), -INF)], ["window[0].band = -inf"]),
    ("nan disturbance", "step-disturbance", [(("disturbance", 0, "amplitude"), NAN)],
     ["disturbance[0].amplitude = nan"]),
    ("nan move", "target", [(("reference", "front", "moves", 1, "position"), NAN)],
     ["reference.front.moves[1].position = nan"]),
    ("nan table time", "short", [(("reference", "front", "times", 1), NAN)],
     ["reference.front.times = nan"]),
    ("huge integer", "step", [(("duration",), 16 ** 400)], ["duration = ", "..."]),
    # zero / negative
    ("zero duration", "step", [(("duration",), 0.0)], ["duration = 0.0", "> 0"]),
    ("negative duration", "step", [(("duration",), -1)], ["duration = -1"]),
    ("duration below ten samples", "step", [(("duration",), 0.005)],
     ["duration = 0.005", "ten samples"]),
    ("duration too long", "step", [(("duration",), 1.0e6)], ["duration = 1e+06", "too long"]),
    ("zero frequency", "sine", [(("reference", "front", "frequency"), 0.0)],
     ["reference.front.frequency = 0.0", "> 0"]),
    ("zero max velocity", "target", [(("reference", "front", "max_velocity"), 0)],
     ["reference.front.max_velocity = 0"]),
    ("negative acceleration", "target", [(("reference", "rear", "max_acceleration"), -0.2)],
     ["reference.rear.max_acceleration = -0.2"]),
    ("zero band", "sine", [(("window", 0, "band"), 0.0)], ["window[0].band = 0.0"]),
    ("negative band per cylinder", "step", [(("window", 0, "band", "front"), -0.001)],
     ["window[0].band.front = -0.001"]),
    ("negative window start", "step", [(("window", 0, "start"), -1.0)],
     ["window[0].start = -1.0", ">= 0"]),
    ("negative disturbance start", "step-disturbance", [(("disturbance", 0, "start"), -1.0)],
     ["disturbance[0].start = -1.0"]),
    ("negative move time", "target", [(("reference", "front", "moves", 0, "time"), -1.0)],
     ["reference.front.moves[0].time = -1.0"]),
    ("zero disturbance frequency", "short", [(("disturbance", 0, "frequency"), 0.0)],
     ["disturbance[0].frequency = 0.0"]),
    # references outside [0, stroke]
    ("step beyond stroke", "step", [(("reference", "front", "final"), 0.9)],
     ["front reference leaves the stroke", "0.9 m", "0 .. 0.8 m"]),
    ("step below zero", "step", [(("reference", "rear", "initial"), -0.01)],
     ["rear reference leaves the stroke", "-0.01"]),
    ("sine beyond stroke", "sine", [(("reference", "rear", "amplitude"), 0.45)],
     ["rear reference leaves the stroke", "0 .. 0.8 m"]),
    ("constant beyond stroke", "short", [(("reference", "rear", "value"), 0.85)],
     ["rear reference", "0.85"]),
    ("table beyond stroke", "short", [(("reference", "front", "values", 2), 0.81)],
     ["front reference", "0.809"]),
    ("move beyond stroke", "target", [(("reference", "front", "moves", 0, "position"), 0.9)],
     ["front reference", "0.9"]),
    ("platform tilt beyond stroke", "tilt", [(("reference", "pitch", "amplitude"), 0.6)],
     ["reference leaves the stroke"]),
    ("lift beyond stroke", "tilt", [(("reference", "lift", "value"), 0.79)],
     ["front reference leaves the stroke"]),
    # extreme finite numbers that make the sampled references or disturbances non-finite
    ("table times too close", "short", [(("reference", "front", "times", 1), 5e-324)],
     ["front reference velocity is not finite"]),
    ("huge sine frequency", "sine", [(("reference", "front", "frequency"), 1.7e308)],
     ["front reference leaves the stroke", "nan"]),
    ("huge disturbance frequency", "short", [(("disturbance", 0, "frequency"), 1.7e308)],
     ["disturbance[0] is not finite"]),
    ("huge disturbance table", "short", [(("disturbance", 1, "values"), [-1.7e308, 1.7e308])],
     ["disturbance[1] is not finite"]),
    # windows
    ("window start at duration", "sine", [(("window", 0, "start"), 20.0)],
     ["window[0]", "start 20 s", "duration 20 s"]),
    ("window stop after duration", "step", [(("window", 0, "stop"), 11.0)], ["stop 11 s"]),
    ("window shorter than a sample", "step", [(("window", 0, "start"), 5.0),
                                              (("window", 0, "stop"), 5.0005)],
     ["window[0] spans 0.0005 s", "one sample (0.001 s)"]),
    ("window start after stop", "step", [(("window", 0, "start"), 5.0),
                                         (("window", 0, "stop"), 3.0)],
     ["start 5 s, stop 3 s"]),
    ("window start per cylinder after stop", "target", [(("window", 1, "start", "rear"), 10.5)],
     ["window[1]", "start 10.5 s, stop 10 s"]),
    ("zero window stop", "step", [(("window", 0, "stop"), 0.0)], ["window[0].stop = 0.0"]),
    ("duplicate window names", "target", [(("window", 2, "name"), "move_1")],
     ["window[2].name = 'move_1'", "unique"]),
    ("empty window list", "step", [(("window",), [])], ["window must be a non-empty list"]),
    # disturbances
    ("disturbance stop at start", "step-disturbance", [(("disturbance", 0, "stop"), 8.0)],
     ["disturbance[0].stop = 8 s", "start = 8 s"]),
    ("disturbance stop before start", "step-disturbance", [(("disturbance", 1, "stop"), 7.0)],
     ["disturbance[1].stop = 7 s"]),
    ("sine disturbance stop before start", "short", [(("disturbance", 0, "stop"), 0.2)],
     ["disturbance[0].stop = 0.2 s"]),
    ("unknown channel", "step-disturbance", [(("disturbance", 0, "channel"), "pressure")],
     ["disturbance[0].channel = 'pressure'", "spool_offset"]),
    ("list channel", "step-disturbance", [(("disturbance", 0, "channel"), ["force"])],
     ["disturbance[0].channel = ['force']"]),
    ("unknown cylinder", "step-disturbance", [(("disturbance", 1, "cylinder"), "middle")],
     ["disturbance[1].cylinder = 'middle'", "front, rear or both"]),
    ("unknown shape", "step-disturbance", [(("disturbance", 0, "shape"), "ramp")],
     ["disturbance[0].shape = 'ramp'"]),
    ("table shape not a table", "short", [(("disturbance", 0, "shape"), {"x": 1})],
     ["disturbance[0].shape = {'x': 1}"]),
    ("disturbance table unsorted", "short", [(("disturbance", 1, "times"), [1.0, 0.5])],
     ["disturbance[1].times must increase"]),
    # moves and tables
    ("moves overlapping", "target", [(("reference", "front", "moves", 1, "time"), 2.0)],
     ["reference.front.moves[1].time = 2 s", "ends at 5 s"]),
    ("moves empty", "target", [(("reference", "front", "moves"), [])],
     ["reference.front.moves must be a non-empty list"]),
    ("move not a table", "target", [(("reference", "front", "moves", 0), 1.0)],
     ["reference.front.moves[0] must be a table, got 1.0"]),
    ("table times unsorted", "short", [(("reference", "front", "times"), [0.0, 1.0, 1.0])],
     ["reference.front.times must increase"]),
    ("table lengths differ", "short", [(("reference", "front", "values"), [0.2, 0.3])],
     ["reference.front.times and reference.front.values"]),
]


@pytest.mark.parametrize("base, edits, fragments", [c[1:] for c in SCENARIO_CASES],
                         ids=[c[0] for c in SCENARIO_CASES])
def test_bad_scenario_file(tmp_path, base, edits, fragments):
    path = _write(tmp_path / "case.toml", dumps(edited(SCENARIOS[base], *edits)))
    msg = expect_error(load_scenario, path, *fragments)
    assert msg.startswith(f"scenario file {path}: ")
    assert any(w in msg for w in ALLOWED_WORDS + ("leaves the stroke", "starts before")), msg


def test_scenario_reference_checked_against_the_given_params(tmp_path):
    """The stroke and the sample time come from the parameters the scenario is loaded with."""
    path = _write(tmp_path / "s.toml", dumps(SCENARIOS["step"]))
    short = Params().replace(cylinder={"stroke": 0.36})
    expect_error(lambda p: load_scenario(p, short), path, "rear reference", "0 .. 0.36 m")
    slow = Params().replace(simulation={"sample_time": 0.1})
    short_run = _write(tmp_path / "r.toml", dumps(edited(SCENARIOS["step"], (("duration",), 0.9),
                                                         (("window", 0, "start"), 0.5))))
    expect_error(lambda p: load_scenario(p, slow), short_run, "duration = 0.9", "ten samples")


def test_unknown_scenario_name():
    with pytest.raises(InputError) as info:
        load_scenario("stepp")
    msg = check_message(info.value)
    assert "'stepp'" in msg and "not a built-in scenario" in msg and "step-large" in msg


GAIN_CASES = [
    ("unknown table", [(("mpc",), {"horizon": 10})], ["unknown table [mpc]", "allowed"]),
    ("unknown key", [(("pid", "kq"), 0.1)], ["unknown key pid.kq", "allowed"]),
    ("number for table", [(("pid",), 1.0)], ["[pid] must be a table", "got 1.0"]),
    ("string for number", [(("pid", "kp"), "0.19")], ["pid.kp = '0.19'", "> 0", "[V/mm]"]),
    ("list for number", [(("pid", "kp"), [0.19])], ["pid.kp = [0.19]"]),
    ("bool for number", [(("pid", "kp"), True)], ["pid.kp = True"]),
    ("number for bool", [(("asmc", "observer"), 1)], ["asmc.observer = 1", "true or false"]),
    ("nan", [(("smc", "k1"), NAN)], ["smc.k1 = nan"]),
    ("inf", [(("asmc", "gamma"), INF)], ["asmc.gamma = inf"]),
    ("huge integer", [(("pid", "kp"), 10 ** 400)], ["pid.kp = 1000", "..."]),
    ("zero", [(("pid", "kp"), 0.0)], ["pid.kp = 0.0", "> 0"]),
    ("negative", [(("smc", "phi"), -1.0)], ["smc.phi = -1.0", "> 0"]),
    ("negative closed", [(("pid", "ki"), -0.1)], ["pid.ki = -0.1", ">= 0"]),
    ("exponent above one", [(("asmc", "alpha"), 1.5)], ["asmc.alpha = 1.5", "<= 1"]),
    ("zero exponent", [(("asmc", "beta"), 0.0)], ["asmc.beta = 0.0"]),
    ("centre rate above one", [(("asmc", "centre_rate"), 2.0)], ["asmc.centre_rate = 2.0"]),
    ("non-integer nodes", [(("asmc", "max_nodes"), 2.5)], ["asmc.max_nodes = 2.5", "integer"]),
    ("zero nodes", [(("asmc", "max_nodes"), 0)], ["asmc.max_nodes = 0", ">= 1"]),
    ("too many nodes", [(("asmc", "max_nodes"), RBF_MAX_NODES + 1)],
     [f"asmc.max_nodes = {RBF_MAX_NODES + 1}"]),
    ("negative watchdog", [(("safety", "watchdog_time"), -0.25)],
     ["safety.watchdog_time = -0.25"]),
    ("number description", [(("description",), 5)], ["description = 5", "string"]),
    ("list method", [(("method",), ["a"])], ["method = ['a']", "string"]),
]


@pytest.mark.parametrize("edits, fragments", [c[1:] for c in GAIN_CASES],
                         ids=[c[0] for c in GAIN_CASES])
def test_bad_gain_file(tmp_path, edits, fragments):
    path = _write(tmp_path / "g.toml", dumps(edited(GAINS_PAPER, *edits)))
    msg = expect_error(load_gains, path, *fragments)
    assert msg.startswith(f"gain file {path}: ")
    assert any(w in msg for w in ALLOWED_WORDS), msg


# --------------------------------------------------------------------------- file problems

LOADERS = [("parameter", load_params), ("scenario", load_scenario), ("gain", load_gains)]
BAD_CONTENT = [
    ("empty", b"", "is empty"),
    ("whitespace", b"  \n\t\n", "is empty"),
    ("binary", b"bore = 0.08\n\x00\x01\x02", "is binary"),
    ("utf-16 bom", b"\xff\xfeb\x00", "is binary"),
    ("non-utf8", b"\xff\xfe = 1\n", "is not UTF-8 (byte 0)"),
    ("latin-1", "name = \"d\xe9bit\"\n".encode("latin-1"), "is not UTF-8 (byte 9)"),
    ("malformed", b"[cylinder\nbore = 0.08\n", "malformed TOML (Expected ']'"),
    ("double equals", b"x = = 1\n", "malformed TOML (Invalid value"),
    ("unterminated string", b'name = "step\n', "malformed TOML (Illegal character"),
    ("duplicate key", b"[cylinder]\nbore = 0.08\nbore = 0.09\n", "malformed TOML"),
    ("invalid date", b"x = 2021-02-30\n", "malformed TOML (Invalid date"),
    ("deep nesting", b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
    ("deep inline tables", b"x = " + b"{a = " * 3000 + b"1" + b"}" * 3000 + b"\n",
     "nested too deeply"),
    ("too many digits", b"x = " + b"9" * 5000 + b"\n", "malformed TOML (Exceeds the limit"),
    ("utf-8 bom", b"\xef\xbb\xbfx = 1\n", "malformed TOML"),
]


@pytest.mark.parametrize("what, load", LOADERS, ids=[w for w, _ in LOADERS])
@pytest.mark.parametrize("content, fragment", [c[1:] for c in BAD_CONTENT],
                         ids=[c[0] for c in BAD_CONTENT])
def test_bad_file_content(tmp_path, what, load, content, fragment):
    path = _write(tmp_path / "bad.toml", content)
    msg = expect_error(load, path, fragment)
    assert msg.startswith(f"{what} file {path}: ")


@pytest.mark.parametrize("what, load", LOADERS, ids=[w for w, _ in LOADERS])
def test_missing_file(tmp_path, what, load):
    path = tmp_path / "nowhere" / "missing.toml"
    assert expect_error(load, path, "not found") == f"{what} file {path}: not found"


@pytest.mark.parametrize("what, load", LOADERS, ids=[w for w, _ in LOADERS])
def test_directory_as_file(tmp_path, what, load):
    path = tmp_path / "adir.toml"
    path.mkdir()
    expect_error(load, path, "is not a regular file")


@pytest.mark.parametrize("what, load", LOADERS, ids=[w for w, _ in LOADERS])
def test_file_name_too_long(tmp_path, what, load):
    path = tmp_path / ("a" * 300 + ".toml")
    expect_error(load, path, "cannot be read", "too long")


@pytest.mark.parametrize("what, load", LOADERS, ids=[w for w, _ in LOADERS])
def test_unreadable_file_chmod(tmp_path, what, load):
    if os.geteuid() == 0:
        pytest.skip("root reads files whatever their mode (see test_unreadable_file)")
    path = _write(tmp_path / "locked.toml", dumps(NOMINAL))
    path.chmod(0)
    try:
        expect_error(load, path, "cannot be read", "Permission denied")
    finally:
        path.chmod(0o644)


@pytest.mark.parametrize("what, load", LOADERS, ids=[w for w, _ in LOADERS])
def test_unreadable_file(tmp_path, monkeypatch, what, load):
    """A read that fails with EACCES (as for a mode-000 file of another user)."""
    path = _write(tmp_path / "locked.toml", dumps(NOMINAL))

    def refuse(self):
        raise PermissionError(13, "Permission denied", str(self))
    monkeypatch.setattr(Path, "read_bytes", refuse)
    expect_error(load, path, "cannot be read (Permission denied)")


def test_non_printable_file_name(tmp_path):
    """A file name with a newline is quoted, so the message stays on one line."""
    path = _write(tmp_path / "two\nlines.toml", b"[cylinder]\nbore = -1.0\n")
    with pytest.raises(InputError) as info:
        load_params(path)
    msg = check_message(info.value)
    assert "two\\nlines.toml" in msg and "bore = -1.0" in msg


# =========================================================================== property tests
#
# Each property test starts from valid data, applies random mutations, writes a TOML file and
# loads it. The outcome must be InputError (one line, naming the file) or acceptance, and it
# is checked against an oracle: for parameters and gains the oracle decides validity exactly
# from the documented ranges; for scenarios, mutations known to be invalid must raise and an
# accepted scenario must satisfy the documented constraints.

TALLY: dict[str, list[int]] = {}        # test -> [generated, rejected]
BUDGET = {"params": 3000, "gains": 2600, "scenario": 3400, "stroke": 1200, "bytes": 1800}
PROPERTY = settings(deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


def _count(test: str, rejected: bool) -> None:
    tally = TALLY.setdefault(test, [0, 0])
    tally[0] += 1
    tally[1] += rejected


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def _load(load, path: Path, content: str | bytes):
    """(result, None) or (None, message); any other exception fails the test.

    The file is removed afterwards: on ext4, overwriting a file in place costs milliseconds.
    """
    _write(path, content)
    try:
        return load(path), None
    except InputError as err:
        return None, check_message(err, path)
    finally:
        path.unlink()


# --- values ---------------------------------------------------------------------------------

unknown_names = st.text(max_size=6).map(lambda s: "zz_" + s)
wrong_types = st.one_of(
    st.text(max_size=8), st.booleans(), st.dates(),
    st.lists(st.one_of(st.integers(-3, 3), st.floats(-1, 1)), max_size=3),
    st.dictionaries(unknown_names, st.integers(-3, 3), max_size=2))
non_finite = st.one_of(st.sampled_from([NAN, INF, -INF]),
                       st.integers(2 ** 1024, 10 ** 400), st.integers(-10 ** 400, -2 ** 1024))
any_number = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                       st.integers(-10 ** 20, 10 ** 20))
any_value = st.one_of(any_number, non_finite, wrong_types)


def _number_in(lo: float | None, hi: float | None) -> st.SearchStrategy:
    """Finite numbers near and inside the range, to exercise acceptance and the boundaries."""
    lo_ = lo if lo is not None else -1e3
    hi_ = hi if hi is not None else max(lo_, 0) * 10 + 1e3
    near = [x for x in (lo, hi) if x is not None]
    floats = st.floats(float(lo_), float(hi_))
    return st.one_of(floats, st.sampled_from(near or [0.0]),
                     st.integers(math.ceil(lo_), math.floor(hi_)) if hi_ - lo_ >= 1 else floats)


def _tree_paths(tree: Any, prefix: tuple = ()) -> list[tuple[tuple, Any]]:
    out = []
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) \
        if isinstance(tree, list) else ()
    for k, v in items:
        out.append((prefix + (k,), v))
        out.extend(_tree_paths(v, prefix + (k,)))
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# --- parameters -----------------------------------------------------------------------------

def _param_value_ok(v: Any, meta: dict) -> bool:
    """Oracle for one value, from the field's documented kind and range."""
    if meta["kind"] is bool:
        return isinstance(v, bool)
    if meta["kind"] is str:
        return isinstance(v, str) and v in meta["choices"]
    if not _is_number(v):
        return False
    if meta["kind"] is int and isinstance(v, float) and not (math.isfinite(v) and v == int(v)):
        return False
    if isinstance(v, int) and abs(v) > 1e308:
        return False
    if not math.isfinite(v):
        return False
    lo, hi = meta["lo"], meta["hi"]
    if lo is not None and (v <= lo if meta["lo_open"] else v < lo):
        return False
    if hi is not None and (v >= hi if meta["hi_open"] else v > hi):
        return False
    return True


def params_oracle(data: Any) -> bool:
    """Is this parameter file valid? Written from the documented ranges and constraints."""
    merged = copy.deepcopy(NOMINAL)
    for table, values in data.items():
        if table not in META or not isinstance(values, dict):
            return False
        for key, v in values.items():
            if key not in META[table] or not _param_value_ok(v, META[table][key]):
                return False
            merged[table][key] = v
    s, c, v, p = merged["supply"], merged["cylinder"], merged["valve"], merged["platform"]
    if not (s["tank_pressure"] < s["supply_pressure"] < s["relief_pressure"]
            < s["rated_pressure"] and c["rod"] < c["bore"]
            and -v["command_limit"] < v["deadzone_lower"] < 0 < v["deadzone_upper"]
            < v["command_limit"]
            and abs(p["cg_offset"]) < p["spacing"] / 2):
        return False
    # each rod's static load (M (1/2 +- e/l1) + mp) g below A1 ps - A2 pt
    a1, a2 = math.pi / 4 * c["bore"] ** 2, math.pi / 4 * (c["bore"] ** 2 - c["rod"] ** 2)
    share = 0.5 + abs(p["cg_offset"]) / p["spacing"]
    load = (p["mass"] * share + c["piston_mass"]) * p["gravity"]
    return load < a1 * s["supply_pressure"] - a2 * s["tank_pressure"]


def _mutate_params(draw, data: dict) -> None:
    op = draw(st.sampled_from(["replace", "replace", "replace", "in_range", "delete",
                               "unknown", "nest", "unnest", "rename"]))
    leaves = [(t, k) for t in data if isinstance(data[t], dict) for k in data[t]]
    if op in ("replace", "in_range", "nest", "rename", "delete", "unnest") and not leaves:
        op = "unknown"
    if op == "replace":
        t, k = draw(st.sampled_from(leaves))
        data[t][k] = draw(any_value)
    elif op == "in_range":
        t, k = draw(st.sampled_from(leaves))
        meta = META.get(t, {}).get(k)
        if meta is not None and meta["kind"] is str:
            data[t][k] = draw(st.sampled_from(meta["choices"]))
        elif meta is not None and meta["kind"] is not bool:
            data[t][k] = draw(_number_in(meta["lo"], meta["hi"]))
        else:
            data[t][k] = draw(st.booleans())
    elif op == "delete":
        if draw(st.booleans()):
            del data[draw(st.sampled_from(sorted(data)))]
        else:
            t, k = draw(st.sampled_from(leaves))
            del data[t][k]
    elif op == "unknown":
        tables = [t for t in data if isinstance(data[t], dict)]
        if tables and draw(st.booleans()):
            data[draw(st.sampled_from(tables))][draw(unknown_names)] = draw(any_value)
        else:
            data[draw(unknown_names)] = draw(st.one_of(any_value, st.dictionaries(
                st.sampled_from(["bore", "mass", "x"]), any_number, max_size=2)))
    elif op == "nest":
        t, k = draw(st.sampled_from(leaves))
        data[t][k] = draw(st.sampled_from([[data[t][k]], {k: data[t][k]}]))
    elif op == "unnest":
        t = draw(st.sampled_from(sorted(data)))
        inner = data[t]
        data[t] = next(iter(inner.values())) if isinstance(inner, dict) and inner \
            else draw(any_value)
    else:                                               # a misspelt key
        t, k = draw(st.sampled_from(leaves))
        new = draw(st.sampled_from([k + "s", k.upper(), k.replace("_", "-"), k[:-1], "_" + k]))
        data[t][new] = data[t].pop(k)


@st.composite
def param_files(draw):
    data = copy.deepcopy(NOMINAL)
    if draw(st.booleans()):                                    # a file of a few overrides
        keep = draw(st.lists(st.sampled_from([(t, k) for t in NOMINAL for k in NOMINAL[t]]),
                             max_size=6))
        data = {}
        for t, k in keep:
            data.setdefault(t, {})[k] = NOMINAL[t][k]
    for _ in range(draw(st.integers(1, 3))):
        _mutate_params(draw, data)
    return data


@settings(PROPERTY, max_examples=BUDGET["params"])
@given(data=param_files())
def test_property_parameter_files(fuzz_dir, data):
    path = fuzz_dir / "params.toml"
    result, msg = _load(load_params, path, dumps(data))
    valid = params_oracle(data)
    _count("params", msg is not None)
    if valid:
        assert msg is None, f"valid parameters rejected: {msg}"
        for table, values in data.items():
            for key, v in values.items():
                assert getattr(getattr(result, table), key) == META[table][key]["kind"](v)
    else:
        assert msg is not None, f"invalid parameters accepted silently: {data!r}"


# --- gains ----------------------------------------------------------------------------------

def gains_oracle(data: dict) -> bool:
    """Is this gain file valid? From the schema: units, ranges; missing keys are the paper's."""
    if set(data) - set(SCHEMA) - {"description", "method"}:
        return False
    if any(not isinstance(data[k], str) for k in ("description", "method") if k in data):
        return False
    for section, schema in SCHEMA.items():
        table = data.get(section, {})
        if not isinstance(table, dict) or set(table) - set(schema):
            return False
        for key, v in table.items():
            spec = schema[key]
            if spec.boolean:
                if not isinstance(v, bool):
                    return False
                continue
            if not _is_number(v) or (isinstance(v, int) and abs(v) > 1e308) \
                    or not math.isfinite(v):
                return False
            if not ((v >= spec.lo if spec.lo_closed else v > spec.lo) and v <= spec.hi):
                return False
            if key == "max_nodes" and v != int(v):
                return False
    return True


def _mutate_gains(draw, data: dict) -> None:
    op = draw(st.sampled_from(["replace", "replace", "in_range", "delete", "unknown", "nest",
                               "unnest", "rename", "text"]))
    leaves = [(s, k) for s in data if isinstance(data[s], dict) for k in data[s]]
    if op in ("replace", "in_range", "nest", "rename", "delete", "unnest") and not leaves:
        op = "unknown"
    if op == "replace":
        s, k = draw(st.sampled_from(leaves))
        data[s][k] = draw(any_value)
    elif op == "in_range":
        s, k = draw(st.sampled_from(leaves))
        spec = SCHEMA.get(s, {}).get(k)
        if spec is None or spec.boolean:
            data[s][k] = draw(st.booleans())
        else:
            data[s][k] = draw(_number_in(spec.lo, spec.hi if math.isfinite(spec.hi) else None))
    elif op == "delete":
        if draw(st.booleans()) or not leaves:
            del data[draw(st.sampled_from(sorted(data)))]
        else:
            s, k = draw(st.sampled_from(leaves))
            del data[s][k]
    elif op == "unknown":
        tables = [s for s in data if isinstance(data[s], dict)]
        target = data[draw(st.sampled_from(tables))] if tables and draw(st.booleans()) else data
        target[draw(unknown_names)] = draw(any_value)
    elif op == "nest":
        s, k = draw(st.sampled_from(leaves))
        data[s][k] = draw(st.sampled_from([[data[s][k]], {k: data[s][k]}]))
    elif op == "unnest":
        s = draw(st.sampled_from(sorted(data)))
        inner = data[s]
        data[s] = next(iter(inner.values())) if isinstance(inner, dict) and inner \
            else draw(any_value)
    elif op == "rename":
        s, k = draw(st.sampled_from(leaves))
        new = draw(st.sampled_from([k + "s", k.upper(), k[:-1], "_" + k]))
        data[s][new] = data[s].pop(k)
    else:                                              # description / method
        data[draw(st.sampled_from(["description", "method"]))] = draw(any_value)


@st.composite
def gain_files(draw):
    data = copy.deepcopy(GAINS_PAPER)
    for _ in range(draw(st.integers(1, 3))):
        _mutate_gains(draw, data)
    return data


@settings(PROPERTY, max_examples=BUDGET["gains"])
@given(data=gain_files())
def test_property_gain_files(fuzz_dir, data):
    path = fuzz_dir / "gains.toml"
    result, msg = _load(load_gains, path, dumps(data))
    valid = gains_oracle(data)
    _count("gains", msg is not None)
    if valid:
        assert msg is None, f"valid gains rejected: {msg}"
        assert result.values == {s: {**GAINS_PAPER[s], **data.get(s, {})} for s in SCHEMA}
    else:
        assert msg is not None, f"invalid gains accepted silently: {data!r}"


# --- scenarios ------------------------------------------------------------------------------

OPTIONAL_KEYS = {"description", "paper_figure", "disturbance", "frame", "phase", "primary",
                 "ranked", "limit"}
ENUM_KEYS = {"kind", "frame", "channel", "cylinder", "shape", "primary"}


def _optional(data: dict, path: tuple) -> bool:
    """May the key at ``path`` be left out (the format's optional keys)?"""
    key = path[-1]
    if key in OPTIONAL_KEYS:
        return True
    if key == "stop":
        if path[0] == "window":
            return True
        parent = _get(data, path[:-1])
        return path[0] == "disturbance" and parent.get("shape") in ("step", "sine")
    return False


def _get(tree: Any, path: tuple) -> Any:
    for k in path:
        tree = tree[k]
    return tree


def _sign_rule(path: tuple) -> str | None:
    """'positive' or 'nonneg' where the format requires it of the number at ``path``."""
    key, parent = path[-1], (path[-2] if len(path) > 1 else None)
    if path == ("duration",) or key in ("frequency", "max_velocity", "max_acceleration"):
        return "positive"
    if path[0] == "window":
        if "band" in (key, parent) or key == "stop":
            return "positive"
        if "start" in (key, parent):
            return "nonneg"
    if path[0] == "disturbance" and key in ("start", "stop"):
        return "nonneg"
    if "moves" in path and key == "time":
        return "nonneg"
    return None


def _duration_safe(path: tuple, strategy):
    """Durations of 100 s .. 5e4 s are valid but sample slowly: keep them out of the fuzz."""
    if path == ("duration",):
        return strategy.filter(lambda v: not (_is_number(v) and 100 < abs(v) <= 1e5))
    return strategy


def _neutral_mutation(draw, data: dict) -> None:
    """A mutation that may or may not make the scenario invalid (no verdict expected)."""
    paths = _tree_paths(data)
    numbers = [(p, v) for p, v in paths if _is_number(v)]
    lists = [(p, v) for p, v in paths if isinstance(v, list) and v]
    optional = [p for p, _ in paths if isinstance(p[-1], str) and _optional(data, p)]
    op = draw(st.sampled_from(["scale", "scale", "number", "drop", "duplicate", "optional"]))
    if op in ("scale", "number") and numbers:
        p, v = draw(st.sampled_from(numbers))
        if op == "scale":
            _put(data, p, v * draw(st.sampled_from([0.0, 0.5, 0.9, 1.1, 2.0, -1.0])))
        else:
            _put(data, p, draw(_duration_safe(p, any_number)))
    elif op in ("drop", "duplicate") and lists:
        p, v = draw(st.sampled_from(lists))
        i = draw(st.integers(0, len(v) - 1))
        if op == "drop":
            del v[i]
        else:
            v.insert(i, copy.deepcopy(v[i]))
    elif optional:
        _put(data, draw(st.sampled_from(optional)), DELETE)


def _final_mutation(draw, data: dict) -> tuple[bool, str]:
    """The last mutation; returns (known to be invalid, description)."""
    paths = _tree_paths(data)
    numbers = [p for p, v in paths if _is_number(v)]
    strings = [p for p, v in paths if isinstance(v, str)]
    dicts = [()] + [p for p, v in paths if isinstance(v, dict)]
    keyed = [p for p, _ in paths if isinstance(p[-1], str)]
    signed = [p for p in numbers if _sign_rule(p)]
    containers = [p for p, v in paths if isinstance(v, (dict, list))]
    ops = ["unknown_key", "delete", "unnest"]
    ops += ["non_finite", "wrong_type", "nest", "number", "stroke"] if numbers else []
    ops += ["string_type", "bogus_enum"] if strings else []
    ops += ["sign"] if signed else []
    op = draw(st.sampled_from(ops))
    if op == "unknown_key":
        p = draw(st.sampled_from(dicts))
        _get(data, p)[draw(unknown_names)] = draw(any_value)
        return True, f"unknown key in {p}"
    if op == "delete":
        p = draw(st.sampled_from(keyed))
        must = not _optional(data, p)
        _put(data, p, DELETE)
        return must, f"deleted {p}"
    if op == "unnest" and containers:
        p = draw(st.sampled_from(containers))
        inner = [v for _, v in _tree_paths(_get(data, p)) if not isinstance(v, (dict, list))]
        value = draw(st.sampled_from(inner)) if inner else draw(any_value)
        per_cylinder = p[0] == "window" and p[-1] in ("start", "band")
        _put(data, p, value)
        return not (per_cylinder and _is_number(value)), f"unnested {p}"
    if op == "unnest":
        _put(data, ("window",), draw(any_value))
        return True, "window replaced"
    if op == "non_finite":
        p = draw(st.sampled_from(numbers))
        _put(data, p, draw(non_finite))
        return True, f"non-finite {p}"
    if op == "wrong_type":
        p = draw(st.sampled_from(numbers))
        _put(data, p, draw(wrong_types))
        return True, f"wrong type {p}"
    if op == "nest":
        p = draw(st.sampled_from(numbers + strings))
        v = _get(data, p)
        _put(data, p, draw(st.sampled_from([[v], {"zz": v}, [v, v]])))
        return True, f"nested {p}"
    if op == "number":
        p = draw(st.sampled_from(numbers))
        _put(data, p, draw(_duration_safe(p, any_number)))
        return False, f"number {p}"
    if op == "stroke":
        p = draw(st.sampled_from(numbers))
        _put(data, p, draw(st.one_of(st.floats(STROKE + 1e-3, 10), st.floats(-10, -1e-3))))
        return False, f"outside the stroke {p}"
    if op == "string_type":
        p = draw(st.sampled_from(strings))
        _put(data, p, draw(st.one_of(any_number, non_finite, st.booleans(), st.dates(),
                                     st.lists(st.text(max_size=3), max_size=2),
                                     st.dictionaries(unknown_names, st.text(max_size=3),
                                                     max_size=2))))
        return True, f"string replaced {p}"
    if op == "bogus_enum":
        p = draw(st.sampled_from(strings))
        if p[-1] in ENUM_KEYS:
            _put(data, p, draw(unknown_names))
            return True, f"bogus {p}"
        if p == ("name",):
            _put(data, p, "")
            return True, "empty name"
        _put(data, p, draw(st.text(max_size=10)))     # description, window name: maybe
        return False, f"text {p}"
    p = draw(st.sampled_from(signed))                  # sign
    if _sign_rule(p) == "positive":
        value = draw(st.one_of(st.floats(max_value=0.0, allow_nan=False, allow_infinity=False),
                               st.integers(-10 ** 6, 0)))
    else:
        value = draw(st.one_of(st.floats(max_value=-1e-12, allow_nan=False,
                                         allow_infinity=False), st.integers(-10 ** 6, -1)))
    _put(data, p, value)
    return True, f"sign {p}"


@st.composite
def scenario_files(draw):
    data = copy.deepcopy(SCENARIOS[draw(st.sampled_from(sorted(SCENARIOS)))])
    for _ in range(draw(st.integers(0, 2))):
        _neutral_mutation(draw, data)
    must_fail, what = _final_mutation(draw, data)
    return data, must_fail, what


def check_accepted_scenario(sc, data: dict, params: Params) -> None:
    """What an accepted scenario must satisfy (the documented constraints)."""
    ts = params.simulation.sample_time
    assert sc.duration == data["duration"] and 10 * ts <= sc.duration
    assert isinstance(sc.name, str) and sc.name
    pos, _ = sc.references(sc.sample_times(ts), params.platform.spacing)
    assert np.all(np.isfinite(pos))
    assert pos.min() >= 0.0 and pos.max() <= params.cylinder.stroke
    assert sc.windows and len({w.name for w in sc.windows}) == len(sc.windows)
    for w in sc.windows:
        assert 0.0 <= min(w.start) and max(w.start) < w.stop <= sc.duration + 1e-9
        assert min(w.band) > 0.0
    for d in sc.disturbances:
        assert d["channel"] in DISTURBANCE_CHANNELS and d["cylinder"] in (*CYLINDERS, "both")
        if "stop" in d and "start" in d:
            assert d["stop"] > d["start"] >= 0.0


@settings(PROPERTY, max_examples=BUDGET["scenario"])
@given(case=scenario_files())
def test_property_scenario_files(fuzz_dir, case):
    data, must_fail, what = case
    path = fuzz_dir / "scenario.toml"
    result, msg = _load(load_scenario, path, dumps(data))
    _count("scenario", msg is not None)
    if must_fail:
        assert msg is not None, f"invalid scenario ({what}) accepted silently: {data!r}"
    if result is not None:
        check_accepted_scenario(result, data, Params())


profile_values = st.floats(-1.0, 2.0)


@st.composite
def front_profiles(draw):
    kind = draw(st.sampled_from(["constant", "step", "sine"]))
    if kind == "constant":
        return {"kind": kind, "value": draw(profile_values)}
    if kind == "step":
        return {"kind": kind, "initial": draw(profile_values), "final": draw(profile_values),
                "time": draw(st.floats(-0.5, 1.5))}
    return {"kind": kind, "offset": draw(profile_values), "amplitude": draw(st.floats(-1, 1)),
            "frequency": draw(st.floats(2.0, 10.0)), "phase": draw(st.floats(0, 2 * math.pi))}


def stroke_oracle(p: dict, duration: float) -> bool | None:
    """Does the front reference stay in [0, stroke]? None where sampling decides."""
    def inside(x):
        return 0.0 <= x <= STROKE
    if p["kind"] == "constant":
        return inside(p["value"])
    if p["kind"] == "step":
        n = int(math.floor(duration / TS + 1e-9))
        t_last = (n - 1) * TS
        used = ([p["initial"]] if p["time"] > 0.0 else []) + \
            ([p["final"]] if p["time"] <= t_last else [])
        return all(inside(x) for x in used)
    a, o = abs(p["amplitude"]), p["offset"]
    # Over >= 2 periods some sample lies within w Ts / 2 of each peak.
    reach = a * math.cos(math.pi * p["frequency"] * TS)
    if o + reach > STROKE + 1e-12 or o - reach < -1e-12:
        return False
    if o + a <= STROKE - 1e-12 and o - a >= 1e-12:
        return True
    return None


@settings(PROPERTY, max_examples=BUDGET["stroke"])
@given(front=front_profiles())
def test_property_references_inside_the_stroke(fuzz_dir, front):
    duration = 1.0
    data = {"name": "stroke", "duration": duration,
            "reference": {"front": front, "rear": {"kind": "constant", "value": 0.4}},
            "window": [{"name": "all", "start": 0.0, "band": 0.001}]}
    path = fuzz_dir / "stroke.toml"
    result, msg = _load(load_scenario, path, dumps(data))
    _count("stroke", msg is not None)
    expected = stroke_oracle(front, duration)
    if expected is True:
        assert msg is None, msg
    elif expected is False:
        assert msg is not None and "front reference leaves the stroke" in msg, front
    if result is not None:
        check_accepted_scenario(result, data, Params())


# --- raw bytes ------------------------------------------------------------------------------

VALID_TEXTS = {"params": dumps(NOMINAL).encode(),
               "gains": _builtin_text("gains", "paper").encode(),
               **{f"scenario {n}": _builtin_text("scenarios", n).encode()
                  for n in builtin_names()}}


@st.composite
def damaged_files(draw):
    name = draw(st.sampled_from(sorted(VALID_TEXTS)))
    text = VALID_TEXTS[name]
    op = draw(st.sampled_from(["random", "truncate", "flip", "insert", "splice"]))
    if op == "random":
        raw = draw(st.binary(max_size=300))
    elif op == "truncate":
        raw = text[:draw(st.integers(0, len(text) - 1))]
    elif op in ("flip", "insert"):
        i = draw(st.integers(0, len(text) - 1))
        b = bytes([draw(st.integers(0, 255))])
        raw = text[:i] + b + text[i + (op == "flip"):]
    else:                                                  # a chunk of another valid file
        other = VALID_TEXTS[draw(st.sampled_from(sorted(VALID_TEXTS)))]
        i, j = sorted(draw(st.lists(st.integers(0, len(other)), min_size=2, max_size=2)))
        k = draw(st.integers(0, len(text)))
        raw = text[:k] + other[i:j] + text[k:]
    return name.split()[0], raw


@settings(PROPERTY, max_examples=BUDGET["bytes"])
@given(case=damaged_files())
def test_property_damaged_files(fuzz_dir, case):
    kind, raw = case
    load = {"params": load_params, "gains": load_gains, "scenario": load_scenario}[kind]
    path = fuzz_dir / f"damaged-{kind}.toml"
    result, msg = _load(load, path, raw)
    _count("bytes", msg is not None)
    if result is None:
        return
    data = tomllib.loads(raw.decode("utf-8"))      # accepted: it must be valid TOML ...
    if kind == "params":                            # ... and valid by the oracles
        assert params_oracle(data), data
    elif kind == "gains":
        assert gains_oracle(data), data
    else:
        check_accepted_scenario(result, data, Params())


def test_malformed_input_count():
    """The property tests above generated and rejected at least 10,000 malformed inputs."""
    if set(TALLY) != set(BUDGET):
        pytest.skip("run the whole module to count the generated inputs")
    generated = sum(t[0] for t in TALLY.values())
    rejected = sum(t[1] for t in TALLY.values())
    print(f"\nproperty tests: {generated} inputs generated, {rejected} malformed ones rejected: "
          + ", ".join(f"{k} {v[1]}/{v[0]}" for k, v in TALLY.items()))
    assert rejected >= 10_000
