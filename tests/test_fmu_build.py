"""The FMI 2.0 co-simulation FMU of an exported controller (dtaas.export.fmu), built with
FMPy's tools from a hand-made stand-in that follows the C contract: a PI law with a
tanh-saturated command, a fault flag and code, and a node counter."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from dtaas.errors import InputError
from dtaas.export import fmu as fmu_mod
from dtaas.export.fmu import FmuParameter, build_fmu, write_fmu_sources

fmpy = pytest.importorskip("fmpy")
FMICallException = pytest.importorskip("fmpy.fmi1").FMICallException
FMU2Slave = pytest.importorskip("fmpy.fmi2").FMU2Slave
validate_fmu = pytest.importorskip("fmpy.validation").validate_fmu
extract, read_model_description = fmpy.extract, fmpy.read_model_description

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="builds a Linux binary")

TS, KP, KI = 0.001, 250.0, 40.0

HEADER = """\
#ifndef DTAAS_PI_H
#define DTAAS_PI_H
typedef struct { double position, pressure_cap, pressure_rod; } dtaas_pi_measurement;
typedef struct { double position, velocity; } dtaas_pi_reference;
typedef struct { double fault; double fault_code; double nodes; double integral; }
    dtaas_pi_state;
typedef struct { double sample_time; double kp; double ki; } dtaas_pi_params;
extern const dtaas_pi_params dtaas_pi_defaults;
void dtaas_pi_reset(dtaas_pi_state *st);
double dtaas_pi_step(dtaas_pi_state *st, const dtaas_pi_params *prm,
                     dtaas_pi_measurement m, dtaas_pi_reference r);
#endif
"""

SOURCE = """\
#include <math.h>
#include "dtaas_pi.h"

const dtaas_pi_params dtaas_pi_defaults = {0.001, 250.0, 40.0};

void dtaas_pi_reset(dtaas_pi_state *st)
{
    st->fault = 0.0;
    st->fault_code = 0.0;
    st->nodes = 0.0;
    st->integral = 0.0;
}

double dtaas_pi_step(dtaas_pi_state *st, const dtaas_pi_params *prm,
                     dtaas_pi_measurement m, dtaas_pi_reference r)
{
    double e = r.position - m.position;
    double u;
    st->integral += prm->ki * e * prm->sample_time;
    u = prm->kp * e + st->integral + 1e-7 * (m.pressure_cap - m.pressure_rod)
        + 2.0 * r.velocity;
    if (st->nodes < 40.0) st->nodes += 1.0;
    if (fabs(u) > 9.0) {
        st->fault = 1.0;
        st->fault_code = 3.0;
    }
    return 10.0 * tanh(u / 10.0);
}
"""

PARAMETERS = [
    FmuParameter("sample_time", TS, "s", "controller sample time"),
    FmuParameter("kp", KP, "V/m", "proportional gain"),
    FmuParameter("ki", KI, "V/(m s)", "integral gain"),
]

# value references: the fixed interface, then the parameters in struct order
VR = {"position": 0, "pressure_cap": 1, "pressure_rod": 2, "position_ref": 3,
      "velocity_ref": 4, "reset": 5, "command": 6, "fault": 7, "fault_code": 8, "nodes": 9,
      "sample_time": 10, "kp": 11, "ki": 12}
REAL_IN = [VR[n] for n in ("position", "pressure_cap", "pressure_rod", "position_ref",
                           "velocity_ref")]


class PiModel:
    """The stand-in's arithmetic in Python, in the C's order of operations."""

    def __init__(self, kp=KP, ki=KI, ts=TS):
        self.kp, self.ki, self.ts = kp, ki, ts
        self.reset()

    def reset(self):
        self.fault = self.fault_code = self.nodes = self.integral = 0.0

    def step(self, x, p1, p2, xr, vr):
        e = xr - x
        self.integral += self.ki * e * self.ts
        u = self.kp * e + self.integral + 1e-7 * (p1 - p2) + 2.0 * vr
        if self.nodes < 40.0:
            self.nodes += 1.0
        if abs(u) > 9.0:
            self.fault, self.fault_code = 1.0, 3.0
        return 10.0 * math.tanh(u / 10.0)


def _write(out_dir: Path, source: str = SOURCE) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    return write_fmu_sources(out_dir, "pi", HEADER, source, PARAMETERS,
                             "stand-in PI controller of one hydraulic cylinder")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(source FMU, built FMU)."""
    src = _write(tmp_path_factory.mktemp("fmu"))
    return src, build_fmu(src)


@pytest.fixture
def slave(built, tmp_path):
    """An FMU2Slave of the built FMU, instantiated; freed afterwards."""
    path = built[1]
    md = read_model_description(path)
    unzipdir = extract(path, unzipdir=tmp_path / "unzip")
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="pi1")
    fmu.instantiate()
    yield fmu
    fmu.freeInstance()


def _initialize(fmu, **parameters):
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for name, value in parameters.items():
        fmu.setReal([VR[name]], [value])
    fmu.exitInitializationMode()


def _inputs(k: int) -> list[float]:
    t = k * TS
    return [0.01 * math.sin(7.0 * t), 8.0e6 + 1.0e5 * math.cos(3.0 * t), 2.0e6,
            0.06 * (1.0 - math.exp(-20.0 * t)), 1.2 * math.exp(-20.0 * t)]


def test_source_fmu_is_deterministic_and_valid(tmp_path):
    first, second = _write(tmp_path / "a"), _write(tmp_path / "b")
    assert first.name == "pi-source.fmu"
    assert first.read_bytes() == second.read_bytes()
    assert validate_fmu(str(first)) == []
    with zipfile.ZipFile(first) as zf:
        names = set(zf.namelist())
        assert names == {"modelDescription.xml", "sources/dtaas_pi.h", "sources/dtaas_pi.c",
                         "sources/dtaas_pi_fmi2.c"}
        glue = zf.read("sources/dtaas_pi_fmi2.c").decode()
    md = read_model_description(first)
    assert md.coSimulation.modelIdentifier == "dtaas_pi"
    assert f'#define GUID "{md.guid}"' in glue
    # a different controller text gives a different GUID
    other = write_fmu_sources(tmp_path / "a", "pi", HEADER, SOURCE + "\n", PARAMETERS, "x")
    assert read_model_description(other).guid != md.guid


def test_model_description_variables(built):
    md = read_model_description(built[1])
    v = {sv.name: sv for sv in md.modelVariables}
    assert [sv.name for sv in md.modelVariables] == list(VR)
    assert all(v[n].valueReference == vr for n, vr in VR.items())
    for name in ("position", "pressure_cap", "pressure_rod", "position_ref", "velocity_ref"):
        assert (v[name].causality, v[name].variability, v[name].type) == (
            "input", "discrete", "Real")
        assert float(v[name].start) == 0.0
    assert (v["reset"].type, v["reset"].causality) == ("Boolean", "input")
    assert [(v[n].type, v[n].causality) for n in ("command", "fault", "fault_code", "nodes")] \
        == [("Real", "output"), ("Boolean", "output"), ("Integer", "output"),
            ("Integer", "output")]
    assert {n: v[n].unit for n in ("position", "pressure_cap", "velocity_ref", "command",
                                   "sample_time", "kp", "ki")} == {
        "position": "m", "pressure_cap": "Pa", "velocity_ref": "m/s", "command": "V",
        "sample_time": "s", "kp": "V/m", "ki": "V/(m s)"}
    for p in PARAMETERS:
        assert (v[p.name].causality, v[p.name].variability) == ("parameter", "fixed")
        assert float(v[p.name].start) == p.value
        assert v[p.name].description == p.description
    assert md.defaultExperiment.stepSize == str(TS)
    units = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert (units["Pa"].kg, units["Pa"].m, units["Pa"].s) == (1, -1, -2)
    assert units["V/(m s)"] is None          # declared by name only


def test_built_fmu_validates(built):
    src, path = built
    assert path == src.with_name("pi.fmu")
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    assert f"binaries/{fmpy.platform}/dtaas_pi{fmpy.sharedLibraryExtension}" in names
    assert "sources/dtaas_pi_fmi2.c" in names
    assert set(fmpy.supported_platforms(str(path))) == {"c-code", fmpy.platform}


def test_binary_links_libm(built, tmp_path):
    so = extract(built[1], unzipdir=tmp_path / "u") / Path(
        f"binaries/{fmpy.platform}/dtaas_pi{fmpy.sharedLibraryExtension}")
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("no readelf")
    dynamic = subprocess.run([readelf, "-d", str(so)], capture_output=True, text=True,
                             check=True).stdout
    assert "libm.so" in dynamic


def test_building_twice_gives_the_same_model_description(built, tmp_path):
    again = build_fmu(_write(tmp_path))
    with zipfile.ZipFile(built[1]) as a, zipfile.ZipFile(again) as b:
        assert a.read("modelDescription.xml") == b.read("modelDescription.xml")
        for name in ("sources/dtaas_pi.c", "sources/dtaas_pi.h", "sources/dtaas_pi_fmi2.c"):
            assert a.read(name) == b.read(name)


def test_stepping_matches_python(slave):
    kp = 180.0
    _initialize(slave, kp=kp)
    assert slave.getReal([VR["sample_time"], VR["kp"], VR["ki"]]) == [TS, kp, KI]
    model = PiModel(kp=kp)
    worst, faults = 0.0, []
    for k in range(400):
        u = _inputs(k)
        slave.setReal(REAL_IN, u)
        slave.doStep(k * TS, TS)
        command = slave.getReal([VR["command"]])[0]
        expected = model.step(*u)
        worst = max(worst, abs(command - expected))
        fault = slave.getBoolean([VR["fault"]])[0]
        code, nodes = slave.getInteger([VR["fault_code"], VR["nodes"]])
        assert (fault, code, nodes) == (model.fault == 1.0, int(model.fault_code),
                                        int(model.nodes))
        faults.append(fault)
    assert worst <= 1e-12
    assert any(faults) and not all(faults)   # the fault path was exercised


def test_defaults_in_the_binary_match_the_model_description(slave):
    _initialize(slave)
    assert slave.getReal([VR[p.name] for p in PARAMETERS]) == [p.value for p in PARAMETERS]
    assert slave.getReal([VR["command"]]) == [0.0]
    assert slave.getInteger([VR["fault_code"], VR["nodes"]]) == [0, 0]


def test_wrong_step_size_is_an_error(slave, capsys):
    _initialize(slave)
    slave.doStep(0.0, TS)
    with pytest.raises(FMICallException) as err:
        slave.doStep(TS, 2 * TS)
    assert err.value.function == "fmi2DoStep"
    log = capsys.readouterr().out
    assert "0.002" in log and "0.001" in log and "sample_time" in log
    with pytest.raises(FMICallException):     # the instance stays in error until fmi2Reset
        slave.doStep(TS, TS)
    slave.reset()
    _initialize(slave)
    slave.doStep(0.0, TS * (1 + 1e-12))      # within the relative 1e-9
    with pytest.raises(FMICallException):
        slave.doStep(TS, TS * (1 + 1e-8))


def test_sample_time_can_be_set_during_initialisation(slave):
    _initialize(slave, sample_time=0.002)
    slave.setReal(REAL_IN, _inputs(1))
    slave.doStep(0.0, 0.002)
    assert slave.getReal([VR["command"]])[0] == PiModel(ts=0.002).step(*_inputs(1))
    with pytest.raises(FMICallException):
        slave.doStep(0.002, TS)


def test_parameters_are_fixed_after_initialisation(slave):
    _initialize(slave)
    with pytest.raises(FMICallException):
        slave.setReal([VR["kp"]], [1.0])
    with pytest.raises(FMICallException):
        slave.setReal([VR["command"]], [1.0])
    with pytest.raises(FMICallException):
        slave.setInteger([VR["nodes"]], [1])
    with pytest.raises(FMICallException):
        slave.getReal([99])


def test_reset_input_resets(slave):
    _initialize(slave)
    for k in range(30):
        slave.setReal(REAL_IN, _inputs(k))
        slave.doStep(k * TS, TS)
    assert slave.getInteger([VR["nodes"]]) == [30]
    slave.setBoolean([VR["reset"]], [True])
    slave.setReal(REAL_IN, _inputs(30))
    slave.doStep(30 * TS, TS)
    fresh = PiModel()
    assert slave.getReal([VR["command"]])[0] == fresh.step(*_inputs(30))
    assert slave.getInteger([VR["nodes"]]) == [1]          # reset, then one step
    slave.setReal(REAL_IN, _inputs(31))
    slave.doStep(31 * TS, TS)                               # still true: reset again
    assert slave.getInteger([VR["nodes"]]) == [1]
    assert slave.getReal([VR["command"]])[0] == PiModel().step(*_inputs(31))
    slave.setBoolean([VR["reset"]], [False])
    fresh = PiModel()
    fresh.step(*_inputs(31))
    slave.setReal(REAL_IN, _inputs(32))
    slave.doStep(32 * TS, TS)
    assert slave.getReal([VR["command"]])[0] == fresh.step(*_inputs(32))
    assert slave.getInteger([VR["nodes"]]) == [2]
    # fmi2Reset: back to the state after fmi2Instantiate
    slave.reset()
    _initialize(slave)
    slave.setReal(REAL_IN, _inputs(0))
    slave.doStep(0.0, TS)
    assert slave.getReal([VR["command"]])[0] == PiModel().step(*_inputs(0))


def test_glue_compiles_without_warnings(tmp_path):
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    unzipdir = extract(_write(tmp_path / "w"), unzipdir=tmp_path / "u")
    include = Path(fmpy.__file__).parent / "c-code"
    for name in ("dtaas_pi_fmi2.c", "dtaas_pi.c"):
        proc = subprocess.run(
            [cc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Werror",
             "-fsyntax-only", f"-I{include}", f"-I{Path(unzipdir) / 'sources'}",
             str(Path(unzipdir) / "sources" / name)],
            capture_output=True, text=True, check=False)
        assert proc.returncode == 0, proc.stderr


def test_a_build_failure_is_one_line(tmp_path):
    src = _write(tmp_path, source=SOURCE.replace("double u;", "double u"))
    with pytest.raises(InputError) as err:
        build_fmu(src)
    text = str(err.value)
    assert "\n" not in text and "error" in text
    assert "pip install 'dtaas[export]'" in text and "gcc" in text
    assert not src.with_name("pi.fmu").exists()


def test_missing_tools_are_one_line(tmp_path, monkeypatch):
    src = _write(tmp_path)
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "fmpy", None)
        with pytest.raises(InputError, match=r"FMPy.*pip install 'dtaas\[export\]'"):
            build_fmu(src)
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "cmake", None)
        m.setattr(fmu_mod.shutil, "which", lambda *a, **k: None)
        with pytest.raises(InputError, match=r"CMake.*pip install 'dtaas\[export\]'"):
            build_fmu(src)
    with monkeypatch.context() as m:
        m.setenv("CC", "no-such-compiler-dtaas")
        with pytest.raises(InputError, match=r"no-such-compiler-dtaas.*install .*gcc"):
            build_fmu(src)


@pytest.mark.parametrize(("parameters", "match"), [
    (PARAMETERS[1:], "sample_time"),
    ([*PARAMETERS, FmuParameter("kp", 1.0, "", "")], "twice"),
    ([*PARAMETERS, FmuParameter("nodes", 1.0, "", "")], "taken"),
    ([*PARAMETERS, FmuParameter("k-2", 1.0, "", "")], "C identifier"),
    ([*PARAMETERS, FmuParameter("k2", math.nan, "", "")], "finite"),
])
def test_bad_parameters_are_input_errors(tmp_path, parameters, match):
    with pytest.raises(InputError, match=match):
        write_fmu_sources(tmp_path, "pi", HEADER, SOURCE, parameters, "")
