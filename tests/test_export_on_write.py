"""`dtaas export` checks what it writes (issue 21 item 3; docs/deployment.md secs. 2 and 3).

Before anything is written, the exported code itself (the ST by st_runner, the C through
ctypes, the FMU's binary with FMPy) runs against the reference law on a sequence recorded with
the export's own gains and design model, bit for bit, and the headers say what it ran on; a
difference ends with exit code 6 and nothing written. The PLC code's worst case is priced on
an S7-1500 and refused over the cycle share asked for. A PLC export ships a test bench (the
recorded table and a block that steps the exported one over it) that runs to 0 difference in
st_runner and reports a corrupted value.
"""

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("blark")
pytest.importorskip("fmpy")

import dtaas.export as export_pkg  # noqa: E402
from dtaas import Params  # noqa: E402
from dtaas.cli import EXPORT_NOT_VERIFIED, main  # noqa: E402
from dtaas.control.gains import load_gains  # noqa: E402
from dtaas.errors import InputError  # noqa: E402
from dtaas.export import exported_law, header, parameter_digest, write_checked  # noqa: E402
from dtaas.export.budget import CPUS, price_law, priced, worst_update  # noqa: E402
from dtaas.export.check import SEQUENCE, export_sequence  # noqa: E402
from dtaas.export.scl import to_iec  # noqa: E402
from dtaas.export.st import real, structured_text  # noqa: E402
from dtaas.export.st_runner import StProgram  # noqa: E402
from dtaas.export.testbench import bench_recording, run_testbench  # noqa: E402
from dtaas.params import load_params  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _err(capsys) -> list[str]:
    return _read(capsys)[1]


def _read(capsys) -> tuple[str, list[str]]:
    """stdout, and the lines of stderr but the progress lines."""
    got = capsys.readouterr()
    return got.out, [ln for ln in got.err.splitlines()
                     if not ln.startswith(("compiling the simulator", "building the FMU"))]


@pytest.fixture(scope="module")
def user_files(tmp_path_factory):
    """A user's gain file (ASMC with 3 nodes at most, which fit a 1511, and a merge distance
    under the add distance, so the sweep merges nodes; PID gains of its own) and a design
    model with the rig's own dead zone."""
    folder = tmp_path_factory.mktemp("user")
    gains, design = folder / "rig-gains.toml", folder / "rig.toml"
    gains.write_text('description = "a user\'s gains"\n\n[asmc]\nmax_nodes = 3\n'
                     'merge_distance = 0.29\ncentre_rate = 0.01\nk3 = 4.0\n\n'
                     '[pid]\nkp = 0.25\nki = 0.1\n')
    design.write_text("[valve]\ndeadzone_upper = 1.5\ndeadzone_lower = -1.2\n")
    return gains, design


def _checked_header(text: str, controller: str, gains, design: Path | None, form: str):
    """The file says what it was verified on, and that is true: the sequence of these gains
    and this design model, with these parameters."""
    params = load_params(design) if design else Params()
    law = exported_law(controller, load_gains(str(gains)), params)
    sequence = export_sequence(controller, load_gains(str(gains)), params)
    assert f"parameter digest {parameter_digest(law)}" in text
    assert f"design model: {design or 'nominal'}" in text
    said = re.search(r"verified at export against it, bit for bit per sample \(command, "
                     r"fault code, RBF nodes\): (.*?) on the sequence '(.*?)', ([\d,]+) "
                     r"samples .*?sequence digest (\w+)\), with the parameters above", text)
    assert said, text[:1500]
    assert said.group(1) == form
    assert said.group(2) == SEQUENCE
    assert int(said.group(3).replace(",", "")) == sequence.samples
    assert said.group(4) == sequence.digest
    assert "verified against it sample by sample" not in text    # the old blanket claim
    return sequence


# --- verification at export --------------------------------------------------------------

@pytest.mark.parametrize("target,dialect", [("plc", "iec"), ("plc", "scl"), ("c", "iec"),
                                            ("fmu", "iec")])
def test_the_tuned_pid_is_verified_in_every_form_before_it_is_written(target, dialect,
                                                                      tmp_path, capsys):
    out = tmp_path / "out"
    args = ["export", target, "--controller", "pid", "--gains", "tuned", "--out", str(out)]
    assert main(args + (["--dialect", dialect] if target == "plc" else [])) == 0
    assert _err(capsys) == []
    form = {"plc": dialect, "c": "c", "fmu": "fmu"}[target]
    if target == "fmu":
        import zipfile
        with zipfile.ZipFile(out / "pid.fmu") as zf:
            text = zf.read("sources/dtaas_pid.c").decode()
            assert "verified at export" in zf.read("modelDescription.xml").decode()
    else:
        name = {"plc": f"pid.{'st' if dialect == 'iec' else 'scl'}", "c": "dtaas_pid.c"}[target]
        text = (out / name).read_text()
    sequence = _checked_header(text, "pid", "tuned", None, export_pkg.FORMS[form])
    assert sequence.samples == 60995                     # two 15 s runs, bad samples, faults
    assert {r.name for r in sequence.recordings} >= {
        f"{SEQUENCE}/step-disturbance/front", f"{SEQUENCE}/bad-samples"}
    codes = set(np.concatenate([r.fault_code for r in sequence.recordings]).tolist())
    assert codes == {0, 1, 2, 3, 4, 5}                   # every path of the guard


@pytest.mark.parametrize("target", ["plc", "c", "fmu"])
def test_a_user_gain_file_and_design_model_are_verified_as_exported(target, user_files,
                                                                    tmp_path, capsys):
    gains, design = user_files
    out = tmp_path / "out"
    assert main(["export", target, "--controller", "asmc", "--gains", str(gains),
                 "--design-params", str(design), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    text = (out / {"plc": "asmc.st", "c": "dtaas_asmc.c"}[target]).read_text() \
        if target != "fmu" else None
    if target == "fmu":
        import zipfile
        with zipfile.ZipFile(out / "asmc.fmu") as zf:
            text = zf.read("sources/dtaas_asmc.c").decode()
    sequence = _checked_header(text, "asmc", gains, design,
                               export_pkg.FORMS["iec" if target == "plc" else target])
    assert "1.5" in text and "-1.2" in text                  # the design model's dead zone
    assert f"verified: {export_pkg.FORMS['iec' if target == 'plc' else target]} on " \
           f"the sequence '{SEQUENCE}'" in stdout
    assert "rbf-sweep" in sequence.describe() and "up to 3 RBF nodes" in sequence.describe()
    assert int(re.search(r"(\d+) merges", sequence.describe()).group(1)) > 0
    if target == "plc":       # 3 nodes fit a 1511: priced and accepted
        assert re.search(r"priced: the ASMC's worst-case update costs \d+ us per cylinder on "
                         r"a CPU 1511 \(3 RBF nodes\): the two cylinders take 4\d % of the "
                         r"1 ms cycle \(allowed: 50 %", stdout), stdout
        assert "test bench: asmc-testbench.st run by st_runner: 1750 samples, largest " \
               "command difference 0 V, 0 fault and 0 node mismatches" in stdout


def _corrupt_kp(text: str) -> str:
    """The PID's kp default changed in its last digit (0.19 V/mm = 190 V/m)."""
    for old, new in (("190.0,   /* kp */", "190.00000000000003,   /* kp */"),
                     ("kp : LREAL := 190.0;", "kp : LREAL := 190.00000000000003;")):
        if old in text:
            return text.replace(old, new)
    raise AssertionError("no kp default in the text")


@pytest.mark.parametrize("target,printer", [("c", "source_text"), ("fmu", "source_text"),
                                            ("plc", "structured_text")])
def test_a_broken_export_is_caught_with_exit_code_6_and_nothing_written(
        target, printer, tmp_path, capsys, monkeypatch):
    real = getattr(export_pkg, printer)
    monkeypatch.setattr(export_pkg, printer, lambda *a, **k: _corrupt_kp(real(*a, **k)))
    out = tmp_path / "out"
    assert main(["export", target, "--controller", "pid", "--out", str(out)]) \
        == EXPORT_NOT_VERIFIED == 6
    err = _err(capsys)
    assert len(err) == 1, err
    form = {"c": "C", "fmu": "FMU", "plc": "Structured Text"}[target]
    assert re.fullmatch(
        rf"dtaas: error: verification failed: the exported {form} differs from the reference "
        rf"law in {SEQUENCE}/step-disturbance/front, sample \d+ of 14999: command \S+ V, "
        r"reference \S+ V \(difference \S+ V\), fault code 0 vs 0, RBF nodes 0 vs 0; nothing "
        r"written \(a defect of dtaas: please report this line\); exit code 6", err[0]), err[0]
    assert not out.exists()                              # not even the folder
    # an --overwrite of earlier results keeps them when the new export fails
    out.mkdir()
    (out / "pid.st").write_text("earlier")
    assert main(["export", target, "--controller", "pid", "--out", str(out),
                 "--overwrite"]) == 6
    assert sorted(p.name for p in out.iterdir()) == ["pid.st"]
    assert (out / "pid.st").read_text() == "earlier"


def test_no_verify_writes_files_that_say_they_are_not_verified(tmp_path, capsys):
    assert main(["export", "c", "--controller", "pid", "--no-verify", "--out",
                 str(tmp_path / "c")]) == 0
    text = (tmp_path / "c" / "dtaas_pid.c").read_text()
    assert "not verified at export (written with --no-verify)" in text
    assert "verified at export against" not in text
    assert "not verified (--no-verify)" in capsys.readouterr().out


# --- pricing -------------------------------------------------------------------------------

def test_the_paper_asmc_is_refused_on_a_1511_and_written_with_over_budget_or_on_a_1516(
        tmp_path, capsys):
    out = tmp_path / "plc"
    base = ["export", "plc", "--controller", "asmc", "--out", str(out)]
    assert main(base) == 2                                     # gains 'paper', 25 nodes
    err = _err(capsys)
    assert err == [
        "dtaas: error: the ASMC's worst-case update costs 947 us per cylinder on a CPU 1511 "
        "(25 RBF nodes): the two cylinders take 189 % of the 1 ms cycle (allowed: 50 %, "
        "--cycle-share); allowed: max_nodes = 3 or fewer (an [asmc] gain), --cpu 1516, or "
        "--over-budget to write it anyway (with a warning)"]
    assert not out.exists()
    assert main(base + ["--cycle-share", "200"]) == 2          # not a share of one cycle
    assert "--cycle-share" in _err(capsys)[0]
    assert main(base + ["--over-budget", "--no-verify"]) == 0
    err = _err(capsys)
    assert len(err) == 1 and err[0].startswith("dtaas: warning: the ASMC's worst-case update "
                                               "costs 947 us per cylinder on a CPU 1511")
    assert err[0].endswith("written anyway (--over-budget): measure the cycle with RUNTIME on "
                           "the PLC before closing the loop")
    assert (out / "asmc.st").is_file()
    assert main(base + ["--cpu", "1516", "--no-verify", "--overwrite"]) == 0
    stdout, err = _read(capsys)
    assert err == []
    assert "priced: the ASMC's worst-case update costs 158 us per cylinder on a CPU 1516 (25 " \
           "RBF nodes): the two cylinders take 32 % of the 1 ms cycle" in stdout
    # the share is what is compared: 32 % on a 1516
    assert main(base + ["--cpu", "1516", "--cycle-share", "30", "--overwrite"]) == 2
    assert "take 32 % of the 1 ms cycle (allowed: 30 %" in _err(capsys)[0]
    assert main(base + ["--cpu", "1516", "--cycle-share", "35", "--no-verify",
                        "--overwrite"]) == 0
    assert "(allowed: 35 %" in capsys.readouterr().out
    # c and fmu are not priced unless asked
    assert main(["export", "c", "--controller", "asmc", "--no-verify", "--out",
                 str(tmp_path / "c")]) == 0
    assert "priced" not in capsys.readouterr().out


def _deployment_table() -> dict[tuple[str, str], tuple[int, list[int]]]:
    """docs/deployment.md sec. 3: (controller, nodes) -> (us on a 1511, % by CPU)."""
    text = (ROOT / "docs" / "deployment.md").read_text(encoding="utf-8")
    rows = {}
    for m in re.finditer(r"^\| (\w+)[^|]*\| (\d+|-)[^|]*\| (\d+) us \| ([\d /]+) % \|$", text,
                         re.M):
        rows[(m.group(1).lower(), m.group(2))] = (int(m.group(3)),
                                                  [int(x) for x in m.group(4).split(" / ")])
    return rows


def test_the_prices_are_docs_deployment_tables(user_files):
    """The export's pricing gives docs/deployment.md's table (tuned gains, the node caps
    its rows name) on each CPU, and refuses by it: 3 nodes fit half of a 1511's cycle, 4 do
    not; 25 fit a 1516 only."""
    table = _deployment_table()
    assert ("asmc", "25") in table and table[("asmc", "25")][0] == 977
    law = exported_law("asmc", load_gains("tuned"))
    program = StProgram.parse(structured_text(law, header(law, "plc", "nominal")))
    for (controller, nodes), (us, shares) in table.items():
        if controller != "asmc":
            continue
        ops = worst_update(program, "asmc", int(nodes), Params())
        assert round(priced(ops) * 1e6) == us, nodes
        assert [round(200 * priced(ops, cpu) / 1e-3) for cpu in CPUS] == shares, nodes
    price = price_law(law, program, Params(), "1511", 0.5)          # max_nodes = 25
    assert round(price.one_cylinder_s * 1e6) == 977 and not price.fits
    assert price.fitting_nodes == 3 and price.fitting_cpus == ("1516",)
    assert [price_law(law, program, Params(), cpu).fits for cpu in CPUS] == \
        [False, False, False, True]
    with pytest.raises(InputError, match=r"--cpu 1512: no figures for it; allowed: 1511, "
                                         r"1513, 1515, 1516"):
        price_law(law, program, Params(), "1512")


def test_the_benchmark_prices_with_the_package_code():
    """benchmarks/cycle_budget.py keeps no copy of the figures or the worst case."""
    source = (ROOT / "benchmarks" / "cycle_budget.py").read_text(encoding="utf-8")
    assert "from dtaas.export.budget import" in source
    assert "CPUS = {" not in source and "def worst_update" not in source
    assert "def priced" not in source
    stored = json.loads((ROOT / "benchmarks" / "cycle_budget.json").read_text())
    assert stored["price"] == {k: list(v) for k, v in export_pkg.budget.PRICE.items()}


# --- the PLC-side test bench ----------------------------------------------------------------

@pytest.fixture(scope="module")
def bench_export(tmp_path_factory):
    """A PLC export of the tuned SMC (its block and bench as written)."""
    out = tmp_path_factory.mktemp("bench") / "plc"
    assert main(["export", "plc", "--controller", "smc", "--gains", "tuned", "--out",
                 str(out)]) == 0
    return (out / "smc.st").read_text(), (out / "smc-testbench.st").read_text()


def _set_element(text: str, array: str, k: int, value: str) -> tuple[str, str]:
    """``text`` with element ``k`` of the initial list of ``array`` replaced; the old one."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip().startswith(f"{array} : ARRAY"))
    seen = 0
    for i in range(start + 1, len(lines)):
        items = [x.strip() for x in lines[i].strip().rstrip(",").split(",")]
        if seen + len(items) > k:
            old = items[k - seen]
            items[k - seen] = value
            lines[i] = "        " + ", ".join(items) + ("," if lines[i].rstrip().endswith(",")
                                                        else "")
            return "\n".join(lines) + "\n", old
        seen += len(items)
    raise AssertionError(f"{array} has no element {k}")


def test_the_test_bench_holds_the_recorded_table_and_runs_to_no_difference(bench_export):
    block, bench = bench_export
    assert "FUNCTION_BLOCK DtaasSmcTestBench" in bench and "PROGRAM DtaasSmcTestBenchTask" in bench
    assert "    dut : DtaasSmc;" in bench
    program = StProgram.parse_files([(block, "smc.st"), (bench, "smc-testbench.st")])
    inst = program.block("DtaasSmcTestBench")
    gains = load_gains("tuned")
    rec = bench_recording(export_sequence("smc", gains, Params()), "smc", gains, Params())
    assert len(rec.command) == inst["SAMPLES"] == 1750
    for j, name in enumerate(("position", "pressure_cap", "pressure_rod", "position_ref",
                              "velocity_ref")):
        assert np.array_equal(inst[f"in_{name}"], rec.inputs[:, j]), name    # bit for bit
    assert np.array_equal(inst["expected_command"], rec.command)
    assert inst["expected_fault_code"] == rec.fault_code.tolist()
    assert set(rec.fault_code.tolist()) == {0, 2, 3, 4, 5}           # a fault of each kind
    # the PLC's task: one sample per cycle until done
    task = program.block("DtaasSmcTestBenchTask")
    for _ in range(1749):
        task()
    assert task["bench.samples_run"] == 1749 and not task["bench.done"]
    task()
    assert task["bench.done"] and task["bench.passed"]
    assert task["bench.max_command_difference"] == 0.0 and task["bench.first_bad_sample"] == -1
    assert run_testbench(block, bench, "smc") == {
        "done": True, "passed": True, "samples_run": 1750, "max_command_difference": 0.0,
        "command_mismatches": 0, "fault_mismatches": 0, "node_mismatches": 0,
        "first_bad_sample": -1}


def test_the_test_bench_reports_a_corrupted_value(bench_export):
    block, bench = bench_export
    k = 1000
    text, old = _set_element(bench, "expected_command", k, "0.123")
    got = run_testbench(block, text, "smc")
    assert not got["passed"] and got["done"]
    assert got["first_bad_sample"] == k and got["command_mismatches"] == 1
    assert got["max_command_difference"] == abs(0.123 - float(old))
    assert got["fault_mismatches"] == got["node_mismatches"] == 0
    text, _ = _set_element(bench, "expected_fault_code", 10, "4")
    got = run_testbench(block, text, "smc")
    assert (got["fault_mismatches"], got["first_bad_sample"], got["max_command_difference"]) \
        == (1, 10, 0.0)
    # a tolerance hides differences up to it; a restart runs the table again
    program = StProgram.parse_files([(block, "smc.st"), (_set_element(
        bench, "expected_command", k, real(float(old) + 1e-9))[0], "b.st")])
    inst = program.block("DtaasSmcTestBench")
    inst(samples_per_call=2000, tolerance=1e-6)
    assert inst["passed"] and 0.0 < inst["max_command_difference"] <= 1e-6
    inst(restart=True, samples_per_call=2000, tolerance=0.0)
    assert not inst["passed"] and inst["first_bad_sample"] == k


def test_the_scl_test_bench_is_the_iec_one_in_tia_dialect(tmp_path):
    out = tmp_path / "tia"
    assert main(["export", "plc", "--controller", "pid", "--dialect", "scl", "--out",
                 str(out)]) == 0
    scl = (out / "pid-testbench.scl").read_text()
    assert 'FUNCTION_BLOCK "DtaasPidTestBench"' in scl and 'dut : "DtaasPid";' in scl
    assert "IF LREAL_TO_INT(#dut.st.nodes) <> #expected_nodes[#k] THEN" in scl
    assert 'ORGANIZATION_BLOCK "DtaasPidTestBenchCyclic"' in scl
    assert 'front : "DtaasPid";' in (out / "pid-example.scl").read_text()
    fb = scl[:scl.index("DATA_BLOCK")]
    block = to_iec((out / "pid.scl").read_text())
    assert run_testbench(block, to_iec(fb), "pid")["passed"]


# --- the executor's new constructs ---------------------------------------------------------

def test_st_runner_runs_instances_programs_and_initial_lists():
    values = ", ".join(repr(float(v)) for v in np.linspace(-1.5, 2.5, 40))
    source = f"""FUNCTION_BLOCK Inner
VAR_INPUT
    x : LREAL;
END_VAR
VAR_OUTPUT
    y : LREAL;
END_VAR
VAR
    calls : DINT;
END_VAR
    calls := calls + 1;
    y := 2.0 * x;
END_FUNCTION_BLOCK
PROGRAM Outer
VAR
    inner : Inner;
    table : ARRAY[0..41] OF LREAL := [{values}];
    short : ARRAY[1..5] OF INT := [1, -2, 2(7)];
    k : DINT;
    got : LREAL;
    calls : DINT;
END_VAR
    inner(x := table[k] + INT_TO_LREAL(short[5]));
    got := inner.y;
    calls := inner.calls;
    k := k + 1;
END_PROGRAM
"""
    prog = StProgram.parse(source, "t.st")
    outer = prog.block("Outer")
    for k in range(3):
        outer()
        assert outer["got"] == 2.0 * (np.linspace(-1.5, 2.5, 40)[k] + 0.0)
        assert outer["calls"] == outer["inner.calls"] == k + 1
    assert outer["table"][:40] == np.linspace(-1.5, 2.5, 40).tolist()    # lifted: exact
    assert outer["table"][40:] == [0.0, 0.0]                             # the rest: default
    assert outer["short"] == [1, -2, 7, 7, 0]
    for bad, message in [
            ("    inner.y := 1.0;\n", r"t.st:\d+: cannot assign inner.y"),
            ("    got := inner;\n", r"instance"),
            ("    inner(1.0);\n", r"by name"),
            ("    inner(z := 1.0);\n", r"Inner has no scalar VAR_INPUT 'z'")]:
        with pytest.raises(InputError, match=message):
            StProgram.parse(source.replace("    k := k + 1;\n", bad), "t.st")
    with pytest.raises(InputError, match=r"'1E5' in the initial list is not a literal of "
                                         r"LREAL"):
        _lifted_bad(source)
    with pytest.raises(InputError, match="holds an instance of Inner"):
        StProgram.parse(source.replace("    calls : DINT;\nEND_VAR\n    calls := calls + 1;",
                                       "    calls : DINT;\n    me : Inner;\nEND_VAR\n"
                                       "    calls := calls + 1;", 1), "t.st")


def _lifted_bad(source: str):
    """An element of a long list that is no IEC literal (no point in a real)."""
    head, rest = source.split("table : ARRAY[0..41] OF LREAL := [", 1)
    items, tail = rest.split("]", 1)
    items = items.split(", ")
    items[20] = "1E5"
    return StProgram.parse(head + "table : ARRAY[0..41] OF LREAL := [" + ", ".join(items)
                           + "]" + tail, "t.st")


# --- documented ------------------------------------------------------------------------

def test_exit_code_6_is_documented():
    outputs = (ROOT / "docs" / "outputs.md").read_text(encoding="utf-8")
    assert re.search(r"^\| 6 \| `export`: ", outputs, re.M)
    cli_doc = sys.modules["dtaas.cli"].__doc__
    assert "exit code 6" in cli_doc
    deployment = (ROOT / "docs" / "deployment.md").read_text(encoding="utf-8")
    for needle in ("--cpu", "--cycle-share", "--over-budget", "--no-verify", "testbench",
                   "exit code 6"):
        assert needle in deployment, needle


def test_the_library_refuses_and_verifies_as_the_command_does(tmp_path):
    with pytest.raises(InputError, match="947 us per cylinder on a CPU 1511"):
        write_checked("plc", "asmc", "paper", out=tmp_path)
    assert list(tmp_path.iterdir()) == []
    done = write_checked("c", "smc", "tuned", out=tmp_path)
    assert done.price is None and done.sequence.samples == 60995
    assert [p.name for p in done.files] == ["dtaas_smc.h", "dtaas_smc.c"]
