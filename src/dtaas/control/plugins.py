"""Controller plugins: a law of one cylinder of your own, in every command and study.

A plugin comes in one of two forms (docs/plugins.md):

* **compiled**: a :class:`CompiledLaw`, whose ``update(state, gains, design, x, p1, p2, xr,
  vr, dt) -> V`` numba compiles in nopython mode (:data:`LAW_SIGNATURE`) and the compiled
  closed loop calls through a function pointer, at the built-in laws' speed;
* **Python**: a class with ``name``, ``gains`` (:class:`PluginGain` declarations), an
  ``__init__(gains, params)`` taking the SI gains by name and the design model, ``reset()``
  and ``update(measurement, reference) -> V``, run sample by sample through
  :mod:`dtaas.interface`; with ``joint = True`` it is a **joint policy** of both cylinders,
  ``update(observation) -> (u_front, u_rear)`` on the Gymnasium environment's observation
  (:mod:`dtaas.control.policy`).

Both run behind the built-in safety guard (:func:`dtaas.control.kernel.guard`): a bad
sample never reaches the law, and a command that is not finite is a fault (0 V), never a
valve command. A controller is named by a built-in name (``pid``, ``smc``, ``asmc``,
``adrc``, ``arc``), by its name in the entry-point group ``dtaas.controllers`` of an installed
package, or as ``module:attribute`` or ``path/to/file.py:attribute``; :func:`resolve` finds
it, and remembers it by its ``name`` for the rest of the process (:func:`registered_refs`
carries that to worker processes).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numba import cfunc, types

from ..errors import InputError
from .layout import KINDS

ENTRY_POINT_GROUP = "dtaas.controllers"
PLUGIN = -1          # the kind number of every plugin (the built-ins: dtaas.control.layout)
# update(state, gains, design, x [m], p1 [Pa], p2 [Pa], xr [m], vr [m/s], dt [s]) -> u [V]
LAW_SIGNATURE = types.float64(types.float64[::1], types.float64[::1], types.float64[::1],
                              types.float64, types.float64, types.float64, types.float64,
                              types.float64, types.float64)
_NAME = re.compile(r"[a-z][a-z0-9_-]{0,31}$")


class PluginError(InputError):
    """A plugin that cannot be found, loaded, compiled or run: one line, exit code 2."""


class PluginFailure(PluginError):
    """A plugin that raised or returned something other than a number while it ran: a
    broken law, which stops a batch (a bad job, such as an unknown name, does not)."""


@dataclass(frozen=True)
class PluginGain:
    """One declared gain of a plugin, as a gain file gives it (table ``[<plugin name>]``).

    ``default``, ``low`` and ``high`` are in ``unit``; ``to_si`` converts to what the law
    receives (e.g. 1e3 for V/mm -> V/m). A file value must lie in ``[low, high]``; the tuning
    searches that interval (on a log scale with ``log``) unless ``tune`` is False.
    """
    name: str
    unit: str
    default: float
    low: float
    high: float
    to_si: float = 1.0
    log: bool = False
    tune: bool = True
    doc: str = ""

    def check(self, where: str) -> None:
        """A declaration that cannot be used is a :class:`PluginError` naming it."""
        nums = (self.default, self.low, self.high, self.to_si)
        if not re.fullmatch(r"[a-z][a-z0-9_]*", str(self.name)):
            raise PluginError(f"{where}: gain name {self.name!r} is not allowed; expected "
                              f"lower-case letters, digits and _")
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in nums):
            raise PluginError(f"{where}: gain {self.name!r} needs finite default, low, high "
                              f"and to_si")
        if not self.low <= self.default <= self.high or self.low >= self.high:
            raise PluginError(f"{where}: gain {self.name!r}: default {self.default:g} must lie "
                              f"in [low, high] = [{self.low:g}, {self.high:g}], low < high")
        if self.log and self.low <= 0.0:
            raise PluginError(f"{where}: gain {self.name!r} is tuned on a log scale, so low "
                              f"must be > 0; got {self.low:g}")


@dataclass(frozen=True)
class CompiledLaw:
    """A compiled plugin: ``update`` (a plain function or an ``@njit`` one) of the
    :data:`LAW_SIGNATURE`: its own ``state`` (``n_state`` floats, zero at the start and
    after an open-loop segment), its ``gains`` (SI, in declaration order), the design model
    ``design`` (``dtaas.control.layout`` ``DM_*`` entries), the measurement x [m], p1, p2
    [Pa], the reference xr [m], vr [m/s] and the sample time dt [s]; returns the valve
    command [V], which the guard saturates."""
    name: str
    update: Callable[..., float]
    n_state: int
    gains: tuple[PluginGain, ...] = ()
    doc: str = ""


@dataclass(frozen=True)
class ControllerSpec:
    """A resolved controller: its ``name`` (results, tables, gain-file table), ``form``
    ("built-in", "compiled" or "python"), ``origin`` (where it was found), ``ref`` (what
    :func:`resolve` takes to find it again), the ``law`` (None for a built-in; the
    :class:`CompiledLaw` or the class), the declared ``gains``, a one-line ``summary`` and
    ``joint``: a Python plugin that is a joint policy of both cylinders
    (:mod:`dtaas.control.policy`)."""
    name: str
    form: str
    origin: str
    ref: str
    law: Any = field(default=None, repr=False, compare=False)
    gains: tuple[PluginGain, ...] = ()
    summary: str = ""
    joint: bool = False

    @property
    def kind(self) -> int:
        return KINDS.get(self.name, PLUGIN) if self.form == "built-in" else PLUGIN

    @property
    def n_state(self) -> int:
        return self.law.n_state if self.form == "compiled" else 0

    def defaults(self) -> dict[str, float]:
        """The declared gains' defaults, in the file's units."""
        return {g.name: g.default for g in self.gains}

    def si_gains(self, table: dict[str, float] | None) -> np.ndarray:
        """The law's gain vector [SI] from a gain-file table (declared defaults where the
        table has no value)."""
        table = table or {}
        return np.array([float(table.get(g.name, g.default)) * g.to_si for g in self.gains],
                        dtype=np.float64)


_BUILTIN_SUMMARY = {"pid": "PID with anti-windup and velocity feed-forward (paper sec. 4.1)",
                    "smc": "conventional sliding mode control (paper sec. 4.2)",
                    "asmc": "adaptive sliding mode control with the improved-RBF observer and "
                            "dead-zone inverse (the paper's)",
                    "adrc": "active disturbance rejection control, linear ESO "
                            "(docs/baselines.md)",
                    "arc": "adaptive robust backstepping on the load-pressure model "
                           "(docs/baselines.md)"}
BUILTINS = {name: ControllerSpec(name, "built-in", "built-in", name, summary=_BUILTIN_SUMMARY[name])
            for name in KINDS}
_REGISTERED: dict[str, ControllerSpec] = {}
_COMPILED: dict[str, Any] = {}


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _import_reference(ref: str) -> Any:
    """The object ``attribute`` of ``module:attribute`` or ``path/to/file.py:attribute``."""
    module, _, attr = ref.rpartition(":")
    if not module or not attr:
        raise PluginError(f"controller {ref!r}: expected module:attribute or file.py:attribute")
    try:
        if module.endswith(".py") or "/" in module or "\\" in module:
            path = Path(module)
            if not path.is_file():
                raise PluginError(f"controller {ref!r}: no file {module}")
            name = f"dtaas_plugin_{re.sub(r'[^0-9a-zA-Z_]', '_', path.stem)}"
            spec = importlib.util.spec_from_file_location(name, path)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[name] = mod
            spec.loader.exec_module(mod)
        else:
            mod = importlib.import_module(module)
    except PluginError:
        raise
    except Exception as err:      # noqa: BLE001 - whatever the plugin's import raises
        raise PluginError(f"controller {ref!r}: importing {module} failed "
                          f"({_first_line(err)})") from None
    if not hasattr(mod, attr):
        raise PluginError(f"controller {ref!r}: {module} has no attribute {attr!r}")
    return getattr(mod, attr)


def _spec(obj: Any, origin: str, ref: str) -> ControllerSpec:
    """Check a loaded plugin object and describe it."""
    where = f"controller plugin {ref!r}"
    if isinstance(obj, CompiledLaw):
        form, gains, doc = "compiled", obj.gains, obj.doc
        if not isinstance(obj.n_state, int) or obj.n_state < 0:
            raise PluginError(f"{where}: n_state = {obj.n_state!r}; expected an integer >= 0")
        if not callable(obj.update):
            raise PluginError(f"{where}: update is not a function")
    elif isinstance(obj, type) and all(callable(getattr(obj, m, None))
                                       for m in ("reset", "update")):
        form, gains, doc = "python", getattr(obj, "gains", ()), (obj.__doc__ or "")
    else:
        raise PluginError(f"{where}: expected a dtaas.control.plugins.CompiledLaw or a class "
                          f"with reset() and update(measurement, reference) (a joint policy: "
                          f"joint = True and update(observation)); got {type(obj).__name__}")
    joint = getattr(obj, "joint", False) if form == "python" else False
    if not isinstance(joint, bool):
        raise PluginError(f"{where}: joint = {joint!r} is not allowed; expected True (a joint "
                          f"policy, update(observation) -> (u_front, u_rear)) or False")
    name = getattr(obj, "name", None)
    if not isinstance(name, str) or not _NAME.match(name):
        raise PluginError(f"{where}: name {name!r} is not allowed; expected 1-32 lower-case "
                          f"letters, digits, - and _, starting with a letter")
    if name in KINDS:
        raise PluginError(f"{where}: name {name!r} is a built-in controller's; choose another")
    gains = tuple(gains)
    for g in gains:
        if not isinstance(g, PluginGain):
            raise PluginError(f"{where}: gains must be PluginGain declarations; got "
                              f"{type(g).__name__}")
        g.check(where)
    if len({g.name for g in gains}) < len(gains):
        raise PluginError(f"{where}: a gain is declared twice")
    summary = (doc.strip().splitlines() or [""])[0]
    return ControllerSpec(name, form, origin, ref, obj, gains, summary, joint)


def resolve(ref: str) -> ControllerSpec:
    """The controller named ``ref``: built-in, already resolved, an entry point of
    :data:`ENTRY_POINT_GROUP`, or ``module:attribute`` / ``file.py:attribute``; a
    :class:`PluginError` (one line) if it cannot be found or is not a valid plugin. A name
    (no ``:``) is matched in any case, as every controller's name is lower-case; a reference
    keeps its case (module and file paths, attributes)."""
    ref = str(ref).strip()
    if ":" not in ref:
        ref = ref.lower()
    if ref in BUILTINS:
        return BUILTINS[ref]
    if ref in _REGISTERED:
        return _REGISTERED[ref]
    known = [s for s in _REGISTERED.values() if s.ref == ref]
    if known:
        return known[0]
    if ":" in ref:
        spec = _spec(_import_reference(ref), ref, ref)
    else:
        eps = _entry_points()
        if ref not in eps:
            allowed = ", ".join([*KINDS, *sorted(eps), *_REGISTERED])
            raise PluginError(f"unknown controller {ref!r}; allowed: {allowed} (in any "
                              f"case), or a plugin as module:attribute or file.py:attribute")
        ep = eps[ref]
        try:
            obj = ep.load()
        except Exception as err:      # noqa: BLE001 - whatever the plugin's import raises
            raise PluginError(f"controller plugin {ref!r} (entry point {ep.value}): loading "
                              f"failed ({_first_line(err)})") from None
        dist = getattr(ep, "dist", None)
        spec = _spec(obj, f"entry point of {dist.name if dist else 'an installed package'}",
                     ref)
        if spec.name != ref:
            raise PluginError(f"controller plugin {ref!r} (entry point {ep.value}) is named "
                              f"{spec.name!r}; the entry point must carry the plugin's name")
    if spec.name in _REGISTERED and _REGISTERED[spec.name].ref != spec.ref:
        raise PluginError(f"controller {ref!r} is named {spec.name!r}, as "
                          f"{_REGISTERED[spec.name].ref!r} already is; names must differ")
    _REGISTERED[spec.name] = spec
    return spec


def resolve_all(refs: list[str] | tuple[str, ...]) -> list[ControllerSpec]:
    """:func:`resolve` each of ``refs``; a name given twice is an error."""
    specs = [resolve(r) for r in refs]
    names = [s.name for s in specs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise PluginError(f"a controller named twice ({twice[0]!r})")
    return specs


def is_known(name: str) -> bool:
    """A built-in controller or a plugin resolved in this process."""
    return name in BUILTINS or name in _REGISTERED


def registered_refs() -> tuple[str, ...]:
    """The references of the plugins resolved here, for :func:`register` in a worker."""
    return tuple(s.ref for s in _REGISTERED.values())


def register(refs: tuple[str, ...]) -> None:
    """Resolve ``refs`` (:func:`registered_refs` of another process) in this one."""
    for ref in refs:
        resolve(ref)


def available() -> list[tuple[str, ControllerSpec | None, str]]:
    """Every controller this installation offers: ``(name, spec, problem)`` for the
    built-ins, then each entry point of :data:`ENTRY_POINT_GROUP` (``spec`` None and
    ``problem`` the one-line reason where it does not load), then the plugins resolved here."""
    out = [(name, spec, "") for name, spec in BUILTINS.items()]
    for name in sorted(_entry_points()):
        try:
            out.append((name, resolve(name), ""))
        except PluginError as err:
            out.append((name, None, str(err)))
    listed = {name for name, _, _ in out}
    out += [(s.name, s, "") for s in _REGISTERED.values() if s.name not in listed]
    return out


def compiled_update(spec: ControllerSpec):
    """The compiled plugin's ``update`` as a C function of :data:`LAW_SIGNATURE` (compiled
    once per process, and cached on disk beside its source where numba can), for the
    compiled loop; a :class:`PluginError` naming the problem if numba cannot compile it."""
    if spec.name not in _COMPILED:
        py_func = getattr(spec.law.update, "py_func", spec.law.update)
        try:
            try:
                fn = cfunc(LAW_SIGNATURE, cache=True, error_model="numpy")(py_func)
            except RuntimeError as err:        # no cache locator (a function from a REPL)
                if "cannot cache" not in str(err):
                    raise
                fn = cfunc(LAW_SIGNATURE, error_model="numpy")(py_func)
        except Exception as err:      # noqa: BLE001 - numba's typing and lowering errors
            raise PluginError(f"controller plugin {spec.ref!r}: numba cannot compile its "
                              f"update with the signature (state, gains, design, x, p1, p2, "
                              f"xr, vr, dt) -> float ({_first_line(err)})") from None
        _COMPILED[spec.name] = fn
    return _COMPILED[spec.name]


__all__ = ["CompiledLaw", "ControllerSpec", "ENTRY_POINT_GROUP", "LAW_SIGNATURE", "PLUGIN",
           "PluginError", "PluginFailure", "PluginGain", "available", "compiled_update", "is_known",
           "register", "registered_refs", "resolve", "resolve_all"]
