"""The exported controllers compute what the reference law computes, sample by sample.

Every built-in and fault scenario is run closed loop with the reference ``Controller``; the
measurements and references it saw are fed to the exported C (ctypes), FMU (FMPy) and
Structured Text (blark's parse tree, run by dtaas.export.st_runner), for each controller with
the paper's and the tuned gains: per sample the command, the fault code and the RBF node
count are equal, bit for bit.
"""

import importlib.util
import subprocess
from functools import cache
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("blark")
pytest.importorskip("fmpy")

from blark.parse import parse_source_code  # noqa: E402

from dtaas import Params, load_scenario, simulate  # noqa: E402
from dtaas.cli import main  # noqa: E402
from dtaas.export import exported_law, header, write_export  # noqa: E402
from dtaas.export.lower import Field, TranslationError, _check_names, _Reader  # noqa: E402
from dtaas.export.scl import to_iec, to_scl  # noqa: E402
from dtaas.export.st import structured_text  # noqa: E402
from dtaas.export.verify import (AsController, CStepper, FmuStepper, StStepper,  # noqa: E402
                                 build_c_library, compare, record, replayed,
                                 with_bad_samples)
from dtaas.interface import HydraulicPlant, run_with_plant  # noqa: E402
from dtaas.control.layout import G_GAMMA_LOAD, G_KP, KINDS  # noqa: E402
from dtaas.scenario import builtin_names  # noqa: E402

CONTROLLERS = tuple(KINDS)        # the paper's three and the ADRC baseline
GAINS = ("paper", "tuned")
SCENARIOS = tuple(builtin_names("scenarios")) + tuple(builtin_names("faults"))
MERGING = str(Path(__file__).parent / "data" / "merging-gains.toml")
COMPOSITE = str(Path(__file__).parent / "data" / "composite-gains.toml")
CASES = ([(c, g) for c in CONTROLLERS for g in GAINS]
         + [("asmc", MERGING), ("asmc", COMPOSITE)])


def sweep_inputs():
    """Errors swept over +-40 mm and back (the network grows a dozen nodes), then held at
    random points between centres (the nearest centre moves there and merges)."""
    rng = np.random.default_rng(3)
    e = np.concatenate([np.linspace(-0.04, 0.04, 2000), np.linspace(0.04, -0.04, 2000),
                        np.repeat(rng.uniform(-0.04, 0.04, 12), 1000)])
    x = np.zeros((len(e), 5))
    x[:, 0], x[:, 1], x[:, 2], x[:, 3] = 0.4 + e, 8e6 + 1e3 * (np.arange(len(e)) % 7), 7e6, 0.4
    return x


@cache
def recordings(controller, gains):
    """Both cylinders of every scenario, and one sequence with bad samples written in (with
    the merging gains: the sweep, and the scenario with the disturbance)."""
    if gains == MERGING:
        return [replayed("rbf-merges", sweep_inputs(), controller, gains),
                *record("step-disturbance", controller, gains)]
    recs = [rec for sc in SCENARIOS for rec in record(sc, controller, gains)]
    base = recs[SCENARIOS.index("step") * 2]
    return recs + [replayed(f"bad-samples/{controller}/{gains}", with_bad_samples(base),
                            controller, gains)]


@cache
def exported(controller, gains, folder):
    """(law, ST text, C library, FMU) of one controller and gain set."""
    out = Path(folder) / f"{controller}-{Path(gains).stem}"
    out.mkdir()
    law = exported_law(controller, gains)
    write_export("c", controller, gains, out=out)
    fmu = write_export("fmu", controller, gains, out=out)[0]
    return law, structured_text(law, header(law, "plc", "nominal")), \
        build_c_library(out, controller), fmu


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return str(tmp_path_factory.mktemp("export"))


def _all_match(stepper, controller, gains):
    bad = [r for r in (compare(rec, stepper) for rec in recordings(controller, gains))
           if not r.ok]
    assert not bad, "\n".join(f"{r.name}: first bad sample {r.first_bad_sample}, max |du| "
                              f"{r.max_command_difference:.3g} V, {r.fault_mismatches} fault "
                              f"and {r.node_mismatches} node mismatches" for r in bad)


@pytest.mark.parametrize("controller,gains", CASES)
def test_c_computes_the_reference_commands(controller, gains, folder):
    law, _, lib, _ = exported(controller, gains, folder)
    _all_match(CStepper(lib, law), controller, gains)


@pytest.mark.parametrize("controller,gains", CASES)
def test_fmu_computes_the_reference_commands(controller, gains, folder):
    stepper = FmuStepper(exported(controller, gains, folder)[3])
    try:
        _all_match(stepper, controller, gains)
    finally:
        stepper.close()


@pytest.mark.parametrize("controller,gains", CASES)
def test_structured_text_computes_the_reference_commands(controller, gains, folder):
    _all_match(StStepper(exported(controller, gains, folder)[1], controller), controller,
               gains)


def test_the_recordings_exercise_the_guard_and_the_rbf_network():
    """The verification is only as good as what the sequences reach."""
    recs = recordings("asmc", "tuned")
    codes = set(np.concatenate([r.fault_code for r in recs]).tolist())
    assert set(range(6)) == codes, codes     # every fault code, and none
    sweep = recordings("asmc", MERGING)[0]
    assert int((np.diff(sweep.nodes) < 0).sum()) >= 3        # merges
    assert sweep.nodes.max() >= 10


@pytest.mark.parametrize("scenario", ["target", "step-disturbance"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_c_and_fmu_in_the_loop_reproduce_simulate(scenario, controller, folder):
    p = Params()
    sc = load_scenario(scenario, p)
    ref = simulate(sc, controller, gains="tuned", params=p)
    law, _, lib, fmu = exported(controller, "tuned", folder)
    steppers = {"C": [CStepper(lib, law) for _ in range(2)],
                "FMU": [FmuStepper(fmu) for _ in range(2)]}
    for name, pair in steppers.items():
        loop = run_with_plant(HydraulicPlant(p, n_samples=len(ref.t)),
                              tuple(AsController(s) for s in pair), sc, p.platform.spacing)
        np.testing.assert_array_equal(loop["u"], ref.u, err_msg=name)       # bit for bit
        np.testing.assert_array_equal(loop["x_meas"], ref.x_meas, err_msg=name)
    for s in steppers["FMU"]:
        s.close()


def test_the_fmu_rejects_another_step_size(folder):
    from fmpy.fmi1 import FMICallException
    s = FmuStepper(exported("pid", "paper", folder)[3])
    s.reset()
    s.h *= 2.0
    with pytest.raises(FMICallException):
        s.step((0.3, 5e6, 5e6, 0.3, 0.0))
    s.close()


def test_the_fmu_passes_fmpy_validation(folder):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(exported("asmc", "tuned", folder)[3])) == []


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_c_compiles_warning_free_as_c99(controller, tmp_path):
    write_export("c", controller, "tuned", out=tmp_path)
    done = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
                           "-c", f"dtaas_{controller}.c", "-o", "x.o"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_scl_maps_back_to_the_iec_text(controller):
    law = exported_law(controller, "paper")
    iec = structured_text(law, header(law, "plc", "nominal"))
    scl = to_scl(iec)
    assert '"Dtaas' in scl and "BEGIN" in scl and "#st." in scl and "VAR_TEMP" in scl
    # the SCL is the IEC text to the character (the IEC text is parsed and run by blark in
    # test_structured_text_computes_the_reference_commands)
    assert to_iec(scl) == iec


def test_the_design_model_file_sets_the_exported_defaults(tmp_path):
    design = tmp_path / "rig.toml"
    design.write_text("[valve]\ndeadzone_upper = 1.5\n")
    assert main(["export", "c", "--controller", "asmc", "--params", str(design),
                 "--out", str(tmp_path / "c")]) == 0
    source = (tmp_path / "c" / "dtaas_asmc.c").read_text()
    assert "1.5,   /* deadzone_upper */" in source
    assert "rig.toml" in source


def test_export_plc_writes_blocks_that_blark_parses(tmp_path):
    # the paper set's 25 nodes fit two cylinders in half a 1516's cycle, not a 1511's
    assert main(["export", "plc", "--controller", "asmc", "--cpu", "1516",
                 "--out", str(tmp_path / "p")]) == 0
    for name in ("asmc.st", "asmc-example.st"):
        text = (tmp_path / "p" / name).read_text()
        assert parse_source_code(text).exception is None, name
    text = (tmp_path / "p" / "asmc.st").read_text()
    assert "FUNCTION_BLOCK DtaasAsmc" in text
    assert ("position, pressure_cap" not in text and "    position : LREAL;" in text)
    assert main(["export", "plc", "--controller", "asmc", "--dialect", "scl", "--cpu", "1516",
                 "--out", str(tmp_path / "s")]) == 0
    assert 'FUNCTION_BLOCK "DtaasAsmc"' in (tmp_path / "s" / "asmc.scl").read_text()
    assert 'ORGANIZATION_BLOCK' in (tmp_path / "s" / "asmc-example.scl").read_text()


def test_export_errors_are_one_line_with_exit_code_2(tmp_path, capsys, monkeypatch):
    assert main(["export", "c", "--controller", "lqr", "--out", str(tmp_path)]) == 2
    (tmp_path / "file").write_text("x")
    assert main(["export", "c", "--controller", "pid", "--out", str(tmp_path / "file")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("[valve]\ndeadzone_upper = -3.0\n")
    assert main(["export", "c", "--controller", "pid", "--params", str(bad),
                 "--out", str(tmp_path / "o")]) == 2
    import dtaas.export.fmu as fmu
    monkeypatch.setattr(fmu.shutil, "which", lambda name: None)
    monkeypatch.setattr(fmu, "_cmake_dir", lambda: (_ for _ in ()).throw(
        fmu.InputError(f"building an FMU needs CMake, which was not found: "
                       f"{fmu.INSTALL_HINT}")))
    assert main(["export", "fmu", "--controller", "pid", "--out", str(tmp_path / "f")]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("dtaas")]
    assert len(lines) == 4 and all("error" in ln for ln in lines), lines
    assert "dtaas[export]" in lines[-1]


def test_no_generated_name_is_a_plc_or_c_keyword():
    law = exported_law("asmc", "paper")
    law.params.append(Field("reference"))           # REFERENCE TO in CODESYS and TwinCAT
    with pytest.raises(TranslationError, match="reserved"):
        _check_names(law)


def _lowered(source, folder):
    """Lower the function ``f`` of a module with the given source (the translator reads
    source files, as it reads the kernel's)."""
    path = Path(folder) / "law_under_test.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("law_under_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return _Reader("asmc").function(module.f)


@pytest.mark.parametrize("source,why", [
    ("def f(x: float) -> float:\n    return x ** 2\n", "product"),
    ("def f(x: float) -> float:\n    x = 1.0\n    return x\n", "assigned"),
    ("def f(x: float) -> float:\n    a, b = x, a\n    return b\n", "tuple"),
    ("def f(x: float) -> float:\n    while x > 0.0:\n        x -= 1.0\n    return x\n",
     "assigned"),
    ("def f(x: float) -> float:\n    return [x][0]\n", "records"),
])
def test_the_translator_refuses_what_it_cannot_export(source, why, tmp_path):
    with pytest.raises(TranslationError, match=why):
        _lowered(source, tmp_path)


def test_the_exported_gains_are_declared_in_si_units():
    """The exports hold SI values, so their declared units are SI too: no mm, kN or MPa of
    the gain files survives (the ARC's load adaptation is N/m, the damping gain V/Pa)."""
    import re
    from dtaas.export.naming import gain_fields
    for controller in KINDS:
        units = {name: unit for name, unit, _ in gain_fields(controller).values()}
        assert not [u for u in units.values() if re.search(r"\b(mm|kN|MPa)\b", u)]
        assert units["damping_gain"] == "V/Pa"
    assert gain_fields("arc")[G_GAMMA_LOAD][1] == "N/m"
    assert gain_fields("pid")[G_KP][1] == "V/m"
