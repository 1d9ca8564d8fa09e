"""Controller plugins (dtaas.control.plugins): both forms in every command, behind the guard.

The example plugins of examples/plugins are run end to end: the compiled PID with pressure
feedback (with the feedback off it must be the built-in PID bit for bit) and the Python PID
(the built-in PID bit for bit through the sample-by-sample interface).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from dtaas.cli import main
from dtaas.control import plugins
from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.control.gains import load_gains
from dtaas.control.layout import FAULT_NONE, FAULT_NONFINITE
from dtaas.scenario import load_scenario
from dtaas.simulate import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "plugins"
COMPILED = f"{EXAMPLES / 'pressure_pid.py'}:LAW"
PYTHON = f"{EXAMPLES / 'python_pid.py'}:PythonPid"


@pytest.fixture(autouse=True)
def fresh_registry(monkeypatch):
    """Each test resolves its plugins afresh (the registry is per process)."""
    monkeypatch.setattr(plugins, "_REGISTERED", {})


def _plugin_file(tmp_path: Path, body: str, name: str = "law.py") -> str:
    path = tmp_path / name
    path.write_text("from numba import njit\nfrom dtaas.control.plugins import CompiledLaw, "
                    "PluginGain\n" + body, encoding="utf-8")
    return str(path)


def _the_error(err: str, words: str) -> None:
    """stderr holds progress lines ("running ...", counts) and then one error line."""
    *progress, last = err.strip().splitlines()
    assert last.startswith("dtaas: error:") and words in last, err
    assert not any(line.startswith(("Traceback", "dtaas: error")) for line in progress), err


def _feedback_off(tmp_path: Path):
    (tmp_path / "off.toml").write_text("[pressure-pid]\nk_dpf = 0.0\n", encoding="utf-8")
    return load_gains(tmp_path / "off.toml")


# --- the two forms give the built-in law's run -------------------------------------------

@pytest.mark.parametrize("scenario", ["target", "step-disturbance"])
def test_compiled_plugin_with_its_extra_off_is_the_builtin_pid_bit_for_bit(scenario, tmp_path):
    plugins.resolve(COMPILED)
    sc = load_scenario(scenario)
    ref, run = simulate(sc, "pid"), simulate(sc, "pressure-pid", gains=_feedback_off(tmp_path))
    assert run.controller == "pressure-pid"
    for name in ("u", "x", "p1", "x_meas", "fault"):
        assert np.array_equal(getattr(run, name), getattr(ref, name)), name


@pytest.mark.parametrize("scenario", ["target", "sine"])
def test_compiled_plugin_with_its_feedback_is_the_builtin_pid_with_active_damping(scenario,
                                                                                 tmp_path):
    """The example's dynamic pressure feedback, written apart, is the kernel's active damping
    (dtaas.control.kernel) bit for bit where the valve does not saturate (the plugin's
    anti-windup sees the damped command, the built-in PID's its own)."""
    plugins.resolve(COMPILED)
    (tmp_path / "g.toml").write_text("[pressure-pid]\nk_dpf = 0.15\ntau_p = 0.05\n"
                                     "[pid]\ndamping_gain = 0.15\ndamping_filter = 0.05\n",
                                     encoding="utf-8")
    gains = load_gains(tmp_path / "g.toml")
    sc = load_scenario(scenario)
    ref, run = simulate(sc, "pid", gains=gains), simulate(sc, "pressure-pid", gains=gains)
    assert np.max(np.abs(ref.u)) < 9.0
    assert np.max(np.abs(ref.u - simulate(sc, "pid").u)) > 1e-3        # the damping acts
    for name in ("u", "x", "p1", "fault"):
        assert np.array_equal(getattr(run, name), getattr(ref, name)), name


def test_pressure_feedback_changes_the_run():
    sc = load_scenario("step-disturbance")
    on, off = simulate(sc, COMPILED), simulate(sc, "pid")
    assert np.max(np.abs(on.u - off.u)) > 0.05


def test_python_plugin_is_the_builtin_pid_bit_for_bit():
    sc = load_scenario("target")
    ref, run = simulate(sc, "pid"), simulate(sc, PYTHON)
    assert run.controller == "python-pid"
    for name in ("u", "x", "p1", "x_meas", "fault"):
        assert np.array_equal(getattr(run, name), getattr(ref, name)), name


def test_a_plugin_runs_in_batch_workers_as_in_this_process(tmp_path):
    from dtaas.batch import Job, run_batch
    from dtaas.params import Params
    plugins.resolve(COMPILED)
    jobs = [Job("step", c, Params(), "paper", seed) for seed in (1, 2)
            for c in ("pressure-pid", "pid")]
    here, there = run_batch(jobs, workers=1), run_batch(jobs, workers=2)
    assert [r["error"] for r in there] == [None] * 4
    assert [r["metrics"] for r in here] == [r["metrics"] for r in there]


# --- the guard wraps every plugin ---------------------------------------------------------

@pytest.mark.parametrize("ref", [COMPILED, PYTHON])
def test_the_guard_keeps_bad_samples_from_a_plugin(ref):
    c = Controller(ref)
    assert c.update(Measurement(0.3, 8e6, 8e6), Reference(0.31)) != 0.0
    assert c.update(Measurement(math.nan, 8e6, 8e6), Reference(0.31)) == 0.0
    assert c.diagnostics.fault and c.diagnostics.fault_code == FAULT_NONFINITE
    assert c.update(Measurement(0.3, 8e6, 8e6), Reference(0.31)) != 0.0
    assert c.diagnostics.fault_code == FAULT_NONE


@pytest.mark.parametrize("ref", [COMPILED, PYTHON])
def test_a_dropout_is_a_fault_for_a_plugin_too(ref):
    run = simulate(load_scenario("fault-sensor-dropout"), ref)
    front = run.fault[:, 0] != 0
    assert front.any() and np.all(run.u[1:, 0][front[:-1]] == 0.0)   # held one sample later
    assert not np.any(run.fault[:, 1])


def test_a_compiled_law_returning_nan_is_a_fault_and_0_v(tmp_path):
    ref = _plugin_file(tmp_path, "def update(st, g, d, x, p1, p2, xr, vr, dt):\n"
                       "    return (xr - x) / 0.0 * 0.0\n"
                       "LAW = CompiledLaw('nan-law', update, 0)\n") + ":LAW"
    run = simulate(load_scenario("step"), ref)
    assert np.all(run.u == 0.0) and np.all(run.fault[0] == FAULT_NONFINITE)
    assert np.all(run.fault != FAULT_NONE)     # later the tracking supervision trips as well


def test_a_python_law_returning_nan_is_a_fault_and_0_v(tmp_path):
    ref = _plugin_file(tmp_path, "class Nan:\n    name = 'nan-py'\n"
                       "    def __init__(self, gains, params): pass\n"
                       "    def reset(self): pass\n"
                       "    def update(self, m, r): return float('nan')\n") + ":Nan"
    c = Controller(ref)
    assert c.update(Measurement(0.3, 8e6, 8e6), Reference(0.31)) == 0.0
    assert c.diagnostics.fault_code == FAULT_NONFINITE


def test_saturation_applies_to_plugins(tmp_path):
    ref = _plugin_file(tmp_path, "def update(st, g, d, x, p1, p2, xr, vr, dt):\n"
                       "    return 1.0e6\n"
                       "LAW = CompiledLaw('loud', update, 0)\n") + ":LAW"
    c = Controller(ref)
    assert c.update(Measurement(0.3, 8e6, 8e6), Reference(0.31)) == 10.0


# --- what goes wrong ends in one line -----------------------------------------------------

RAISES = ("class Raises:\n    name = 'raises'\n"
          "    def __init__(self, gains, params): pass\n"
          "    def reset(self): pass\n"
          "    def update(self, m, r): raise ZeroDivisionError('my bug')\n")
RETURNS_NONE = RAISES.replace("raise ZeroDivisionError('my bug')", "return None").replace(
    "'raises'", "'nothing'")
UNTYPABLE = ("def update(st, g, d, x, p1, p2, xr, vr, dt):\n    return 'volts'\n"
             "LAW = CompiledLaw('untypable', update, 0)\n")


@pytest.mark.parametrize("body, attr, words", [
    (RAISES, "Raises", "raised in update(): ZeroDivisionError: my bug"),
    (RETURNS_NONE, "Raises", "update() returned NoneType; expected a number [V]"),
    (UNTYPABLE, "LAW", "numba cannot compile its update"),
    ("raise ImportError('no such thing')\n", "LAW", "importing"),
    ("LAW = 3\n", "LAW", "expected a dtaas.control.plugins.CompiledLaw or a class"),
    ("LAW = CompiledLaw('pid', lambda *a: 0.0, 0)\n", "LAW", "is a built-in controller's"),
    ("LAW = CompiledLaw('Bad Name', lambda *a: 0.0, 0)\n", "LAW", "name 'Bad Name' is not"),
    ("LAW = CompiledLaw('g', lambda *a: 0.0, 0, (PluginGain('k', 'V', 5.0, 0.0, 1.0),))\n",
     "LAW", "must lie in [low, high]"),
    ("", "Missing", "has no attribute 'Missing'"),
])
def test_a_broken_plugin_ends_in_one_line_and_exit_code_2(body, attr, words, tmp_path, capsys):
    ref = _plugin_file(tmp_path, body) + f":{attr}"
    out = tmp_path / "o"
    assert main(["compare", "step", "--controllers", f"pid,{ref}", "--out", str(out)]) == 2
    _the_error(capsys.readouterr().err, words)
    assert not out.exists() or not any(out.iterdir())      # nothing written


@pytest.mark.parametrize("ref, words", [
    ("nosuch", "unknown controller 'nosuch'"),
    ("no_such_module_xyz:LAW", "importing no_such_module_xyz failed"),
    ("examples/plugins/none.py:LAW", "no file examples/plugins/none.py"),
])
def test_a_missing_plugin_ends_in_one_line(ref, words, tmp_path, capsys):
    assert main(["run", "step", "--controller", ref, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    _the_error(err, words)
    _the_error(err, f"--controller {ref!r}: ")          # the option the user gave


def test_a_plugin_that_raises_stops_a_robustness_study_in_one_line(tmp_path, capsys):
    ref = _plugin_file(tmp_path, RAISES) + ":Raises"
    assert main(["robustness", "step", "--runs", "2", "--workers", "2", "--controllers",
                 f"pid,{ref}", "--out", str(tmp_path / "rob")]) == 2
    _the_error(capsys.readouterr().err, "raised in update(): ZeroDivisionError: my bug")


# --- gain files ---------------------------------------------------------------------------

def test_a_gain_file_sets_a_plugins_gains_in_its_units(tmp_path):
    spec = plugins.resolve(COMPILED)
    (tmp_path / "g.toml").write_text("[pressure-pid]\nkp = 2.0\nk_dpf = 1.5\n", encoding="utf-8")
    g = load_gains(tmp_path / "g.toml").law_gains(spec)
    names = [x.name for x in spec.gains]
    assert g[names.index("kp")] == 2.0e3                 # V/mm -> V/m
    assert g[names.index("k_dpf")] == 1.5e-6             # V/MPa -> V/Pa
    assert g[names.index("ki")] == 0.15e3                # the declared default


@pytest.mark.parametrize("text, words", [
    ("[pressure-pid]\nkq = 1.0\n", "unknown key pressure-pid.kq; allowed: kp, ki"),
    ("[pressure-pid]\nkp = 50.0\n", "pressure-pid.kp = 50.0 is not allowed; expected a finite "
     "number in [0.02, 20] [V/mm]"),
    ("[other-law]\nkp = 1.0\n", "unknown table [other-law]"),
])
def test_bad_plugin_gain_tables_end_in_one_line(text, words, tmp_path, capsys):
    (tmp_path / "g.toml").write_text(text, encoding="utf-8")
    assert main(["compare", "step", "--controllers", f"pid,{COMPILED}", "--gains",
                 str(tmp_path / "g.toml"), "--out", str(tmp_path / "o")]) == 2
    _the_error(capsys.readouterr().err, words)


# --- found by name: entry points and `dtaas controllers` ----------------------------------

@pytest.fixture()
def installed(tmp_path, monkeypatch):
    """The example plugins as an installed distribution would offer them: a dist-info with
    entry points of the group dtaas.controllers on sys.path."""
    dist = tmp_path / "site" / "dtaas_examples-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: dtaas-examples\nVersion: 1.0\n",
                                   encoding="utf-8")
    (dist / "entry_points.txt").write_text(
        "[dtaas.controllers]\npressure-pid = pressure_pid:LAW\n"
        "python-pid = python_pid:PythonPid\nmisnamed = python_pid:PythonPid\n",
        encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    monkeypatch.syspath_prepend(str(EXAMPLES))


def test_entry_point_plugins_are_found_by_name_and_listed(installed, capsys):
    assert plugins.resolve("pressure-pid").form == "compiled"
    assert plugins.resolve("python-pid").origin == "entry point of dtaas-examples"
    assert main(["controllers"]) == 1                  # one entry point is broken
    out = capsys.readouterr().out
    assert "pressure-pid     compiled" in out and "python-pid       python" in out
    assert "k_dpf = 0.1 V/MPa" in out and "tuned in [0, 5]" in out
    assert "misnamed         BROKEN" in out and "the entry point must carry" in out


def test_compare_takes_an_installed_plugin_by_name(installed, tmp_path):
    out = tmp_path / "cmp"
    assert main(["compare", "target", "--controllers", "pid,asmc,adrc,pressure-pid", "--out",
                 str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["pid", "asmc", "adrc", "pressure-pid"]
    assert (out / "log-pressure-pid.csv").is_file()


def _fault_rows(table: str) -> dict[str, list[list[str]]]:
    """The rows of a `dtaas faults` table by controller, without the controller column."""
    rows: dict[str, list[list[str]]] = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.split("  ") if c.strip()]
        if len(cells) > 2 and cells[0].startswith("fault-"):
            rows.setdefault(cells[1], []).append([cells[0]] + cells[2:])
    return rows


def test_faults_and_report_take_plugins(tmp_path, capsys):
    """The Python PID is the built-in PID bit for bit, so in `faults` it has the built-in's
    outcome on each of the 8 fault scenarios, exit code 1 as for the paper PID (out of spec
    on six faults, docs/reliability.md sec. 4), and in `report` its metrics are the
    built-in's on every scenario, exit code 0 (no fault raised)."""
    assert main(["faults", "--controllers", f"pid,{PYTHON}"]) == 1
    rows = _fault_rows(capsys.readouterr().out)
    assert set(rows) == {"pid", "python-pid"}
    assert len(rows["python-pid"]) == 8 and rows["python-pid"] == rows["pid"]
    out = tmp_path / "report"
    assert main(["report", "--controllers", f"pid,smc,asmc,{PYTHON}", "--out", str(out)]) == 0
    text = (out / "report.md").read_text()
    for name in ("step", "step-large", "sine", "step-disturbance", "target",
                 "target-disturbance"):
        assert f"## {name} " in text
        ctrl = json.loads((out / name / "metrics.json").read_text())["controllers"]
        assert list(ctrl) == ["pid", "smc", "asmc", "python-pid"]
        assert ctrl["python-pid"] == ctrl["pid"], name
    assert "| PID | SMC | ASMC | PYTHON-PID |" in text


def test_margins_refuses_a_python_plugin_in_one_line(tmp_path, capsys):
    assert main(["margins", "--controllers", f"pid,{PYTHON}", "--out",
                 str(tmp_path / "m")]) == 2
    _the_error(capsys.readouterr().err, "'python-pid' is a Python plugin; margins linearises")


def test_a_compiled_plugins_margins_come_from_its_linearised_law(tmp_path):
    """With its feedback off the plugin's loops are the built-in PID's; the dynamic pressure
    feedback damps the load resonance: the worst gain margin rises (active damping)."""
    from dtaas.tuning import design_margins
    spec = plugins.resolve(COMPILED)
    pid = design_margins("pid", load_gains("paper").values["pid"])[0]
    off = design_margins("pressure-pid", {**spec.defaults(), "k_dpf": 0.0})[0]
    on = design_margins("pressure-pid", spec.defaults())[0]
    assert off.gain_margin_db == pytest.approx(pid.gain_margin_db, abs=0.01)
    assert off.phase_margin_deg == pytest.approx(pid.phase_margin_deg, abs=0.01)
    assert on.stable and on.gain_margin_db > pid.gain_margin_db + 2.0
    assert main(["margins", "--controllers", COMPILED, "--out", str(tmp_path / "m")]) == 0
    doc = json.loads((tmp_path / "m" / "margins.json").read_text())
    assert len(doc["controllers"]["pressure-pid"]) == 8
    assert (tmp_path / "m" / "bode-pressure-pid.png").is_file()


# --- tuned by the same method ------------------------------------------------------------

PAPER_PID = {"kp": 0.19, "ki": 0.15, "kd": 0.003, "velocity_feedforward": 0.0}


@pytest.mark.parametrize("ref, extra", [(COMPILED, {"k_dpf": 0.0, "tau_p": 0.05}),
                                        (PYTHON, {})])
def test_a_plugin_is_judged_by_the_tunings_runs_and_margins(ref, extra):
    """The paper PID as a plugin costs what the built-in costs: the same runs, and for the
    compiled form the same margins (a Python law cannot be linearised: no margins)."""
    from dtaas.tuning import evaluate
    spec = plugins.resolve(ref)
    ours = evaluate(spec.name, {**PAPER_PID, **extra}, full=True)
    builtin = evaluate("pid", PAPER_PID, full=True, overrides={"damping_gain": 0.0})
    assert ours.simulated and ours.mae_mm == builtin.mae_mm and ours.detuned == builtin.detuned
    if spec.form == "python":
        assert math.isnan(ours.margins.phase_margin_deg)
        assert not any("margin" in v for v in ours.violations)
    else:
        assert ours.margins.gain_margin_db == pytest.approx(builtin.margins.gain_margin_db,
                                                            abs=0.01)
        assert ours.violations == pytest.approx(builtin.violations, rel=1e-6)


def test_a_plugin_is_tuned_within_its_declared_bounds_and_written_to_the_gain_file(
        tmp_path, monkeypatch):
    from dtaas import tuning as T
    from dtaas.tuning import tune_all, write_tuned_set
    monkeypatch.setattr(T.setup, "POPULATION", 6)        # one small generation: the path
    spec = plugins.resolve(COMPILED)
    values = tune_all(6, 1, None, 1, ("pressure-pid",))
    x = values["pressure-pid"]
    assert set(x) == {g.name for g in spec.gains}
    assert all(g.low <= x[g.name] <= g.high for g in spec.gains)
    assert x["derivative_filter"] == 0.01                      # declared tune=False
    path = write_tuned_set(tmp_path / "t.toml", values, budget=6, seed=1, command="test",
                           tuned=("pressure-pid",), allow_violations=True)   # 6: too few
    text = path.read_text(encoding="utf-8")
    assert "k_dpf = " in text and "# V/MPa (tuned)" in text
    assert "derivative_filter = 0.01    # s (fixed)" in text
    assert "kp = 0.19                   # V/mm (fixed)" in text     # the built-in PID: not tuned
    assert "pressure-pid: PM " in text                  # a compiled law: its margins
    assert load_gains(path).values["pressure-pid"] == x
