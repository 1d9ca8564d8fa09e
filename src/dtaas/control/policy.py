"""Joint policies: one law of both cylinders, on the Gymnasium environment's observation.

A joint policy is a Python plugin (:mod:`dtaas.control.plugins`) whose class says
``joint = True`` and whose ``update(observation)`` returns both valve commands
``(u_front, u_rear)`` [V] (docs/plugins.md sec. 9):

    class MyPolicy:
        name = "my-policy"
        joint = True
        gains = (PluginGain("kp", "V/mm", 0.2, 0.02, 2.0, to_si=1e3),)
        def __init__(self, gains, params): ...     # gains by name [SI], the design model
        def reset(self): ...
        def update(self, observation): ...         # (10,) as OBSERVATION -> (V, V)
        def restart(self): ...                     # optional: after a faulted sample

``observation`` is :data:`OBSERVATION`, built by :func:`observation` for the environment
(:mod:`dtaas.gym_env`) and for the simulator alike, so a policy meets the same inputs in
both. In the simulator :class:`JointController` runs it behind the safety guard of each
cylinder: a cylinder whose sample the guard faults gets 0 V and its fault flag (the policy
still sees the sample, NaN included, and commands the other cylinder), a command that is not
finite is that cylinder's fault (0 V), and each command is saturated to the valve's range.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..params import Params
from .controller import Diagnostics, Measurement, Reference, call_plugin, diagnostics_of
from .design import pack_design
from .gains import GainSet, load_gains
from .kernel import _fault, accept, guard
from .layout import FAULT_NONE, N_STATE, S_FAULT
from .plugins import ControllerSpec, PluginError, PluginFailure, resolve

# observation vector: what a controller sees at the sample, SI units (m, Pa, m, m/s)
OBSERVATION = ("front_x", "rear_x", "front_p1", "front_p2", "rear_p1", "rear_p2",
               "front_ref", "rear_ref", "front_ref_velocity", "rear_ref_velocity")
# per cylinder, where the guard's x, p1, p2, reference and its velocity are in OBSERVATION
_GUARD_INPUTS = tuple(tuple(OBSERVATION.index(f"{c}_{s}")
                            for s in ("x", "p1", "p2", "ref", "ref_velocity"))
                      for c in ("front", "rear"))


def observation(measurements: Sequence[Measurement],
                references: Sequence[Reference]) -> np.ndarray:
    """The observation vector (:data:`OBSERVATION`) of one sample: the front and rear
    cylinders' sensor readings and references, as the environment and the simulator give a
    policy."""
    (front, rear), (ref_front, ref_rear) = measurements, references
    return np.array([front.position, rear.position, front.pressure_cap, front.pressure_rod,
                     rear.pressure_cap, rear.pressure_rod, ref_front.position, ref_rear.position,
                     ref_front.velocity, ref_rear.velocity], dtype=np.float64)


def _joint_spec(ref: str) -> ControllerSpec:
    spec = resolve(ref)
    if not spec.joint:
        raise PluginError(f"controller {ref!r} is not a joint policy (a Python plugin class "
                          f"with joint = True and update(observation) -> (u_front, u_rear))")
    return spec


def _si_gains(spec: ControllerSpec, gains: GainSet) -> dict[str, float]:
    return {g.name: float(v) for g, v in zip(spec.gains, gains.law_gains(spec))}


def make_policy(ref: str, gains: GainSet | str = "paper", params: Params | None = None):
    """The joint policy plugin ``ref`` constructed as the simulator constructs it (its gains
    by name [SI] from ``gains``, the design model ``params``), to act in the environment:
    ``env.step(policy.update(obs))``. Unguarded: the environment refuses a NaN action."""
    spec = _joint_spec(ref)
    gains = load_gains(gains) if isinstance(gains, str) else gains
    return call_plugin(spec, "construction", spec.law, _si_gains(spec, gains),
                       params or Params())


def _commands(spec: ControllerSpec, out) -> np.ndarray:
    """A policy's return value as two commands [V], or a :class:`PluginFailure` naming what
    was expected."""
    kind = type(out).__name__
    try:
        u = np.asarray(out)
    except Exception:             # noqa: BLE001 - a ragged sequence, a strange object
        u, got = None, f"a ragged {kind}"
    else:
        got = (kind if u.shape == () else f"{kind} of shape {u.shape}" if u.shape != (2,)
               else f"{kind} of {u.dtype}")
    if u is None or u.shape != (2,) or u.dtype.kind not in "iuf":
        raise PluginFailure(f"controller plugin {spec.ref!r}: update(observation) returned "
                            f"{got}; expected two numbers (u_front, u_rear) [V]")
    return u


class JointController:
    """Both cylinders under one joint policy plugin, each behind its own safety guard.

    ``update(measurements, references)`` takes both cylinders' readings and references and
    returns both commands [V], finite and within the valve's range; ``diagnostics`` is one
    :class:`~dtaas.control.controller.Diagnostics` per cylinder.
    """
    joint = True

    def __init__(self, kind: str, gains: GainSet | str = "paper",
                 params: Params | None = None) -> None:
        params = params or Params()
        gains = load_gains(gains) if isinstance(gains, str) else gains
        spec = _joint_spec(kind)
        self.kind = spec.name
        self.spec = spec
        self.sample_time = params.simulation.sample_time   # s
        self._gains = gains.vector(spec.name, params)      # the guard's (safety block)
        self._design = pack_design(params)
        self._state = np.zeros((2, N_STATE))
        self._law = call_plugin(spec, "construction", spec.law, _si_gains(spec, gains), params)

    def reset(self) -> None:
        """Forget the guard's state and the policy's (its ``reset()``)."""
        self._state[:] = 0.0
        call_plugin(self.spec, "reset()", self._law.reset)

    def update(self, measurements: Sequence[Measurement],
               references: Sequence[Reference]) -> tuple[float, float]:
        """One sample of both cylinders (front, rear): the valve commands [V]."""
        obs = observation(measurements, references)
        st, g, d = self._state, self._gains, self._design
        codes = [guard(st[i], g, d, *(float(obs[j]) for j in _GUARD_INPUTS[i]))
                 for i in range(2)]
        u = [0.0, 0.0]
        if FAULT_NONE in codes:           # the policy acts when a cylinder may be commanded
            cmd = _commands(self.spec, call_plugin(self.spec, "update()", self._law.update,
                                                   obs))
        for i in range(2):
            u[i] = (accept(st[i], d, float(cmd[i])) if codes[i] == FAULT_NONE
                    else _fault(st[i], codes[i]))
        if (st[0, S_FAULT] != 0.0 or st[1, S_FAULT] != 0.0) and hasattr(self._law, "restart"):
            call_plugin(self.spec, "restart()", self._law.restart)
        return u[0], u[1]

    @property
    def diagnostics(self) -> tuple[Diagnostics, Diagnostics]:
        return diagnostics_of(self._state[0]), diagnostics_of(self._state[1])


__all__ = ["OBSERVATION", "JointController", "make_policy", "observation"]
