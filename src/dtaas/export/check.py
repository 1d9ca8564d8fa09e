"""Verification at export: before the files say "verified", the exported code itself runs
against the reference law on a recorded sequence made with the export's own gains and
design model, and must give the same bits, sample by sample (docs/deployment.md sec. 2).

The sequence (:func:`export_sequence`, named :data:`SEQUENCE`): ``step-disturbance`` closed
loop on the design model (both cylinders); its front cylinder's inputs with one stretch of
each bad sample the guard must catch written in (:func:`~dtaas.export.verify.with_bad_samples`);
the front cylinders of ``fault-sensor-stuck`` (a frozen sensor, fault code 3) and
``fault-valve-stuck`` (a tracking error that stays, code 5); for the ASMC a sweep of the
tracking error that grows and merges RBF nodes (:func:`rbf_sweep_inputs`). What each form
runs: the PLC text by :mod:`dtaas.export.st_runner` (an ``.scl`` mapped back to IEC by
:func:`dtaas.export.scl.to_iec`), the C compiled and called through ctypes, the FMU's
binary stepped with FMPy. A difference raises :class:`VerificationError` (``dtaas export``:
exit code 6, nothing written).
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..control.gains import GainSet
from ..errors import InputError
from ..params import Params
from .lower import Law
from .verify import (C_FLAGS, Comparison, CStepper, FmuStepper, Recording, Stepper, StStepper,
                     build_c_library, compare, record, replayed, with_bad_samples)

SEQUENCE = "export-check"
# what was run, by form, as the header says it
FORMS = {"iec": "the .st text executed by dtaas.export.st_runner (LREAL as IEEE double)",
         "scl": "the .scl text mapped back to IEC (dtaas.export.scl.to_iec) and executed by "
                "dtaas.export.st_runner (LREAL as IEEE double)",
         "c": f"the C compiled (gcc {' '.join(C_FLAGS)}) and called through ctypes",
         "fmu": "the FMU's own binary stepped with FMPy"}


class VerificationError(RuntimeError):
    """An exported form computes other bits than the reference law: a defect of dtaas, not
    of the user's input (``dtaas export``: exit code 6, nothing written)."""


@dataclass(frozen=True)
class Sequence:
    """The recordings an export is verified on, and what they reach."""
    recordings: tuple[Recording, ...]

    @property
    def samples(self) -> int:
        return sum(len(r.command) for r in self.recordings)

    @property
    def digest(self) -> str:
        """SHA-256 (16 hex digits) of every recording's inputs and reference outputs."""
        h = hashlib.sha256()
        for r in self.recordings:
            h.update(r.name.encode())
            for a in (r.inputs, r.command, r.fault_code.astype(np.int64),
                      r.nodes.astype(np.int64)):
                h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:16]

    def reached(self) -> str:
        """``fault codes 0-5, up to 19 RBF nodes, 37 merges``."""
        codes = sorted(set(np.concatenate([r.fault_code for r in self.recordings]).tolist()))
        text = "fault codes " + (f"{codes[0]}-{codes[-1]}" if codes == list(
            range(codes[0], codes[-1] + 1)) and len(codes) > 2 else ", ".join(map(str, codes)))
        nodes = max(int(r.nodes.max()) for r in self.recordings)
        if nodes:
            merges = sum(int((np.diff(r.nodes) < 0).sum()) for r in self.recordings)
            text += f", up to {nodes} RBF nodes, {merges} merges"
        return text

    def describe(self) -> str:
        """One sentence for the exported files' headers."""
        parts = ", ".join(r.name.removeprefix(f"{SEQUENCE}/") for r in self.recordings)
        return (f"the sequence '{SEQUENCE}', {self.samples:,} samples ({parts}; "
                f"{self.reached()}; sequence digest {self.digest})")


def rbf_sweep_inputs(params: Params) -> np.ndarray:
    """Tracking errors swept over +-40 mm and back around mid-stroke (the ASMC's network
    grows), then held at random points between centres (the nearest centre moves there, and
    nodes merge where the gains let them); pressures at 32 % and 28 % of the sensor range.
    On the nominal plant, tests/test_export.py's sweep."""
    rng = np.random.default_rng(3)
    e = np.concatenate([np.linspace(-0.04, 0.04, 2000), np.linspace(0.04, -0.04, 2000),
                        np.repeat(rng.uniform(-0.04, 0.04, 12), 1000)])
    mid, p = 0.5 * params.cylinder.stroke, params.sensors.pressure_range
    x = np.zeros((len(e), 5))
    x[:, 0], x[:, 1], x[:, 2], x[:, 3] = mid + e, 0.32 * p + 1e3 * (np.arange(len(e)) % 7), \
        0.28 * p, mid
    return x


def export_sequence(controller: str, gains: GainSet | str, params: Params) -> Sequence:
    """The recordings of :data:`SEQUENCE` for ``controller`` with ``gains`` on the design
    model ``params`` (module docstring): about 61 000 samples, 77 000 for the ASMC."""
    def named(rec: Recording, name: str) -> Recording:
        return dataclasses.replace(rec, name=f"{SEQUENCE}/{name}")

    front, rear = record("step-disturbance", controller, gains, params)
    recs = [named(front, "step-disturbance/front"), named(rear, "step-disturbance/rear"),
            named(replayed("", with_bad_samples(front, params), controller, gains, params),
                  "bad-samples")]
    for scenario in ("fault-sensor-stuck", "fault-valve-stuck"):
        recs.append(named(record(scenario, controller, gains, params)[0],
                          f"{scenario}/front"))
    if controller == "asmc":
        recs.append(named(replayed("", rbf_sweep_inputs(params), controller, gains, params),
                          "rbf-sweep"))
    return Sequence(tuple(recs))


def mismatch_text(c: Comparison, form: str) -> str:
    """One line naming the first bad sample, the sequence and the difference."""
    (u, code, nodes), (u_ref, code_ref, nodes_ref) = c.got, c.expected
    return (f"verification failed: {form} differs from the reference law in {c.name}, "
            f"sample {c.first_bad_sample} of {c.samples}: command {u!r} V, reference "
            f"{u_ref!r} V (difference {abs(u - u_ref):.3g} V), fault code {code} vs "
            f"{code_ref}, RBF nodes {nodes} vs {nodes_ref}; nothing written (a defect of "
            f"dtaas: please report this line)")


def verify(sequence: Sequence, stepper: Stepper, form: str) -> None:
    """Every recording of ``sequence`` through ``stepper``; the first mismatch raises
    :class:`VerificationError`."""
    for rec in sequence.recordings:
        c = compare(rec, stepper)
        if not c.ok:
            raise VerificationError(mismatch_text(c, form))


def verify_st(sequence: Sequence, text: str, controller: str, name: str,
              form: str = "the exported Structured Text") -> None:
    """The plain IEC ``text`` (an ``.scl`` after :func:`~dtaas.export.scl.to_iec`)."""
    try:
        stepper = StStepper(text, controller, name=name)
    except InputError as err:
        if "needs blark" not in str(err):
            raise
        raise InputError(f"verifying the PLC export: {err} (or --no-verify to write it "
                         "unverified)") from None
    verify(sequence, stepper, form)


def verify_c(sequence: Sequence, law: Law, header: str, source: str) -> None:
    """The C texts ``dtaas_<controller>.h/.c``, compiled in a temporary folder."""
    from .c import prefix
    with tempfile.TemporaryDirectory(prefix="dtaas-verify-", ignore_cleanup_errors=True) as tmp:
        (Path(tmp) / f"{prefix(law.controller)}.h").write_text(header, encoding="utf-8")
        (Path(tmp) / f"{prefix(law.controller)}.c").write_text(source, encoding="utf-8")
        try:
            library = build_c_library(Path(tmp), law.controller)
        except InputError as err:
            raise InputError(f"verifying the C export: {err} (or --no-verify to write it "
                             "unverified)") from None
        verify(sequence, CStepper(library, law), "the exported C")


def verify_fmu(sequence: Sequence, fmu: Path) -> None:
    """The built FMU, instantiated once with FMPy (its extracted copy removed after)."""
    stepper = FmuStepper(fmu)
    try:
        verify(sequence, stepper, "the exported FMU")
    finally:
        stepper.close()
        unzipped = getattr(stepper.slave, "unzipDirectory", None)
        if unzipped:
            shutil.rmtree(unzipped, ignore_errors=True)
