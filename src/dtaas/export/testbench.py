"""The PLC-side test bench that ships with a PLC export (as Simulink PLC Coder's does):
``<controller>-testbench.st`` (``.scl``) holds a recorded sequence of the block's inputs and
the reference law's outputs as a table, and a block that steps the exported block over it in
the IDE and reports the largest command difference and the mismatches.

The sequence (:func:`bench_recording`, 1750 samples): 800 samples of ``step-disturbance``
around the step (the RBF network grows) with a pressure beyond the sensor range, a
reference beyond the stroke and a negative pressure written in (fault codes 2 and 4), then
450 samples of ``fault-sensor-stuck`` (a frozen sensor, code 3) and 500 of
``fault-valve-stuck`` (code 5), replayed through the reference law from a fresh state. No
NaN or infinity (code 1): IEC 61131-3 has no literal for them; the export's own
verification covers them (:mod:`dtaas.export.check`).

The table is one ARRAY per column with its initial list (``in_position``, ...,
``expected_command``, ``expected_fault_code``, ``expected_nodes``), static data of the
bench's instance; :func:`run_testbench` executes the bench with :mod:`.st_runner`.
"""

from __future__ import annotations

import numpy as np

from ..control.gains import GainSet
from ..params import Params
from .check import Sequence
from .lower import Law
from .naming import RESERVED
from .st import INPUTS, _comment, block_name, real
from .verify import Recording, replayed

PER_LINE_REAL = 6          # table literals per line
PER_LINE_INT = 24
# the windows of the export sequence's recordings the bench is made of, and the bad samples
# written into the first: (recording, first, last + 1), (offset, column, value or
# "over"/"beyond"/"negative")
WINDOWS = (("step-disturbance/front", 900, 1700), ("fault-sensor-stuck/front", 1000, 1450),
           ("fault-valve-stuck/front", 2300, 2800))
BAD = ((300, 1, "over"), (450, 3, "beyond"), (600, 2, "negative"))
BAD_LENGTH = 20
OUTPUTS = (("done", "BOOL", "", "TRUE when every sample has been run"),
           ("passed", "BOOL", "", "TRUE when done and no sample mismatched"),
           ("samples_run", "DINT", "", "samples run so far"),
           ("max_command_difference", "LREAL", "", "[V] the largest |command - expected| so "
            "far"),
           ("command_mismatches", "DINT", "", "samples whose command differs by more than "
            "tolerance (or is NaN)"),
           ("fault_mismatches", "DINT", "", "samples whose fault_code differs"),
           ("node_mismatches", "DINT", "", "samples whose RBF node count (dut.st.nodes) "
            "differs"),
           ("first_bad_sample", "DINT", " := -1", "the first sample that mismatched, -1: none"))


def bench_recording(sequence: Sequence, controller: str, gains: GainSet | str,
                    params: Params) -> Recording:
    """The bench's inputs (module docstring) from the export ``sequence``'s recordings,
    and the reference law's outputs on them."""
    by_name = {r.name.split("/", 1)[1]: r for r in sequence.recordings}
    parts = []
    for name, a, b in WINDOWS:
        parts.append(by_name[name].inputs[a:b].copy())
    first = parts[0]
    p_max, stroke = params.sensors.pressure_range, params.cylinder.stroke
    values = {"over": 1.05 * p_max, "beyond": stroke + 0.05, "negative": -0.05 * p_max}
    for offset, column, kind in BAD:
        first[offset:offset + BAD_LENGTH, column] = values[kind]
    return replayed("testbench", np.concatenate(parts), controller, gains, params)


def bench_name(controller: str) -> str:
    """``asmc`` -> ``DtaasAsmcTestBench``."""
    return block_name(controller) + "TestBench"


def _columns(rec: Recording) -> list[tuple[str, str, list[str], str]]:
    """(name, type, literals, comment) of each table column."""
    cols = [(f"in_{n}", "LREAL", [real(v) for v in rec.inputs[:, j]], f"[{u}] {doc}")
            for j, (n, u, doc) in enumerate(INPUTS)]
    cols += [("expected_command", "LREAL", [real(v) for v in rec.command],
              "[V] the reference law's command"),
             ("expected_fault_code", "INT", [str(int(v)) for v in rec.fault_code],
              "the reference law's fault code"),
             ("expected_nodes", "INT", [str(int(v)) for v in rec.nodes],
              "the reference law's RBF node count")]
    return cols


def testbench_text(law: Law, rec: Recording, header: list[str]) -> str:
    """The bench's FUNCTION_BLOCK in plain ST (:func:`dtaas.export.scl.to_scl` turns it into
    SCL); the cyclic task that calls it is :func:`task_text`."""
    fb, bench = block_name(law.controller), bench_name(law.controller)
    n = len(rec.command)
    codes = sorted(set(rec.fault_code.tolist()))
    names = [c[0] for c in _columns(rec)] + [o[0] for o in OUTPUTS] + [
        "restart", "samples_per_call", "tolerance", "dut", "k", "n", "difference", "bad",
        "SAMPLES", bench]
    reserved = [x for x in names if x.upper() in RESERVED]
    if reserved:
        raise RuntimeError(f"test bench names reserved in ST or C: {reserved}")
    about = [
        f"{bench}: runs {fb} (the exported block, at its parameters' exported values) on {n} "
        "recorded samples and compares its outputs with the reference law's, recorded with "
        f"the same gains and design model (fault codes {', '.join(map(str, codes))}"
        + (f", up to {int(rec.nodes.max())} RBF nodes)." if rec.nodes.max() else ")."),
        "Call it cyclically until done (the task below: 10 ms or slower, a test, not the "
        "control loop). passed = TRUE when every command equals the recorded one within "
        "tolerance (0 V: bit for bit) and every fault code and node count is equal.",
        "A CPU whose EXP, LN, SQRT or EXPT round otherwise than IEEE 754 to nearest (as the "
        "reference does) may show differences of a few 1E-16 V; a fault or node mismatch, or "
        "a larger difference, is a defect: report it with first_bad_sample and "
        "max_command_difference."]
    lines = [f"(* {_comment(line)} *)" for line in header + about] + [
        f"FUNCTION_BLOCK {bench}", "VAR_INPUT",
        "    restart : BOOL;   (* TRUE: start again from the first sample (the block is reset "
        "there) *)",
        "    samples_per_call : DINT := 1;   (* samples stepped per call: each is one update "
        f"of {fb}, keep the cycle under the watchdog *)",
        "    tolerance : LREAL := 0.0;   (* [V] a larger command difference is a mismatch *)",
        "END_VAR", "VAR_OUTPUT"]
    lines += [f"    {name} : {typ}{init};   (* {doc} *)" for name, typ, init, doc in OUTPUTS]
    lines += ["END_VAR", "VAR",
              f"    dut : {fb};   (* the block under test *)",
              "    k : DINT;   (* the next sample *)", "    n : DINT;",
              "    difference : LREAL;", "    bad : BOOL;"]
    for name, typ, values, doc in _columns(rec):
        per = PER_LINE_REAL if typ == "LREAL" else PER_LINE_INT
        rows = [", ".join(values[i:i + per]) for i in range(0, n, per)]
        lines.append(f"    {name} : ARRAY[0..{n - 1}] OF {typ} := [")
        lines += [f"        {row}{',' if i < len(rows) - 1 else ''}"
                  for i, row in enumerate(rows)]
        lines.append(f"    ];   (* a column of the table: {doc} *)")
    inputs = [f"{name} := in_{name}[k]" for name, _, _ in INPUTS]
    lines += ["END_VAR", "VAR CONSTANT", f"    SAMPLES : DINT := {n};", "END_VAR",
              "    IF restart THEN", "        k := 0;", "        max_command_difference := 0.0;",
              "        command_mismatches := 0;", "        fault_mismatches := 0;",
              "        node_mismatches := 0;", "        first_bad_sample := -1;", "    END_IF;",
              "    n := 0;", "    WHILE k < SAMPLES AND n < samples_per_call DO",
              f"        dut({', '.join(inputs[:2])},",
              f"            {', '.join(inputs[2:4])},",
              f"            {inputs[4]}, reset := (k = 0));",
              "        difference := ABS(dut.command - expected_command[k]);",
              "        bad := NOT (difference <= tolerance);   (* a NaN command too *)",
              "        IF bad THEN", "            command_mismatches := command_mismatches + 1;",
              "        END_IF;", "        IF difference > max_command_difference THEN",
              "            max_command_difference := difference;", "        END_IF;",
              "        IF dut.fault_code <> expected_fault_code[k] THEN",
              "            fault_mismatches := fault_mismatches + 1;", "            bad := TRUE;",
              "        END_IF;",
              "        (* reading a VAR of the instance: CODESYS and TwinCAT allow it (static "
              "analysis rule SA0102 notes it), TIA Portal too *)",
              "        IF LREAL_TO_INT(dut.st.nodes) <> expected_nodes[k] THEN",
              "            node_mismatches := node_mismatches + 1;", "            bad := TRUE;",
              "        END_IF;", "        IF bad AND first_bad_sample < 0 THEN",
              "            first_bad_sample := k;", "        END_IF;", "        k := k + 1;",
              "        n := n + 1;", "    END_WHILE;", "    samples_run := k;",
              "    done := k >= SAMPLES;", "    passed := done AND first_bad_sample < 0;",
              "END_FUNCTION_BLOCK"]
    return "\n".join(lines) + "\n"


def task_text(law: Law, dialect: str) -> str:
    """The task that calls the bench: an IEC PROGRAM, or an S7 instance DB and cyclic OB."""
    bench = bench_name(law.controller)
    if dialect == "iec":
        return "\n".join([
            "(* Assign this PROGRAM to a cyclic task of 10 ms or slower, download, and watch "
            "bench.done, bench.passed and bench.max_command_difference. *)",
            f"PROGRAM {bench}Task", "VAR", f"    bench : {bench};", "END_VAR",
            "    bench();", "END_PROGRAM"]) + "\n"
    return "\n".join([
        f'DATA_BLOCK "{bench}DB"', "{ S7_Optimized_Access := 'TRUE' }", "VERSION : 0.1",
        f'"{bench}"', "BEGIN", "END_DATA_BLOCK", "",
        "// a cyclic interrupt OB (10 ms or slower: a test, not the control loop); watch "
        f'"{bench}DB".done, .passed and .max_command_difference',
        f'ORGANIZATION_BLOCK "{bench}Cyclic"', "{ S7_Optimized_Access := 'TRUE' }",
        "VERSION : 0.1", "BEGIN", f'    "{bench}DB"();', "END_ORGANIZATION_BLOCK"]) + "\n"


def run_testbench(block_text: str, bench_text: str, controller: str,
                  names: tuple[str, str] | None = None) -> dict:
    """Parse the exported block's plain ST and the bench's (blark), execute the bench with
    :mod:`.st_runner` to its end and return its outputs (``passed``,
    ``max_command_difference``, ``first_bad_sample``, ...)."""
    from .st_runner import StProgram
    names = names or (f"{controller}.st", f"{controller}-testbench.st")
    program = StProgram.parse_files([(block_text, names[0]), (bench_text, names[1])])
    bench = program.block(bench_name(controller))
    bench(samples_per_call=bench["SAMPLES"])
    return {name: bench[name] for name, *_ in OUTPUTS}
