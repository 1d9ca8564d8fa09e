"""Export one cylinder's controller for the rig: IEC 61131-3 Structured Text (and TIA
Portal SCL), portable C99, and an FMI 2.0 co-simulation FMU built from that C.

Every form is printed from the compiled law's own source (:mod:`dtaas.export.lower`), with
the chosen gains and design model as the parameters' defaults. Before anything is written,
the exported code itself is run against the reference law on a sequence recorded with those
gains and that design model and must give the same bits (:mod:`dtaas.export.check`; a
difference raises :class:`~dtaas.export.check.VerificationError`), and the PLC code's worst
case is priced on an S7-1500 CPU (:mod:`dtaas.export.budget`): an export whose two
cylinders' updates take more than the allowed share of the cycle is refused. A PLC export
ships a test bench for the IDE (:mod:`dtaas.export.testbench`). docs/deployment.md.

    from dtaas.export import write_export
    write_export("plc", "pid", gains="tuned", out=Path("plc"))       # plc/pid.st, ...
    write_checked("plc", "asmc", gains="tuned", out=Path("plc"), cpu="1516").price.text()
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..control.design import pack_design
from ..control.gains import BUILTIN, GainSet, load_gains
from ..errors import InputError
from ..params import Params, PlausibilityWarning
from .budget import DEFAULT_CPU, DEFAULT_SHARE, OverBudgetWarning, Price, check_price, \
    price_law
from .c import header_text, prefix, source_text
from .check import FORMS, SEQUENCE, Sequence, VerificationError, export_sequence
from .lower import Law, lower
from .st import block_name, structured_text

__all__ = ["DEFAULT_CPU", "DEFAULT_SHARE", "DIALECTS", "FORMS", "SEQUENCE", "TARGETS",
           "ConstraintsWarning", "Export", "OverBudgetWarning", "Price", "Sequence",
           "VerificationError", "check_gain_file", "exported_law", "header",
           "parameter_digest", "write_checked", "write_export"]

TARGETS = ("plc", "c", "fmu")
DIALECTS = ("iec", "scl")


class ConstraintsWarning(PlausibilityWarning):
    """Gains exported although their file is marked as missing the tuning's constraints (the
    command line prints it as one line ``dtaas: warning: ...``)."""


def check_gain_file(gains: GainSet | str | Path, controller: str,
                    accept_violations: bool = False) -> None:
    """Refuse (one line) ``controller``'s gains from a gain file that ``dtaas tune
    --allow-violations`` marked as missing the tuning's constraints for it
    (:func:`dtaas.tuning.constraints_not_met`); with ``accept_violations``, warn
    (:class:`ConstraintsWarning`). A built-in set or a :class:`GainSet` is not checked."""
    if isinstance(gains, GainSet) or str(gains) in BUILTIN:
        return
    from ..tuning.files import constraints_not_met, violation_text
    missed = constraints_not_met(gains).get(controller)
    if not missed:
        return
    what = (f"gain file {gains}: marked by dtaas tune --allow-violations as missing the "
            f"tuning's constraints: {violation_text({controller: missed}, 4)}")
    if not accept_violations:
        raise InputError(f"{what}; allowed: gains that meet them, or accept_violations=True "
                         f"(CLI: --accept-violations) to export these anyway")
    warnings.warn(f"{what}; exported anyway", ConstraintsWarning, stacklevel=2)


def exported_law(controller: str, gains: GainSet | str = "paper",
                 params: Params | None = None) -> Law:
    """The law of ``controller`` with ``gains`` and the design model ``params``."""
    params = params or Params()
    gain_set = load_gains(gains) if isinstance(gains, str) else gains
    g, d = gain_set.vector(controller, params), pack_design(params)
    bad = [i for i, v in enumerate(np.concatenate([g, d])) if not np.isfinite(v)]
    if bad:
        raise InputError("the design model has non-finite values; check --params")
    return lower(controller, g, d, params.simulation.sample_time, gain_set.name)


def parameter_digest(law: Law) -> str:
    """SHA-256 (16 hex digits) of the sample time and every exported parameter's value (the
    gains and the design constants)."""
    values = ",".join(f"{f.name}={f.value!r}" for f in law.params)
    return hashlib.sha256(f"{law.sample_time!r},{values}".encode()).hexdigest()[:16]


def header(law: Law, target: str, design: str, verified: str | None = None) -> list[str]:
    """The comment lines each exported file starts with (no date: the same inputs give the
    same bytes). ``verified`` says what the export was verified on (:func:`write_checked`);
    without it the header says that it was not."""
    if verified is None:
        check = ("Printed from the compiled reference law; not verified at export (written "
                 "with --no-verify): docs/deployment.md sec. 2 says how to verify it.")
    else:
        check = ("Printed from the compiled reference law and verified at export against it, "
                 f"bit for bit per sample (command, fault code, RBF nodes): {verified}, with "
                 "the parameters above.")
    return [f"{block_name(law.controller)}: the {law.controller.upper()} of one cylinder, "
            f"generated by dtaas {__version__} (dtaas export {target}).",
            f"Gains '{law.gains}'; design model: {design}; sample time "
            f"{law.sample_time:g} s; parameter digest {parameter_digest(law)}.",
            check, "Do not edit: change the block's parameters, or regenerate."]


@dataclass(frozen=True)
class Export:
    """What :func:`write_checked` wrote and checked."""
    files: list[Path]
    price: Price | None           # the worst case on the CPU asked for (None: not priced)
    sequence: Sequence | None     # what the export was verified on (None: --no-verify)
    verified: str | None          # the header's words for it
    bench: dict | None            # the PLC test bench's outputs, run by st_runner


def write_export(target: str, controller: str, gains: GainSet | str = "paper",
                 params: Params | None = None, out: Path = Path("export"),
                 dialect: str = "iec", design: str = "nominal",
                 accept_violations: bool = False, **checks) -> list[Path]:
    """Write ``target`` (``plc``, ``c`` or ``fmu``) of ``controller`` into the folder ``out``
    (which must exist) and return the files written: :func:`write_checked` (``checks`` are
    its ``verify``, ``cpu``, ``cycle_share`` and ``over_budget``)."""
    return write_checked(target, controller, gains, params, out, dialect, design,
                         accept_violations, **checks).files


def write_checked(target: str, controller: str, gains: GainSet | str = "paper",
                  params: Params | None = None, out: Path = Path("export"),
                  dialect: str = "iec", design: str = "nominal",
                  accept_violations: bool = False, verify: bool = True,
                  cpu: str | None = None, cycle_share: float = DEFAULT_SHARE,
                  over_budget: bool = False, progress=None) -> Export:
    """Write ``target`` of ``controller`` into the existing folder ``out``, checked first:

    - a gain file marked as missing the tuning's constraints is refused unless
      ``accept_violations`` (:func:`check_gain_file`);
    - the worst-case update is priced on the S7-1500 CPU ``cpu`` (for ``plc`` by default the
      1511, for ``c`` and ``fmu`` only if ``cpu`` is given) and an export whose two
      cylinders' updates take more than ``cycle_share`` of the cycle is refused (one-line
      InputError) unless ``over_budget`` (then :class:`OverBudgetWarning`);
    - with ``verify`` (the default) the exported code runs against the reference law on the
      sequence :data:`SEQUENCE` (:mod:`dtaas.export.check`) and a PLC export's test bench
      runs to its end in :mod:`.st_runner`; a difference raises :class:`VerificationError`.

    Nothing is written into ``out`` unless every check passed (the FMU is built in a
    temporary folder inside it and moved into place). ``progress`` (a function of one line)
    is told when the simulator is compiled for the recording."""
    if target not in TARGETS:
        raise InputError(f"unknown export target {target!r}; allowed: {', '.join(TARGETS)}")
    if dialect not in DIALECTS:
        raise InputError(f"unknown dialect {dialect!r}; allowed: {', '.join(DIALECTS)}")
    law = exported_law(controller, gains, params)        # a bad gain file: one line here
    check_gain_file(gains, controller, accept_violations)
    params = params or Params()
    gain_set = load_gains(gains) if isinstance(gains, str) else gains
    out = Path(out)
    if not out.is_dir():
        raise InputError(f"{out}: not an existing folder to write the export into")
    cpu = cpu if cpu is not None else (DEFAULT_CPU if target == "plc" else None)
    suffix = ".st" if dialect == "iec" else ".scl"
    price = None
    if cpu is not None:           # priced first: a refusal needs no recorded sequence
        unverified = header(law, target, design)        # the same code, other comments
        iec = _texts(law, "plc", dialect, unverified, params)[1]
        price = _price(law, iec, controller, params, cpu, cycle_share)
        check_price(price, over_budget)
    form = dialect if target == "plc" else target
    if progress is not None and (verify or target == "plc"):
        from .._numba_cache import loop_is_compiled
        if not loop_is_compiled():
            progress("compiling the simulator once for this installation (20-30 s) ...")
    sequence = export_sequence(controller, gain_set, params) if verify else None
    verified = f"{FORMS[form]} on {sequence.describe()}" if verify else None
    lines = header(law, target, design, verified)
    files, iec = _texts(law, target, dialect, lines, params)
    bench = None
    if target == "plc":
        if verify:
            from .check import verify_st
            verify_st(sequence, iec, controller, f"{controller}{suffix}",
                      f"the exported {'SCL' if dialect == 'scl' else 'Structured Text'}")
        from .scl import to_iec, to_scl
        from .testbench import task_text, testbench_text
        bench_rec = _bench_recording(sequence, controller, gain_set, params)
        bench_iec = testbench_text(law, bench_rec, lines)
        bench_text = bench_iec if dialect == "iec" else to_scl(bench_iec,
                                                               (block_name(controller),))
        if verify:
            bench = _run_bench(iec, bench_text if dialect == "iec" else to_iec(bench_text),
                               controller, suffix)
        files[f"{controller}-testbench{suffix}"] = bench_text + "\n" + task_text(law, dialect)
    elif target == "c" and verify:
        from .check import verify_c
        verify_c(sequence, law, files[f"{prefix(controller)}.h"],
                 files[f"{prefix(controller)}.c"])
    if target == "fmu":
        written = [_write_fmu(law, lines, out, sequence)]
    else:
        written = []
        for name, text in files.items():
            path = out / name
            path.write_text(text, encoding="utf-8")
            written.append(path)
    return Export(written, price, sequence, verified, bench)


def _texts(law: Law, target: str, dialect: str, lines: list[str],
           params: Params) -> tuple[dict[str, str], str | None]:
    """The files of a ``plc`` or ``c`` export by name (none for ``fmu``), and the plain
    IEC text the PLC block is priced and verified on (for ``scl`` the file mapped back)."""
    controller = law.controller
    if target == "plc":
        from .plc_example import example_text, task_text
        from .scl import to_iec, to_scl
        iec = structured_text(law, lines)
        text, example = iec, example_text(law, params)
        if dialect == "scl":
            text, example = to_scl(iec), to_scl(example, (block_name(controller),))
            iec = to_iec(text)
        example += "\n" + task_text(law, dialect)
        suffix = ".st" if dialect == "iec" else ".scl"
        return {f"{controller}{suffix}": text, f"{controller}-example{suffix}": example}, iec
    if target == "c":
        return {f"{prefix(controller)}.h": header_text(law, lines),
                f"{prefix(controller)}.c": source_text(law, lines)}, None
    return {}, None


def _price(law: Law, iec: str, controller: str, params: Params, cpu: str,
           share: float) -> Price:
    from .st_runner import StProgram
    return price_law(law, StProgram.parse(iec, f"{controller}.st"), params, cpu, share)


def _bench_recording(sequence: Sequence | None, controller: str, gains: GainSet,
                     params: Params):
    from .testbench import bench_recording
    return bench_recording(sequence or export_sequence(controller, gains, params),
                           controller, gains, params)


def _run_bench(iec: str, bench_iec: str, controller: str, suffix: str) -> dict:
    """The test bench run to its end by st_runner; anything but a pass with 0 V difference
    raises :class:`VerificationError`."""
    from .testbench import run_testbench
    names = (f"{controller}{suffix}", f"{controller}-testbench{suffix}")
    result = run_testbench(iec, bench_iec, controller, names)
    if not (result["passed"] and result["max_command_difference"] == 0.0):
        raise VerificationError(
            f"verification failed: the test bench {names[1]} reports, run by st_runner on "
            f"{names[0]}: passed {result['passed']}, first bad sample "
            f"{result['first_bad_sample']}, largest command difference "
            f"{result['max_command_difference']!r} V, {result['fault_mismatches']} fault and "
            f"{result['node_mismatches']} node mismatches; nothing written (a defect of "
            "dtaas: please report this line)")
    return result


def _write_fmu(law: Law, lines: list[str], out: Path, sequence: Sequence | None) -> Path:
    """Build the FMU in a temporary folder inside ``out``, verify its binary on
    ``sequence`` (unless None), and move it into ``out``."""
    from .check import verify_fmu
    from .fmu import FmuParameter, build_fmu, write_fmu_sources
    parameters = [FmuParameter("sample_time", law.sample_time, "s", "the task's cycle")]
    parameters += [FmuParameter(f.name, f.value, f.unit, f.doc) for f in law.params]
    stage = Path(tempfile.mkdtemp(prefix=".partial-fmu-", dir=out))
    try:
        source = write_fmu_sources(stage, law.controller, header_text(law, lines),
                                   source_text(law, lines), parameters, " ".join(lines))
        fmu = build_fmu(source)
        if sequence is not None:
            verify_fmu(sequence, fmu)
        target = out / fmu.name
        os.replace(fmu, target)
        return target
    finally:
        shutil.rmtree(stage, ignore_errors=True)
