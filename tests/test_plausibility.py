"""Plausibility: values 300 times or more off their default's size (README) warn with the key
and the likely unit, and the run goes on; a plant whose cylinders cannot hold the load is an
error."""

from __future__ import annotations

import copy
import tomllib
import warnings
from importlib import resources

import pytest

from dtaas.cli import main
from dtaas.errors import InputError
from dtaas.params import Params, PlausibilityWarning, group_classes, load_params
from dtaas.scenario import _parse, builtin_names, load_scenario


def _file(tmp_path, text: str, name: str = "plant.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _warnings(load, *args, may_fail: bool = False) -> list[str]:
    """The plausibility warnings of ``load(*args)`` (which may raise InputError if asked)."""
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        try:
            load(*args)
        except InputError:
            if not may_fail:
                raise
    assert all(issubclass(w.category, PlausibilityWarning) for w in seen)
    return [str(w.message) for w in seen]


def test_a_bore_in_mm_warns_naming_the_key_and_the_unit(tmp_path):
    path = _file(tmp_path, "[cylinder]\nbore = 80\nrod = 45\n")
    with pytest.warns(PlausibilityWarning) as seen:
        params = load_params(path)
    assert params.cylinder.bore == 80.0                      # the run goes on with the value
    messages = [str(w.message) for w in seen]
    assert len(messages) == 2
    assert messages[0].startswith(f"parameter file {path}: cylinder.bore = 80 m")
    assert "1000 times its default 0.08 m" in messages[0]
    assert "looks like mm given for m" in messages[0] and "cylinder.rod" in messages[1]
    assert all("\n" not in m for m in messages)


@pytest.mark.parametrize("text, key, hint", [
    ("[platform]\nspacing = 1600\n", "platform.spacing", "mm given for m"),
    ("[supply]\nsupply_pressure = 16\ntank_pressure = 0.3\nrelief_pressure = 17.5\n",
     "supply.supply_pressure", "MPa given for Pa"),
    ("[supply]\nsupply_pressure = 160\ntank_pressure = 3\nrelief_pressure = 175\n",
     "supply.supply_pressure", "bar given for Pa"),
    ("[fluid]\nbulk_modulus = 1.0\n", "fluid.bulk_modulus", "GPa given for Pa"),
    ("[fluid]\ndensity = 0.87\n", "fluid.density", "g/cm^3 given for kg/m^3"),
    ("[cylinder]\ndead_volume_cap = 0.25\n", "cylinder.dead_volume_cap", "L given for m^3"),
    ("[friction]\nviscous = 5\n", "friction.viscous", "kN s/m given for N s/m"),
    ("[sensors]\nposition_resolution = 5\n", "sensors.position_resolution", "um given for m"),
    ("[platform]\npitch_inertia = 1\n", "platform.pitch_inertia", "check its unit"),
])
def test_the_likely_unit_comes_from_the_parameter_unit(tmp_path, text, key, hint):
    messages = _warnings(load_params, _file(tmp_path, text), may_fail=True)
    assert any(key in m and hint in m for m in messages), messages


def test_a_value_whose_ratio_to_its_default_underflows_warns_without_failing(tmp_path):
    # 5e-324 / 870 is 0.0 in floating point (found by the property test of test_validation)
    with pytest.warns(PlausibilityWarning) as seen:
        params = load_params(_file(tmp_path, "[fluid]\ndensity = 5e-324\n"))
    assert params.fluid.density == 5e-324
    assert "fluid.density" in str(seen[0].message) and "check its unit" in str(seen[0].message)


def test_a_tiny_ratio_times_a_mistaken_units_size_does_not_underflow(tmp_path):
    # 5e-324 m over 1e-5 m is a positive ratio, but times the size of um (1e-6) it is 0.0
    # (found by the property test of test_validation)
    with pytest.warns(PlausibilityWarning) as seen:
        load_params(_file(tmp_path, "[sensors]\nposition_resolution = 5e-324\n"))
    assert "sensors.position_resolution" in str(seen[0].message)
    assert "check its unit" in str(seen[0].message)


def test_the_nominal_defaults_and_values_within_the_factor_give_no_warning(tmp_path):
    """Every key written at its default; then a paper-like, stiffer plant (values up to 297
    times off their default)."""
    lines = []
    for table, cls in group_classes().items():
        lines.append(f"[{table}]")
        for name, value in vars(cls()).items():
            lines.append(f"{name} = " + ("true" if value is True else "false"
                                         if value is False else f'"{value}"'
                                         if isinstance(value, str) else repr(value)))
    path = _file(tmp_path, "\n".join(lines) + "\n")
    assert load_params(path) == Params() and _warnings(load_params, path) == []
    near = _file(tmp_path, "[fluid]\nbulk_modulus = 1.7e9\n[cylinder]\n"
                           "internal_leakage = 5.94e-11\n"     # 297 x 2e-13
                           "[end_stop]\nstiffness = 1e10\n", "near.toml")
    assert _warnings(load_params, near) == []


# keys with their defaults (docs/parameters.md) whose values on both sides of the edge are
# valid plants
EDGE_KEYS = [("friction", "viscous", 5000.0), ("fluid", "bulk_modulus", 1.0e9),
             ("cylinder", "internal_leakage", 2.0e-13)]


@pytest.mark.parametrize("table, key, default", EDGE_KEYS)
@pytest.mark.parametrize("factor, shown", [(299.0, None), (301.0, "301 times"),
                                           (1 / 299, None), (1 / 301, "1/301 of")])
def test_the_warning_starts_at_300_times_off_the_default_on_both_sides(tmp_path, table, key,
                                                                        default, factor,
                                                                        shown):
    """README: a value 300 times or more off its default warns; 299 times (or 1/299) is
    silent, 301 times (or 1/301) warns, naming the key and the ratio."""
    path = _file(tmp_path, f"[{table}]\n{key} = {default * factor!r}\n")
    messages = _warnings(load_params, path)
    if shown is None:
        assert messages == []
    else:
        assert len(messages) == 1 and f"{table}.{key} = " in messages[0], messages
        assert f"is {shown} its default" in messages[0], messages


def test_a_value_exactly_300_times_its_default_warns(tmp_path):
    """"300 times or more": the edge itself warns (1.5e6 / 5000 is 300 exactly)."""
    messages = _warnings(load_params, _file(tmp_path, "[friction]\nviscous = 1.5e6\n"))
    assert len(messages) == 1 and "friction.viscous = 1.5e+06 N s/m is 300 times" in messages[0]


def test_library_replace_does_not_warn():
    assert _warnings(lambda: Params().replace(cylinder={"bore": 80.0, "rod": 45.0})) == []


def test_a_warning_comes_with_the_error_it_causes(tmp_path):
    """A supply pressure in MPa cannot hold the load: the hint comes before the error."""
    path = _file(tmp_path, "[supply]\nsupply_pressure = 16\ntank_pressure = 0.3\n"
                           "relief_pressure = 17.5\n")
    with pytest.warns(PlausibilityWarning) as seen:
        with pytest.raises(InputError, match="cannot hold the static load"):
            load_params(path)
    messages = [str(w.message) for w in seen]
    assert len(messages) == 3 and all("MPa given for Pa" in m for m in messages)
    assert "supply.supply_pressure = 16 Pa" in messages[0]


def test_a_platform_the_supply_cannot_lift_is_one_error_line_and_exit_code_2(tmp_path, capsys):
    path = _file(tmp_path, "[platform]\nmass = 20000\n")
    with pytest.raises(InputError, match="cannot hold the static load"):
        load_params(path)
    # the same plant through Params.replace: no plant that cannot hold its load is built
    with pytest.raises(InputError, match="Params.replace: the cylinders cannot hold"):
        Params().replace(supply={"supply_pressure": 2.0e6})
    assert main(["run", "step", "--params", str(path), "--out", str(tmp_path / "out")]) == 2
    err = [line for line in capsys.readouterr().err.splitlines()
           if not line.startswith("compiling the simulator")]
    assert len(err) == 1 and err[0].startswith(f"dtaas: error: parameter file {path}: ")
    assert "platform.mass = 20000 kg" in err[0] and "supply.supply_pressure" in err[0]
    assert not (tmp_path / "out").exists()


def test_the_command_line_prints_each_warning_as_one_line_and_runs_on(tmp_path, capsys):
    path = _file(tmp_path, "[friction]\nviscous = 5\n")
    assert main(["run", "step", "--controller", "pid", "--params", str(path), "--out",
                 str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err.splitlines()
    shown = [line for line in err if "warning" in line]
    assert shown == [f"dtaas: warning: parameter file {path}: friction.viscous = 5 N s/m is "
                     f"1/1000 of its default 5000 N s/m; looks like kN s/m given for N s/m"]
    assert (tmp_path / "out" / "metrics.json").exists()


# --- scenarios ------------------------------------------------------------------------------

def _step(**changes):
    text = resources.files("dtaas").joinpath("data", "scenarios", "step.toml").read_text("utf-8")
    data = tomllib.loads(text)
    for path, value in changes.items():
        node = data
        *keys, last = path.split("/")
        for k in keys:
            node = node[int(k)] if k.isdigit() else node[k]
        node[last] = value
    return data


def test_the_built_in_scenarios_give_no_warning():
    for group in ("scenarios", "faults"):
        for name in builtin_names(group):
            assert _warnings(load_scenario, name) == [], name


@pytest.mark.parametrize("changes, fragments", [
    ({"window/0/band": 0.5}, ["window[0].band = 0.5 m", "settles at once",
                              "mm given for m"]),
    ({"reference/front/time": 1000.0}, ["reference.front.time = 1000 s never comes",
                                        "ms given for s"]),
    ({"reference/rear": {"kind": "sine", "offset": 0.3, "amplitude": 0.01,
                         "frequency": 800.0}}, ["reference.rear.frequency = 800 Hz",
                                                "Nyquist frequency 500 Hz"]),
    ({"disturbance": [{"channel": "sensor_offset", "cylinder": "front", "shape": "step",
                       "amplitude": 2.0, "start": 5.0}]},
     ["disturbance[0] offsets the sensor by 2 m", "mm given for m"]),
])
def test_implausible_scenario_values_warn_and_load(changes, fragments):
    data = _step(**changes)
    with pytest.warns(PlausibilityWarning) as seen:
        sc = _parse(copy.deepcopy(data), "scenario file s.toml", Params())
    assert sc.name == "step"
    messages = [str(w.message) for w in seen]
    assert len(messages) == 1 and messages[0].startswith("scenario file s.toml: ")
    for f in fragments:
        assert f in messages[0], messages[0]


def test_a_pitch_in_degrees_warns_before_the_stroke_error():
    data = _step(reference={"frame": "platform", "lift": {"kind": "constant", "value": 0.3},
                            "pitch": {"kind": "step", "initial": 0.0, "final": 2.0,
                                      "time": 1.0}})
    with pytest.warns(PlausibilityWarning, match=r"reference.pitch.final = 2 rad.*degrees"):
        with pytest.raises(InputError, match="leaves the stroke"):
            _parse(data, "scenario file p.toml", Params())
