"""A plant from another tool: an FMI 2.0 co-simulation FMU of the hydraulics (Amesim,
Simulink, ...) behind :class:`dtaas.interface.Plant`, stepped with FMPy at the sample time.

A TOML map (docs/fmu-plant.md) names, per cylinder, the FMU's valve command input, its rod
position and chamber pressure outputs, optionally a start-position parameter, each with an
optional unit conversion ``SI = scale * FMU value + offset``, and optional start values of
other FMU parameters. The FMU's outputs are the model's true signals; the built-in sensor
model (``params.sensors``, with the scenario's injected sensor faults) measures them, as on
the built-in plant.
"""

from __future__ import annotations

import contextlib
import difflib
import math
import shutil
import tempfile
import tomllib
import warnings
from pathlib import Path

import numpy as np

from ..control.controller import Measurement
from ..errors import InputError
from ..interface import SensorModel, state_signals
from ..params import Params, PlausibilityWarning
from .layout import CYLINDERS, DISTURBANCE_CHANNELS, N_CYL_STATE, N_STATE, P1, P2, X

# map key of a cylinder -> (FMU causality, SI unit, meaning); start_position is optional
SIGNALS = {
    "command": ("input", "V", "valve command"),
    "position": ("output", "m", "rod position"),
    "pressure_cap": ("output", "Pa", "cap-side chamber pressure (gauge)"),
    "pressure_rod": ("output", "Pa", "rod-side chamber pressure (gauge)"),
    "start_position": ("parameter", "m", "rod position at the start, set before the FMU's "
                                         "initialisation"),
}
OPTIONAL = {"start_position"}
OUTPUT_STATES = {"position": X, "pressure_cap": P1, "pressure_rod": P2}
ENTRY_KEYS = {"name", "scale", "offset"}
PLANT_CHANNELS = [i for name, (i, _, _) in DISTURBANCE_CHANNELS.items()
                  if not name.startswith("sensor_")]
EXTRA = "pip install 'dtaas[export]'"


class FmuPlantWarning(PlausibilityWarning):
    """A plant FMU that may not do what the run assumes; the run goes on (the command line
    prints it as one line ``dtaas: warning: ...``)."""


def _fmpy():
    try:
        import fmpy
        import fmpy.fmi2  # noqa: F401
    except ImportError:
        raise InputError(f"--plant needs FMPy, which is not installed: {EXTRA}") from None
    return fmpy


def map_path(fmu: Path, plant_map: Path | None) -> Path:
    """The map file: ``plant_map``, else ``FILE.toml`` beside ``FILE.fmu``."""
    path = Path(plant_map) if plant_map is not None else Path(fmu).with_suffix(".toml")
    if not path.is_file():
        raise InputError(f"--plant-map {path}: no such file" if plant_map is not None else
                         f"--plant {fmu}: no map file {path} beside it; write one "
                         f"(docs/fmu-plant.md) or give --plant-map MAP.toml")
    return path


def _model_description(path: Path):
    fmpy = _fmpy()
    if not path.is_file():
        raise InputError(f"--plant {path}: no such file")
    try:
        md = fmpy.read_model_description(str(path))
        platforms = fmpy.supported_platforms(str(path))
    except Exception as err:   # a zip without modelDescription.xml, bad XML, not a zip
        lines = str(err).splitlines() or [type(err).__name__]
        raise InputError(f"--plant {path}: not an FMU (a zip archive with a valid "
                         f"modelDescription.xml): {' '.join(lines[:2])}") from None
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        kind = "co-simulation" if md.coSimulation is not None else "model exchange only"
        raise InputError(f"--plant {path}: FMI {md.fmiVersion} {kind}; allowed: an FMI 2.0 "
                         f"co-simulation FMU")
    if fmpy.platform not in platforms:
        raise InputError(f"--plant {path}: no binary for this platform ({fmpy.platform}; "
                         f"it has: {', '.join(platforms) or 'none'}); export it for "
                         f"{fmpy.platform}")
    return md


def _number(where: str, value, default: float) -> float:
    value = default if value is None else value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value):
        raise InputError(f"{where}: {value!r} is not a finite number")
    return float(value)


class FmuPlant:
    """The FMU ``fmu`` as a :class:`~dtaas.interface.Plant`, mapped by ``plant_map`` (None:
    ``FILE.toml`` beside ``FILE.fmu``). ``params`` gives the sample time and the sensor
    model; ``seed`` (None: ``params.simulation.seed``) and ``n_samples`` the sensor noise,
    as for :class:`~dtaas.interface.HydraulicPlant`. Use it in a ``with`` block (or call
    :meth:`close`): the FMU is extracted and instantiated at the first :meth:`reset`."""

    def __init__(self, fmu: str | Path, plant_map: str | Path | None = None,
                 params: Params | None = None, seed: int | None = None,
                 n_samples: int = 0) -> None:
        self.path = Path(fmu)
        self.model = _model_description(self.path)
        from fmpy.fmi1 import FMICallException   # an FMU call that returned an error status
        self._fmi_error = FMICallException
        self.map_path = map_path(self.path, plant_map)
        self.files = (self.path, self.map_path)
        self.params = params or Params()
        self.sample_time = self.params.simulation.sample_time
        self.sensors = SensorModel(self.params, seed, n_samples)
        self.seed = self.sensors.seed
        self._variables = {v.name: v for v in self.model.modelVariables}
        self._read_map()
        self._slave = None
        self._folder: str | None = None
        self._state = np.full(N_STATE, np.nan)
        self._k = 0
        self._warned: set[str] = set()

    # --- the map ------------------------------------------------------------------------
    def _read_map(self) -> None:
        where = f"--plant-map {self.map_path}"
        try:
            data = tomllib.loads(self.map_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
            raise InputError(f"{where}: cannot be read as TOML ({err})") from None
        allowed = (*CYLINDERS, "parameters")
        unknown = [k for k in data if k not in allowed]
        missing = [c for c in CYLINDERS if c not in data]
        if unknown or missing:
            what = f"unknown table [{unknown[0]}]" if unknown else f"no table [{missing[0]}]"
            raise InputError(f"{where}: {what}; allowed: [front], [rear] (required), "
                             f"[parameters]")
        self._signals = {cyl: self._cylinder(where, cyl, data[cyl]) for cyl in CYLINDERS}
        params = data.get("parameters", {})
        if not isinstance(params, dict):
            raise InputError(f"{where}: parameters must be a table of FMU parameter = value")
        self._parameters = [(self._variable(f"{where}: [parameters] {name!r}", name,
                                            "parameter"), value)
                            for name, value in params.items()]
        for var, value in self._parameters:
            self._check_value(f"{where}: [parameters] {var.name!r}", var, value)
        self._outputs = [(cyl, key) for cyl in CYLINDERS for key in OUTPUT_STATES]
        out = [self._signals[c][k] for c, k in self._outputs]
        self._out_vrs = [var.valueReference for var, _, _ in out]
        self._out_scale = np.array([s for _, s, _ in out])
        self._out_offset = np.array([o for _, _, o in out])
        self._out_index = [CYLINDERS.index(c) * N_CYL_STATE + OUTPUT_STATES[k]
                           for c, k in self._outputs]
        cmd = [self._signals[c]["command"] for c in CYLINDERS]
        self._in_vrs = [var.valueReference for var, _, _ in cmd]
        self._in_scale = np.array([s for _, s, _ in cmd])
        self._in_offset = np.array([o for _, _, o in cmd])

    def _cylinder(self, where: str, cyl: str, table) -> dict:
        if not isinstance(table, dict):
            raise InputError(f"{where}: [{cyl}] must be a table")
        keys = ", ".join(f"{k} ({u}{', optional' if k in OPTIONAL else ''})"
                         for k, (_, u, _) in SIGNALS.items())
        unknown = [k for k in table if k not in SIGNALS]
        missing = [k for k in SIGNALS if k not in table and k not in OPTIONAL]
        if unknown or missing:
            what = f"unknown key {unknown[0]!r}" if unknown else f"no key {missing[0]!r}"
            raise InputError(f"{where}: [{cyl}] {what}; allowed: {keys}")
        return {key: self._entry(f"{where}: [{cyl}] {key}", key, entry)
                for key, entry in table.items()}

    def _entry(self, where: str, key: str, entry) -> tuple:
        """(variable, scale, offset) of one mapped signal: a name or {name, scale, offset}."""
        if isinstance(entry, str):
            entry = {"name": entry}
        if not isinstance(entry, dict) or "name" not in entry or set(entry) - ENTRY_KEYS:
            raise InputError(f"{where}: {entry!r}; allowed: an FMU variable name, or "
                             f"{{ name = \"...\", scale = 1.0, offset = 0.0 }} "
                             f"(SI = scale * FMU value + offset)")
        scale = _number(f"{where} scale", entry.get("scale"), 1.0)
        if scale == 0.0:
            raise InputError(f"{where} scale: 0; allowed: a non-zero number "
                             f"(SI = scale * FMU value + offset)")
        var = self._variable(where, entry["name"], SIGNALS[key][0])
        if var.type != "Real":
            raise InputError(f"{where}: {var.name!r} is of type {var.type}; allowed: Real")
        return var, scale, _number(f"{where} offset", entry.get("offset"), 0.0)

    def _variable(self, where: str, name, causality: str):
        var = self._variables.get(name) if isinstance(name, str) else None
        if var is None:
            close = difflib.get_close_matches(str(name), list(self._variables), n=4, cutoff=0.6)
            hint = (f"close names: {', '.join(repr(c) for c in close)}" if close else
                    f"no close name among its {len(self._variables)} variables")
            raise InputError(f"{where}: {name!r} is not a variable of {self.path.name} "
                             f"({hint})")
        if var.causality != causality or var.variability == "constant":
            raise InputError(f"{where}: {name!r} has causality {var.causality} (variability "
                             f"{var.variability}); allowed: a non-constant {causality}")
        return var

    @staticmethod
    def _check_value(where: str, var, value) -> None:
        ok = {"Real": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
              "Integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "Enumeration": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "Boolean": lambda v: isinstance(v, bool),
              "String": lambda v: isinstance(v, str)}[var.type]
        if not ok(value):
            raise InputError(f"{where}: {value!r} does not fit its type {var.type}")

    # --- the Plant interface --------------------------------------------------------------
    def _call(self, what: str, call, *args, **kwargs):
        try:
            return call(*args, **kwargs)
        except self._fmi_error as err:
            raise InputError(f"--plant {self.path}: {what} failed ({err})") from None

    def reset(self, x_front: float, x_rear: float) -> None:
        from fmpy.fmi2 import FMU2Slave
        if self._slave is None:
            self._folder = tempfile.mkdtemp(prefix="dtaas-fmu-")
            _fmpy().extract(str(self.path), unzipdir=self._folder)
            self._slave = FMU2Slave(guid=self.model.guid, unzipDirectory=self._folder,
                                    modelIdentifier=self.model.coSimulation.modelIdentifier,
                                    instanceName="dtaas_plant")
            self._call("instantiate", self._slave.instantiate)
        else:
            self._call("reset", self._slave.reset)
        s = self._slave
        self._call("setupExperiment", s.setupExperiment, startTime=0.0)
        setters = {"Real": s.setReal, "Integer": s.setInteger, "Enumeration": s.setInteger,
                   "Boolean": s.setBoolean, "String": s.setString}
        starts = list(self._parameters)
        for cyl, x0 in zip(CYLINDERS, (x_front, x_rear)):
            if "start_position" in self._signals[cyl]:
                var, scale, offset = self._signals[cyl]["start_position"]
                starts.append((var, (x0 - offset) / scale))
        for var, value in starts:
            self._call(f"setting {var.name}", setters[var.type], [var.valueReference], [value])
        self._call("enterInitializationMode", s.enterInitializationMode)
        self._call("exitInitializationMode", s.exitInitializationMode)
        self._k = 0
        self.sensors.reset()
        self._read_outputs()
        for i, (cyl, x0) in enumerate(zip(CYLINDERS, (x_front, x_rear))):
            if "start_position" not in self._signals[cyl]:
                self._warn(f"start-{cyl}", f"--plant-map {self.map_path}: [{cyl}] names no "
                           f"start_position: the FMU starts where it starts (x = "
                           f"{self._state[i * N_CYL_STATE + X]:.6g} m), the scenario at "
                           f"{x0:.6g} m")

    def _warn(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message, FmuPlantWarning, stacklevel=3)

    def _read_outputs(self) -> None:
        raw = np.array(self._call("getReal", self._slave.getReal, self._out_vrs))
        values = self._out_scale * raw + self._out_offset
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            cyl, key = self._outputs[bad[0]]
            name = self._signals[cyl][key][0].name
            raise InputError(f"--plant {self.path}: output {name!r} ({cyl} {key}) is "
                             f"{raw[bad[0]]} at t = {self._k * self.sample_time:.6g} s "
                             f"(sample {self._k}); the FMU's model failed there")
        self._state[self._out_index] = values

    def measure(self, disturbance: np.ndarray) -> tuple[Measurement, Measurement]:
        return self.sensors.read(self._k, self._state, disturbance)

    def signals(self) -> np.ndarray:
        """Position, cap and rod pressure as the FMU gives them; velocity and spool NaN."""
        return state_signals(self._state)

    def hold(self, commands: tuple[float, float], disturbance: np.ndarray) -> None:
        if np.any(disturbance[:, PLANT_CHANNELS]):
            names = sorted({name for name, (i, _, _) in DISTURBANCE_CHANNELS.items()
                            if i in PLANT_CHANNELS and np.any(disturbance[:, i])})
            self._warn("disturbance", f"--plant {self.path}: the FMU takes no injected plant "
                       f"disturbances; the scenario's {', '.join(names)} (from t = "
                       f"{self._k * self.sample_time:.6g} s) is not applied")
        values = (np.asarray(commands, dtype=np.float64) - self._in_offset) / self._in_scale
        self._call("setReal", self._slave.setReal, self._in_vrs, list(values))
        self._call(f"doStep at t = {self._k * self.sample_time:.6g} s", self._slave.doStep,
                   currentCommunicationPoint=self._k * self.sample_time,
                   communicationStepSize=self.sample_time)
        self._k += 1
        self._read_outputs()

    def close(self) -> None:
        """Free the FMU instance and remove its extracted files."""
        if self._slave is not None:
            with contextlib.suppress(Exception):
                self._slave.terminate()
            self._slave.freeInstance()
            self._slave = None
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
            self._folder = None

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def fmu_plant(fmu: Path | None, plant_map: Path | None, params: Params, scenario
              ) -> FmuPlant | contextlib.nullcontext:
    """The ``--plant`` FMU for runs of ``scenario`` on ``params`` (its sensor noise drawn for
    the scenario's length), or ``nullcontext(None)`` without one (the built-in plant)."""
    if fmu is None:
        if plant_map is not None:
            raise InputError(f"--plant-map {plant_map}: needs --plant FILE.fmu")
        return contextlib.nullcontext()
    n = len(scenario.sample_times(params.simulation.sample_time))
    return FmuPlant(fmu, plant_map, params, n_samples=n)
