"""Sample-by-sample verification of an exported controller against the reference law.

A :class:`Recording` holds what one cylinder's controller saw and did in a closed-loop run
of the built-in plant (measurements, references, commands, fault codes, RBF node counts).
Any exported form, wrapped as a :class:`Stepper`, is fed the same inputs; :func:`compare`
says where it differs.

    rec = record("step-disturbance", "asmc", "tuned")[0]        # front cylinder
    report = compare(rec, CStepper(build_c_library(out_dir, "asmc")))
"""

from __future__ import annotations

import ctypes
import hashlib
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from ..control.controller import Controller, Measurement, Reference
from ..errors import InputError
from ..params import Params
from ..scenario import load_scenario
from ..simulate import simulate
from .lower import Field, Law

TOLERANCE = 0.0      # V: the largest command difference accepted per sample (the same bits)


@dataclass(frozen=True)
class Recording:
    """One cylinder's controller inputs and reference outputs, per sample (SI)."""
    name: str
    inputs: np.ndarray      # (N, 5): position, pressure_cap, pressure_rod, position_ref, velocity_ref
    command: np.ndarray     # (N,) V
    fault_code: np.ndarray  # (N,) int
    nodes: np.ndarray       # (N,) int


class Stepper(Protocol):
    """An implementation of one controller, sample by sample."""

    def reset(self) -> None: ...

    def step(self, inputs: np.ndarray) -> tuple[float, int, int]:
        """(position, pressure_cap, pressure_rod, position_ref, velocity_ref) -> (command [V],
        fault code, RBF nodes)."""


def record(scenario: str, controller: str, gains: str = "paper",
           params: Params | None = None) -> tuple[Recording, Recording]:
    """Run ``scenario`` closed loop on the built-in plant (with its sensor noise and faults)
    by :func:`dtaas.simulate.simulate` and return the front and rear controllers'
    recordings: what each controller measured and was given, and what it commanded (the
    command of sample k is applied over the next sample with the computation delay, so a
    run of N samples records N - 1 of them)."""
    params = params or Params()
    r = simulate(load_scenario(scenario, params), controller, params=params, gains=gains)
    n = len(r.t) - 1 if params.sensors.computation_delay else len(r.t)
    command = r.u[1:] if params.sensors.computation_delay else r.u
    out = []
    for i, side in enumerate(("front", "rear")):
        inputs = np.column_stack([r.x_meas[:n, i], r.p1_meas[:n, i], r.p2_meas[:n, i],
                                  r.x_ref[:n, i], r.v_ref[:n, i]])
        out.append(Recording(f"{scenario}/{controller}/{gains}/{side}", inputs,
                             command[:n, i].copy(), r.fault[:n, i].astype(int),
                             r.nodes[:n, i].astype(int)))
    return out[0], out[1]


def replayed(name: str, inputs: np.ndarray, controller: str, gains: str = "paper",
             params: Params | None = None) -> Recording:
    """A recording of the reference law on given ``inputs`` (N, 5), e.g. a recorded run with
    bad samples written into it to reach every path of the guard."""
    ref = ReferenceStepper(controller, gains, params)
    ref.reset()
    out = np.array([ref.step(x) for x in inputs])
    return Recording(name, np.asarray(inputs, dtype=float), out[:, 0], out[:, 1].astype(int),
                     out[:, 2].astype(int))


def with_bad_samples(rec: Recording, params: Params | None = None) -> np.ndarray:
    """``rec``'s inputs with, from sample 2000 on, one stretch of each kind the guard must
    catch: a pressure beyond the sensor range, a reference beyond the stroke, a NaN position,
    an infinite reference velocity, a negative pressure reading."""
    params = params or Params()
    x = rec.inputs.copy()
    p_max, stroke = params.sensors.pressure_range, params.cylinder.stroke
    for k, (column, value) in enumerate([(1, 1.05 * p_max), (3, stroke + 0.05), (0, np.nan),
                                         (4, np.inf), (2, -0.05 * p_max)]):
        start = 2000 + 700 * k
        x[start:start + 40, column] = value
    return x


@dataclass(frozen=True)
class Comparison:
    """Where an implementation departs from a recording."""
    name: str
    samples: int
    max_command_difference: float          # V
    fault_mismatches: int
    node_mismatches: int
    first_bad_sample: int | None
    got: tuple[float, int, int] | None = None        # (command, fault code, nodes) there
    expected: tuple[float, int, int] | None = None   # the recording's

    @property
    def ok(self) -> bool:
        return self.first_bad_sample is None


def compare(rec: Recording, stepper: Stepper, limit: int | None = None) -> Comparison:
    """Feed ``rec``'s inputs (the first ``limit`` samples) to ``stepper`` and compare."""
    n = len(rec.command) if limit is None else min(limit, len(rec.command))
    stepper.reset()
    got = np.empty(n)
    codes = np.empty(n, dtype=int)
    nodes = np.empty(n, dtype=int)
    for k in range(n):
        got[k], codes[k], nodes[k] = stepper.step(rec.inputs[k])
    diff = np.abs(got - rec.command[:n])
    bad = (diff > TOLERANCE) | (codes != rec.fault_code[:n]) | (nodes != rec.nodes[:n])
    bad |= ~np.isfinite(got)
    first = int(np.argmax(bad)) if bad.any() else None
    at = None if first is None else (
        (float(got[first]), int(codes[first]), int(nodes[first])),
        (float(rec.command[first]), int(rec.fault_code[first]), int(rec.nodes[first])))
    return Comparison(rec.name, n, float(np.nanmax(diff)) if n and not np.isnan(diff).all()
                      else (float("nan") if n else 0.0),
                      int((codes != rec.fault_code[:n]).sum()),
                      int((nodes != rec.nodes[:n]).sum()), first, *(at or (None, None)))


class ReferenceStepper:
    """The reference law itself (:class:`~dtaas.control.controller.Controller`)."""

    def __init__(self, controller: str, gains: str = "paper",
                 params: Params | None = None) -> None:
        self.c = Controller(controller, gains, params)

    def reset(self) -> None:
        self.c.reset()

    def step(self, x) -> tuple[float, int, int]:
        u = self.c.update(Measurement(x[0], x[1], x[2]), Reference(x[3], x[4]))
        d = self.c.diagnostics
        return u, d.fault_code, d.nodes


# --- the C export through ctypes -----------------------------------------------------------
C_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off")   # no fused multiply-adds: the same bits


def build_c_library(directory: Path, controller: str) -> Path:
    """Compile ``dtaas_<controller>.c`` in ``directory`` into a shared library (gcc or cc,
    ``-std=c99 -O2``, no contraction into fused multiply-adds)."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise InputError("no C compiler found (gcc or cc); install one, e.g. apt install gcc")
    src = Path(directory) / f"dtaas_{controller}.c"
    # named by content: a process cannot load two libraries from one path (dlopen caches it)
    digest = hashlib.sha256(src.read_bytes()).hexdigest()[:12]
    lib = Path(directory) / f"libdtaas_{controller}-{digest}.so"
    cmd = [cc, *C_FLAGS, "-fPIC", "-shared", "-o", str(lib), str(src), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        raise InputError(f"{cc} failed on {src.name}: {done.stderr.strip().splitlines()[0]}")
    return lib


def _structure(name: str, fields) -> type[ctypes.Structure]:
    return type(name, (ctypes.Structure,), {"_fields_": [
        (f.name, ctypes.c_double * f.size if f.size else ctypes.c_double) for f in fields]})


class CStepper:
    """The exported C, loaded with ctypes; ``law`` gives the records' layout."""

    def __init__(self, library: Path, law: Law) -> None:
        px = f"dtaas_{law.controller}"
        self.lib = ctypes.CDLL(str(library))
        self.State = _structure("State", law.state)
        Params_ = _structure("Params", [Field("sample_time"), *law.params])
        self.Measurement = type("Measurement", (ctypes.Structure,), {"_fields_": [
            (n, ctypes.c_double) for n in ("position", "pressure_cap", "pressure_rod")]})
        self.Reference = type("Reference", (ctypes.Structure,), {"_fields_": [
            (n, ctypes.c_double) for n in ("position", "velocity")]})
        self.params = Params_.in_dll(self.lib, f"{px}_defaults")
        self.state = self.State()
        self._step = getattr(self.lib, f"{px}_step")
        self._step.restype = ctypes.c_double
        self._step.argtypes = [ctypes.POINTER(self.State), ctypes.POINTER(Params_),
                               self.Measurement, self.Reference]
        self._reset = getattr(self.lib, f"{px}_reset")
        self._reset.argtypes = [ctypes.POINTER(self.State)]
        self._sp, self._pp = ctypes.byref(self.state), ctypes.byref(self.params)

    def reset(self) -> None:
        self._reset(self._sp)

    def step(self, x) -> tuple[float, int, int]:
        u = self._step(self._sp, self._pp, self.Measurement(x[0], x[1], x[2]),
                       self.Reference(x[3], x[4]))
        return u, int(self.state.fault_code), int(self.state.nodes)


# --- the Structured Text, executed from blark's parse tree ---------------------------------
class StStepper:
    """The exported ``.st`` text, parsed with blark and run by :mod:`.st_runner`."""

    def __init__(self, text: str, controller: str, count_ops: bool = False,
                 name: str | None = None) -> None:
        from .st import block_name
        from .st_runner import StProgram
        self.program = StProgram.parse(text, name or f"{controller}.st")
        self.block, self.count_ops = block_name(controller), count_ops
        self.instance = None

    def reset(self) -> None:
        self.instance = self.program.block(self.block, count_ops=self.count_ops)

    def step(self, x) -> tuple[float, int, int]:
        i = self.instance
        i(position=x[0], pressure_cap=x[1], pressure_rod=x[2], position_ref=x[3],
          velocity_ref=x[4], reset=False)
        return i["command"], i["fault_code"], int(i["st.nodes"])


# --- the FMU, stepped with FMPy -------------------------------------------------------------
class FmuStepper:
    """The exported FMU, instantiated once with FMPy and stepped at its sample time."""

    INPUTS = ("position", "pressure_cap", "pressure_rod", "position_ref", "velocity_ref")

    def __init__(self, path: Path) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        md = read_model_description(str(path))
        refs = {v.name: v.valueReference for v in md.modelVariables}
        self._in = [refs[n] for n in self.INPUTS]
        self._reset_ref = [refs["reset"]]
        self._out_real, self._out_int = [refs["command"]], [refs["fault_code"], refs["nodes"]]
        self.h = float(next(v.start for v in md.modelVariables if v.name == "sample_time"))
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName="verify")
        self.slave.instantiate()
        self.t = 0.0
        self._started = False

    def reset(self) -> None:
        s = self.slave
        if self._started:
            s.reset()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        self._started, self.t = True, 0.0

    def step(self, x) -> tuple[float, int, int]:
        s = self.slave
        s.setReal(self._in, list(map(float, x)))
        s.doStep(currentCommunicationPoint=self.t, communicationStepSize=self.h)
        self.t += self.h
        code, nodes = s.getInteger(self._out_int)
        return s.getReal(self._out_real)[0], code, nodes

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


class AsController:
    """A :class:`Stepper` behind the ``Controller`` interface of :mod:`dtaas.interface`
    (``reset()``, ``update(measurement, reference)``), to close the loop with an export."""

    def __init__(self, stepper: Stepper) -> None:
        self.stepper = stepper

    def reset(self) -> None:
        self.stepper.reset()

    def update(self, m: Measurement, r: Reference) -> float:
        return self.stepper.step((m.position, m.pressure_cap, m.pressure_rod, r.position,
                                  r.velocity))[0]
