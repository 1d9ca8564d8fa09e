"""--plant FILE.fmu: a plant FMU behind dtaas.interface.Plant, checked against simulate().

The FMU is built here with pythonfmu around the built-in plant: its doStep is
``dtaas.plant.integrate.advance`` over the step with the built-in integrator and tolerances,
from the built-in equilibrium at the mapped start positions. Its values cross the FMI
interface as doubles and dtaas's sensor model measures them as it measures the built-in
plant's state, so a run through it (SI units, unit scales) is the built-in run bit for bit.
"""

import dataclasses
import json
import re
import sys
import warnings
import zipfile

import numpy as np
import pytest

pytest.importorskip("fmpy")
builder = pytest.importorskip("pythonfmu.builder")

from dtaas import Params, load_scenario, simulate  # noqa: E402
from dtaas.cli import main  # noqa: E402
from dtaas.control.controller import Controller, Measurement, Reference  # noqa: E402
from dtaas.experiment import user_file  # noqa: E402
from dtaas.interface import HydraulicPlant, simulate_with_plant  # noqa: E402
from dtaas.plant.fmu import FmuPlant, FmuPlantWarning  # noqa: E402

MODEL = '''
"""The built-in dtaas plant as an FMI 2.0 co-simulation FMU (a test fixture)."""
import math

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

from dtaas.params import Params
from dtaas.plant.equilibrium import equilibrium_state
from dtaas.plant.integrate import INTEGRATORS, N_STATS, N_WORK, absolute_tolerances, advance
from dtaas.plant.layout import N_CYL_STATE, N_DIST, N_STATE, P1, P2, X, pack


class DtaasPlant(Fmi2Slave):
    """units 1: positions in mm, pressures in bar; outputs NaN from t >= nan_from [s];
    doStep fails from t >= fail_from [s] (negative: never)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.units, self.nan_from, self.fail_from, self.time = 0, -1.0, -1.0, 0.0
        fixed = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        self.register_variable(Integer("units", **fixed))
        self.register_variable(Real("nan_from", **fixed))
        self.register_variable(Real("fail_from", **fixed))
        for s in ("front", "rear"):
            for name in ("x0", "u", "x", "p1", "p2"):
                setattr(self, f"{name}_{s}", 0.0)
            self.register_variable(Real(f"x0_{s}", **fixed))
            self.register_variable(Real(f"u_{s}", causality=Fmi2Causality.input))
            for name in ("x", "p1", "p2"):
                self.register_variable(Real(f"{name}_{s}", causality=Fmi2Causality.output))
        self.params = Params()
        self.k = pack(self.params)

    def exit_initialization_mode(self):
        mm = 1e-3 if self.units else 1.0
        self.state = equilibrium_state(self.params, self.x0_front * mm, self.x0_rear * mm)
        self.step = np.array([self.params.simulation.sample_time])
        self.work = np.empty((N_WORK, N_STATE))
        self.stats = np.zeros(N_STATS, dtype=np.int64)
        self.dist = np.zeros((2, N_DIST))
        self.publish()

    def publish(self):
        sx, sp = (1e3, 1e-5) if self.units else (1.0, 1.0)
        bad = math.nan if 0.0 <= self.nan_from <= self.time + 1e-9 else 0.0
        for i, s in enumerate(("front", "rear")):
            o = i * N_CYL_STATE
            setattr(self, f"x_{s}", self.state[o + X] * sx + bad)
            setattr(self, f"p1_{s}", self.state[o + P1] * sp)
            setattr(self, f"p2_{s}", self.state[o + P2] * sp)

    def do_step(self, current_time, step_size):
        sim = self.params.simulation
        ok = advance(INTEGRATORS[sim.integrator], self.state,
                     np.array([self.u_front, self.u_rear]), self.dist, self.k, step_size,
                     sim.substeps, sim.rtol, absolute_tolerances(), self.step, self.work,
                     self.stats, False)
        self.time = current_time + step_size
        self.publish()
        return bool(ok) and not 0.0 <= self.fail_from <= current_time + 1e-9
'''

SI_MAP = """
[front]
command = "u_front"
position = "x_front"
pressure_cap = "p1_front"
pressure_rod = "p2_front"
start_position = "x0_front"
[rear]
command = "u_rear"
position = "x_rear"
pressure_cap = "p1_rear"
pressure_rod = "p2_rear"
start_position = "x0_rear"
"""

# the same FMU with positions in mm and pressures in bar (an Amesim-style export)
MM_BAR_MAP = "[parameters]\nunits = 1\n" + "".join(f"""
[{s}]
command = "u_{s}"
position = {{ name = "x_{s}", scale = 1e-3 }}
pressure_cap = {{ name = "p1_{s}", scale = 1e5 }}
pressure_rod = {{ name = "p2_{s}", scale = 1e5 }}
start_position = {{ name = "x0_{s}", scale = 1e-3 }}
""" for s in ("front", "rear"))

# a short step with a sensor dropout and a stuck sensor (injected sensor faults)
SCENARIO = """
name = "fmu-step"
duration = 1.5
[reference]
front = { kind = "step", initial = 0.30, final = 0.32, time = 0.2 }
rear = { kind = "step", initial = 0.30, final = 0.33, time = 0.2 }
[[disturbance]]
channel = "sensor_dropout"
cylinder = "front"
shape = "pulse"
amplitude = 1.0
start = 0.8
stop = 0.85
[[disturbance]]
channel = "sensor_stuck"
cylinder = "rear"
shape = "pulse"
amplitude = 1.0
start = 1.0
stop = 1.05
[[window]]
name = "paper"
start = 0.2
band = 0.001
"""

ARRAYS = ("t", "x", "p1", "p2", "u", "x_meas", "p1_meas", "p2_meas", "x_ref", "v_ref",
          "surface", "disturbance_estimate", "nodes", "fault", "disturbance")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The FMU (beside it its SI map), the mm/bar map and the scenario file."""
    folder = tmp_path_factory.mktemp("fmu")
    script = folder / "dtaasplant.py"
    script.write_text(MODEL)
    fmu = builder.FmuBuilder.build_FMU(script, dest=folder)
    fmu.with_suffix(".toml").write_text(SI_MAP)
    (folder / "mm-bar.toml").write_text(MM_BAR_MAP)
    (folder / "scenario.toml").write_text(SCENARIO)
    return {"fmu": fmu, "mm_bar": folder / "mm-bar.toml", "scenario": folder / "scenario.toml",
            "folder": folder}


def _runs(files, controller, plant_map=None):
    p = Params()
    sc = load_scenario(files["scenario"], p)
    ref = simulate(sc, controller, params=p)
    with FmuPlant(files["fmu"], plant_map, p, n_samples=len(ref.t)) as plant:
        return ref, simulate_with_plant(plant, sc, controller, params=p)


@pytest.mark.parametrize("controller", ["pid", "asmc"])
def test_a_run_through_the_fmu_is_the_builtin_run_bit_for_bit(files, controller):
    ref, res = _runs(files, controller)
    assert np.isnan(ref.x_meas[:, 0]).any()          # the dropout reached the controller
    assert (ref.fault[:, 0] != 0).any()
    for name in ARRAYS:
        assert np.array_equal(getattr(res, name), getattr(ref, name), equal_nan=True), name
    assert np.isnan(res.v).all() and np.isnan(res.spool).all()   # the FMU does not give them
    assert np.isfinite(res.u).all()


def test_the_builtin_plant_through_the_interface_gives_simulates_result(files):
    p = Params()
    sc = load_scenario(files["scenario"], p)
    ref = simulate(sc, "smc", params=p)
    res = simulate_with_plant(HydraulicPlant(p, n_samples=len(ref.t)), sc, "smc", params=p)
    for f in dataclasses.fields(ref):
        if isinstance(getattr(ref, f.name), np.ndarray):
            assert np.array_equal(getattr(res, f.name), getattr(ref, f.name),
                                  equal_nan=True), f.name


def test_an_fmu_in_mm_and_bar_mapped_with_scales_gives_the_same_run(files):
    """The FMU integrates in SI inside, so the m -> mm -> m and Pa -> bar -> Pa round trips
    of its outputs (and of the start positions) are off by an ulp or two, no more; the
    quantised sensors read the same values, so the commands are the same, bit for bit."""
    ref, res = _runs(files, "smc", files["mm_bar"])
    for name in ("x", "p1", "p2"):
        np.testing.assert_allclose(getattr(res, name), getattr(ref, name), rtol=1e-15, atol=0)
    assert not np.array_equal(res.p1, ref.p1)        # the scales did act
    for name in ("u", "x_meas", "p1_meas", "p2_meas", "fault"):
        assert np.array_equal(getattr(res, name), getattr(ref, name), equal_nan=True), name


def test_dtaas_run_and_compare_with_plant_fmu(files, tmp_path, capsys):
    sc = str(files["scenario"])
    assert main(["run", sc, "--controller", "pid", "--out", str(tmp_path / "builtin")]) == 3
    out = tmp_path / "fmu"
    assert main(["run", sc, "--controller", "pid", "--plant", str(files["fmu"]),
                 "--plant-map", str(files["mm_bar"]), "--out", str(out)]) == 3
    assert f"plant FMU '{files['fmu']}'" in capsys.readouterr().out
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["provenance"]["plant"] == {"fmu": user_file(files["fmu"], "FMU"),
                                          "map": user_file(files["mm_bar"], "map")}
    builtin = json.loads((tmp_path / "builtin" / "metrics.json").read_text())
    assert builtin["provenance"]["plant"] is None
    for cyl in ("front", "rear"):
        assert doc["controllers"]["pid"][cyl]["mean_abs_error_mm"] == pytest.approx(
            builtin["controllers"]["pid"][cyl]["mean_abs_error_mm"], rel=1e-9)
    both = tmp_path / "both"
    assert main(["compare", sc, "--plant", str(files["fmu"]), "--out", str(both)]) == 3
    doc = json.loads((both / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["pid", "smc", "asmc"]
    assert doc["provenance"]["plant"]["map"]["path"] == str(files["fmu"].with_suffix(".toml"))


def test_a_map_without_start_positions_warns_where_the_fmu_starts(files, tmp_path):
    plant_map = tmp_path / "no-start.toml"
    plant_map.write_text("\n".join(line for line in SI_MAP.splitlines()
                                   if not line.startswith("start_position")))
    with FmuPlant(files["fmu"], plant_map, Params()) as plant:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            plant.reset(0.3, 0.31)
            plant.reset(0.3, 0.31)               # said once per plant, not per run
        assert plant.measure(np.zeros((2, 11)))[1].position == 0.0
    assert [(w.category, str(w.message).split(": ", 1)[1]) for w in caught] == [
        (FmuPlantWarning, f"[{cyl}] names no start_position: the FMU starts where it starts "
                          f"(x = 0 m), the scenario at {x0} m")
        for cyl, x0 in (("front", 0.3), ("rear", 0.31))]


def _error(capsys, argv):
    """The one-line error of ``main(argv)`` (after any progress lines), exit code 2."""
    code = main(argv)
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and lines[-1].startswith("dtaas: error: "), lines
    assert not any(line.startswith(("dtaas", "Traceback")) for line in lines[:-1]), lines
    return lines[-1]


def _with_map(files, tmp_path, text):
    path = tmp_path / "map.toml"
    path.write_text(text)
    return ["run", str(files["scenario"]), "--plant", str(files["fmu"]), "--plant-map",
            str(path), "--out", str(tmp_path / "out")]


@pytest.mark.parametrize("change, message", [
    (("position = \"x_front\"", "position = \"x_frnt\""),
     "[front] position: 'x_frnt' is not a variable of DtaasPlant.fmu (close names: 'x_front'"),
    (("command = \"u_rear\"", "command = \"x_rear\""),
     "[rear] command: 'x_rear' has causality output (variability continuous); allowed: a "
     "non-constant input"),
    (("start_position = \"x0_rear\"", "start_position = \"u_rear\""),
     "'u_rear' has causality input"),
    (("pressure_rod = \"p2_front\"", "pressure_rod = \"p2_front\"\nflow = \"p2_front\""),
     "[front] unknown key 'flow'; allowed: command (V), position (m), pressure_cap (Pa), "
     "pressure_rod (Pa), start_position (m, optional)"),
    (("pressure_rod = \"p2_front\"", ""), "[front] no key 'pressure_rod'"),
    (("[rear]", "[back]"), "unknown table [back]; allowed: [front], [rear] (required)"),
    (("position = \"x_front\"", "position = { name = \"x_front\", scale = 0 }"),
     "[front] position scale: 0; allowed: a non-zero number"),
    (("position = \"x_front\"", "position = { name = \"x_front\", unit = \"mm\" }"),
     "allowed: an FMU variable name, or { name = "),
    (("[front]", "[parameters]\nunits = 1.5\n[front]"),
     "[parameters] 'units': 1.5 does not fit its type Integer"),
    (("[front]", "[parameters]\nx_front = 0.3\n[front]"),
     "[parameters] 'x_front': 'x_front' has causality output"),
])
def test_a_bad_map_is_one_line_and_exit_code_2(files, tmp_path, capsys, change, message):
    old, new = change
    assert old in SI_MAP
    err = _error(capsys, _with_map(files, tmp_path, SI_MAP.replace(old, new, 1)))
    assert message in err and f"--plant-map {tmp_path / 'map.toml'}" in err


def _rezip(fmu, target, edit):
    """A copy of ``fmu`` with each member's bytes through ``edit`` (None: left out)."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            data = edit(item.filename, src.read(item))
            if data is not None:
                dst.writestr(item, data)
    return target


def test_a_bad_fmu_is_one_line_and_exit_code_2(files, tmp_path, capsys):
    run = ["run", str(files["scenario"]), "--out", str(tmp_path / "out"), "--plant-map",
           str(files["fmu"].with_suffix(".toml")), "--plant"]
    assert "no such file" in _error(capsys, run + [str(tmp_path / "none.fmu")])
    text = tmp_path / "text.fmu"
    text.write_text("not a zip")
    assert "text.fmu: not an FMU (a zip archive with a valid modelDescription.xml)" in _error(
        capsys, run + [str(text)])
    exchange = _rezip(files["fmu"], tmp_path / "me.fmu", lambda name, data: re.sub(
        rb"<CoSimulation [^>]*/>", b'<ModelExchange modelIdentifier="DtaasPlant"/>', data)
        if name == "modelDescription.xml" else data)
    assert ("me.fmu: FMI 2.0 model exchange only; allowed: an FMI 2.0 co-simulation FMU"
            in _error(capsys, run + [str(exchange)]))
    windows = _rezip(files["fmu"], tmp_path / "win.fmu", lambda name, data: None if
                     name.startswith("binaries/linux") else data)
    assert "win.fmu: no binary for this platform" in _error(capsys, run + [str(windows)])
    lone = tmp_path / "lone.fmu"
    lone.write_bytes(files["fmu"].read_bytes())
    assert ("no map file" in _error(capsys, run[:-3] + ["--plant", str(lone)]))
    assert "--plant-map x.toml: needs --plant FILE.fmu" in _error(
        capsys, run[:-3] + ["--plant-map", "x.toml"])


def test_without_fmpy_the_error_names_the_extra(files, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "fmpy", None)
    err = _error(capsys, ["run", str(files["scenario"]), "--plant", str(files["fmu"]),
                          "--out", str(tmp_path / "out")])
    assert "--plant needs FMPy, which is not installed: pip install 'dtaas[export]'" in err


def test_an_fmu_whose_outputs_become_nan_is_named_with_the_time(files, tmp_path, capsys):
    plant_map = SI_MAP.replace("[front]", "[parameters]\nnan_from = 0.25\n[front]")
    err = _error(capsys, _with_map(files, tmp_path, plant_map))
    assert "DtaasPlant.fmu: output 'x_front' (front position) is nan at t = 0.25 s " in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_an_fmu_whose_step_fails_is_named_with_the_time(files, tmp_path, capsys):
    plant_map = SI_MAP.replace("[front]", "[parameters]\nfail_from = 0.1\n[front]")
    err = _error(capsys, _with_map(files, tmp_path, plant_map))
    assert "DtaasPlant.fmu: doStep at t = 0.1 s failed (" in err


@pytest.mark.parametrize("bad", [(np.nan, 8e6, 8e6), (0.3, np.inf, 8e6), (0.3, 8e6, -np.inf)])
@pytest.mark.parametrize("kind", ["pid", "smc", "asmc"])
def test_the_controller_never_sends_a_non_finite_command(kind, bad):
    """What guards the valve of an FMU (or a rig) from a non-finite measurement."""
    ctrl = Controller(kind)
    assert np.isfinite(ctrl.update(Measurement(0.3, 8.1e6, 8.2e6), Reference(0.31)))
    u = ctrl.update(Measurement(*bad), Reference(0.31))
    assert u == 0.0 and ctrl.diagnostics.fault_reason == "non-finite measurement"
