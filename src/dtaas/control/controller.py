"""Python API of one cylinder's controller, as it would run on the rig at 1 kHz.

    ctrl = Controller("asmc")                      # paper gains, nominal design model
    u = ctrl.update(Measurement(0.301, 8.1e6, 8.2e6), Reference(0.35))   # -> V
    ctrl.diagnostics                               # sliding variable, estimate, nodes, fault

The law is the compiled kernel the simulator runs; this class only owns its state vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import Params
from .design import pack_design
from .gains import GainSet, load_gains
from .kernel import _fault, accept, controller_step, guard, plugin_step
from .layout import (FAULT_NAMES, FAULT_NONE, N_STATE, S_DHAT, S_FAULT, S_FAULT_CODE, S_NODES,
                     S_SURFACE)
from .plugins import ControllerSpec, PluginError, PluginFailure, compiled_update, resolve


@dataclass(frozen=True)
class Measurement:
    """One sample of a cylinder's sensors: rod position [m], cap and rod pressures [Pa]."""
    position: float
    pressure_cap: float
    pressure_rod: float


@dataclass(frozen=True)
class Reference:
    """Reference rod position [m] and its velocity [m/s] (0 for set-points)."""
    position: float
    velocity: float = 0.0


@dataclass(frozen=True)
class Diagnostics:
    """Sliding variable (PID: error) [m], disturbance estimate [m/s], RBF nodes (0 for a
    plugin), fault and its code (``dtaas.control.layout.FAULT_NAMES``)."""
    surface: float
    disturbance_estimate: float
    nodes: int
    fault: bool
    fault_reason: str
    fault_code: int


def diagnostics_of(st: np.ndarray) -> Diagnostics:
    """The :class:`Diagnostics` of a controller state vector (``dtaas.control.layout``)."""
    return Diagnostics(surface=float(st[S_SURFACE]), disturbance_estimate=float(st[S_DHAT]),
                       nodes=int(st[S_NODES]), fault=bool(st[S_FAULT]),
                       fault_reason=FAULT_NAMES[int(st[S_FAULT_CODE])],
                       fault_code=int(st[S_FAULT_CODE]))


def call_plugin(spec: ControllerSpec, what: str, method, *args):
    """A Python plugin's method; whatever it raises becomes one line naming it."""
    try:
        return method(*args)
    except Exception as err:      # noqa: BLE001 - the plugin's own errors
        text = (str(err).strip().splitlines() or [""])[0]
        raise PluginFailure(f"controller plugin {spec.ref!r} raised in {what}: "
                            f"{type(err).__name__}: {text}") from None


class Controller:
    """One cylinder's controller: a built-in (``"pid"``, ``"smc"``, ``"asmc"``, ``"adrc"``) or a
    plugin (:func:`dtaas.control.plugins.resolve`), always behind the safety guard."""

    def __init__(self, kind: str, gains: GainSet | str = "paper",
                 params: Params | None = None) -> None:
        params = params or Params()
        gains = load_gains(gains) if isinstance(gains, str) else gains
        spec = resolve(kind)
        if spec.joint:
            raise PluginError(f"controller plugin {spec.ref!r} is a joint policy of both "
                              f"cylinders; run it with dtaas.control.policy.JointController "
                              f"(or dtaas.simulate.simulate), not as one cylinder's Controller")
        self._gains = gains.vector(spec.name, params)
        self.kind = spec.name
        self.spec = spec
        self.sample_time = params.simulation.sample_time   # s
        self._kind = spec.kind
        self._design = pack_design(params)
        self._state = np.zeros(N_STATE)
        self._law_gains = gains.law_gains(spec)
        self._law_state = np.zeros(spec.n_state)
        self._law = None
        if spec.form == "compiled":
            self._law = compiled_update(spec)
        elif spec.form == "python":
            names = {g.name: float(v) for g, v in zip(spec.gains, self._law_gains)}
            self._law = self._call("construction", spec.law, names, params)

    def _call(self, what: str, method, *args):
        """A Python plugin's method; whatever it raises becomes one line naming it."""
        return call_plugin(self.spec, what, method, *args)

    def reset(self) -> None:
        """Forget integrators, filters and the RBF network (a plugin: its own state too)."""
        self._state[:] = 0.0
        self._law_state[:] = 0.0
        if self.spec.form == "python":
            self._call("reset()", self._law.reset)

    def update(self, measurement: Measurement, reference: Reference) -> float:
        """One sample: the valve command [V], finite and within the valve's input range."""
        x, p1, p2 = (float(measurement.position), float(measurement.pressure_cap),
                     float(measurement.pressure_rod))
        xr, vr = float(reference.position), float(reference.velocity)
        if self.spec.form == "built-in":
            return controller_step(self._kind, self._state, self._gains, self._design, x, p1, p2,
                                   xr, vr, self.sample_time)
        if self.spec.form == "compiled":
            return plugin_step(self._law, self._state, self._law_state, self._gains,
                               self._law_gains, self._design, x, p1, p2, xr, vr,
                               self.sample_time)
        code = guard(self._state, self._gains, self._design, x, p1, p2, xr, vr)
        if code != FAULT_NONE:
            u = _fault(self._state, code)
        else:
            u = self._call("update()", self._law.update, Measurement(x, p1, p2),
                           Reference(xr, vr))
            if isinstance(u, bool) or not isinstance(u, (int, float, np.floating, np.integer)):
                raise PluginFailure(f"controller plugin {self.spec.ref!r}: update() returned "
                                  f"{type(u).__name__}; expected a number [V]")
            u = accept(self._state, self._design, float(u))
        if self._state[S_FAULT] != 0.0 and hasattr(self._law, "restart"):
            self._call("restart()", self._law.restart)    # as the built-in laws' filters
        return u

    @property
    def diagnostics(self) -> Diagnostics:
        return diagnostics_of(self._state)
