"""Margins of a law that has no hand-derived linear model: its compiled update linearised
numerically, closed around the same sampled truth model as :mod:`dtaas.linear`.

The ARC's backstepping law (:mod:`dtaas.control.arc`) feeds both chamber pressures back
through filters, a command filter and an adaptive load estimate; rather than a second
derivation that could drift from the code, the law's own compiled step
(:func:`dtaas.control.kernel.controller_step`) is linearised by central differences:

* **Operating state.** The law is run on the operating point's measurements (the rod at its
  position, or moving through it at the point's speed, with the reference on the rod) until
  its filters and estimates have settled (:data:`SETTLE_S`); the supervision is off.
* **Jacobians.** ``s[k+1] = F(s[k], y[k])``, ``xv[k] = H(s[k], y[k])`` with ``y = (x, p1,
  p2)`` and ``xv`` the opening the law demands: with a dead-zone inverse the opening it
  inverts (``S_U``), else its command [V] times the design model's dead-zone slope; by
  central differences of every state entry and measurement; entries that neither the
  measurements reach nor the opening sees are dropped.
* **Loop.** As :func:`dtaas.linear.fast_margins`: the opening through the plant's dead-zone
  slope relative to the design model's, scaled by the dead-zone composite's gain; cylinder
  ``i``'s loop broken at its spool reference with the other loop closed by its own law.

:func:`numeric_margins` is what :func:`dtaas.tuning.design_margins` uses for such a law;
tests/test_linear_law.py checks the method on the PID, whose analytic model
:mod:`dtaas.linear` has.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import numpy as np

from .control.design import pack_design
from .control.gains import GainSet, builtin_gains
from .control.kernel import controller_step, plugin_step
from .control.layout import G_TRACK_LIMIT, G_WATCHDOG, N_STATE as N_LAW, S_U
from .control.plugins import compiled_update, resolve
from .errors import InputError
from .linear import (STABILITY_TOLERANCE, LoopMargins, OperatingPoint, _key, _plant_data,
                     margins_from_response, _response)
from .params import Params
from .plant.layout import N_CYL_STATE, P1, P2, X

NUMERIC_LAWS = ("arc",)   # the built-in laws whose margins are computed here (and plugins)
SETTLE_S = 2.0            # s the law runs on the operating point before it is linearised
STEPS = (1.0e-7, 10.0, 10.0)   # central-difference steps of x [m], p1, p2 [Pa]
RELATIVE_STEP = 1.0e-6    # of a state entry (at least its absolute floor below)
ABSOLUTE_STEP = 1.0e-9


def is_numeric(controller: str) -> bool:
    """Whether a law's margins come from this module: :data:`NUMERIC_LAWS` and every
    compiled plugin."""
    return controller in NUMERIC_LAWS or resolve(controller).form == "compiled"


def _stepper(controller: str, values: dict[str, Any], params: Params, design: Params
             ) -> tuple[int, Callable[..., float]]:
    """The size of the law's state and its step ``(state, x, p1, p2, xr, vr) -> u`` [V]
    (in place), for a built-in law or a compiled plugin (its state after the guard's)."""
    spec = resolve(controller)
    base = builtin_gains("paper").values
    gains = GainSet("linearised", {**base, spec.name: dict(values)})
    g = gains.vector(spec.name, dataclasses.replace(design, simulation=params.simulation))
    g[G_WATCHDOG] = g[G_TRACK_LIMIT] = 0.0            # supervision off: small signals only
    d, ts = pack_design(design), params.simulation.sample_time
    if spec.form == "built-in":
        return N_LAW, lambda s, x, p1, p2, xr, vr: controller_step(
            spec.kind, s, g, d, x, p1, p2, xr, vr, ts)
    if spec.form != "compiled":
        raise InputError(f"controller {spec.name!r} is a Python plugin: its margins need a "
                         f"compiled law (dtaas.control.plugins.CompiledLaw)")
    law, law_gains = compiled_update(spec), gains.law_gains(spec)

    def step(s, x, p1, p2, xr, vr):
        guard_state, law_state = s[:N_LAW].copy(), s[N_LAW:].copy()
        u = plugin_step(law, guard_state, law_state, g, law_gains, d, x, p1, p2, xr, vr, ts)
        s[:N_LAW], s[N_LAW:] = guard_state, law_state
        return u
    return N_LAW + spec.n_state, step


def law_jacobians(controller: str, values: dict[str, Any], params: Params,
                  op: OperatingPoint, cylinder: int, design: Params | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` of the law of ``cylinder`` at ``op`` (a built-in law or a compiled
    plugin): discrete, from its measured ``x, p1, p2`` [m, Pa, Pa] to the opening it demands
    [fraction of full], on the state entries that matter (module docstring)."""
    design = design or params
    inverse = resolve(controller).form == "built-in" and bool(
        values.get("dead_zone_compensation", False))
    slope = design.valve.slope_upper if op.direction == "extend" else design.valve.slope_lower
    ts = params.simulation.sample_time
    n, law_step = _stepper(controller, values, params, design)
    o = cylinder * N_CYL_STATE
    y0 = (op.state[o + X], op.state[o + P1], op.state[o + P2])
    speed = op.speed if op.cylinder == cylinder else 0.0
    s0 = np.zeros(n)                    # settled on the operating point
    steps = int(round(SETTLE_S / ts))
    for k in range(steps + 1):
        x = y0[0] + speed * (k - steps) * ts
        law_step(s0, x, y0[1], y0[2], x, speed)
    x_ref = y0[0] + speed * ts          # the reference one sample on, as in the settling run

    def step(s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
        s = s.copy()
        u = law_step(s, y[0], y[1], y[2], x_ref, speed)
        return s, (s[S_U] if inverse else u * slope)

    y_next = np.array([y0[0] + speed * ts, y0[1], y0[2]])
    a, c = np.zeros((n, n)), np.zeros((1, n))
    b, dd = np.zeros((n, 3)), np.zeros((1, 3))
    for j in range(n):
        h = max(RELATIVE_STEP * abs(s0[j]), ABSOLUTE_STEP)
        up, down = s0.copy(), s0.copy()
        up[j] += h
        down[j] -= h
        (su, xu), (sd, xd) = step(up, y_next), step(down, y_next)
        a[:, j], c[0, j] = (su - sd) / (2 * h), (xu - xd) / (2 * h)
    for j, h in enumerate(STEPS):
        up, down = y_next.copy(), y_next.copy()
        up[j] += h
        down[j] -= h
        (su, xu), (sd, xd) = step(s0, up), step(s0, down)
        b[:, j], dd[0, j] = (su - sd) / (2 * h), (xu - xd) / (2 * h)
    keep = _relevant(a, b, c)
    return a[np.ix_(keep, keep)], b[keep], c[:, keep], dd


def _relevant(a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """Indices of the state entries the measurements reach and the output sees."""
    linked = np.abs(a) > tol
    seen = np.abs(c[0]) > tol
    while True:                          # entries feeding an entry the output sees
        more = seen | linked[seen].any(axis=0)
        if (more == seen).all():
            break
        seen = more
    reached = (np.abs(b) > tol).any(axis=1)
    while True:                          # entries fed by a reached entry
        more = reached | linked[:, reached].any(axis=1)
        if (more == reached).all():
            break
        reached = more
    return np.flatnonzero(seen & reached)


@functools.lru_cache(maxsize=512)
def _law_model(controller: str, key: tuple, params: Params, op: OperatingPoint, cylinder: int,
               design: Params | None) -> tuple[np.ndarray, ...]:
    return law_jacobians(controller, dict(key), params, op, cylinder, design)


def numeric_margins(controller: str, values: dict[str, Any], params: Params,
                    op: OperatingPoint, composite_gain: float = 1.0,
                    design: Params | None = None) -> LoopMargins:
    """Margins of cylinder ``op.cylinder``'s loop at ``op`` with the numerically linearised
    law (:func:`law_jacobians`) on both cylinders; as :func:`dtaas.linear.fast_margins`
    with the law's output scaled by ``composite_gain`` and the plant's dead-zone slope over
    the design model's."""
    omega, loop, a_cl = _loop(controller, values, params, op, composite_gain, design)
    pm, gm, w_gc, w_pc = margins_from_response(loop, omega)
    r = float(np.max(np.abs(np.linalg.eigvals(a_cl))))
    return LoopMargins(stable=r < 1.0 - STABILITY_TOLERANCE, phase_margin_deg=pm,
                       gain_margin_db=gm, crossover_rad_s=w_gc, phase_crossover_rad_s=w_pc,
                       max_pole_radius=r)


def numeric_loop_response(controller: str, values: dict[str, Any], params: Params,
                          op: OperatingPoint, composite_gain: float = 1.0,
                          design: Params | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(omega, L)``: the loop's frequency response [rad/s, -] on
    :func:`dtaas.linear.frequency_grid` (Bode and Nyquist figures)."""
    omega, loop, _ = _loop(controller, values, params, op, composite_gain, design)
    return omega, loop


def _loop(controller: str, values: dict[str, Any], params: Params, op: OperatingPoint,
          composite_gain: float, design: Params | None):
    """The grid, the loop response and the closed-loop state matrix at ``op``."""
    design = design or params
    extend = op.direction == "extend"
    ratio = ((params.valve.slope_upper / design.valve.slope_upper) if extend
             else (params.valve.slope_lower / design.valve.slope_lower))
    scale = composite_gain * ratio
    (ap, bp, cp, _), omega, z, pz = _plant_data(params, op)
    key = _key(values)
    laws = [_law_model(controller, key, params, op, c, design) for c in (0, 1)]
    kz = np.stack([scale * _response(law, z)[:, 0, :] for law in laws])     # (2, nz, 3)
    return omega, _loop_response(pz, op.cylinder, kz), _closed_loop(ap, bp, cp, laws, scale)


def _loop_response(pz: np.ndarray, i: int, kz: np.ndarray) -> np.ndarray:
    """``L(z) = -K_i P_i`` with the other loop closed (the formulas of
    :func:`dtaas.linear._loop_response`, for laws given by their responses ``kz`` (2, nz, 3)
    from ``x, p1, p2`` to the spool reference)."""
    j = 1 - i
    pj_i, pj_j = pz[:, 3 * j:3 * j + 3, i], pz[:, 3 * j:3 * j + 3, j]
    q = (kz[j] * pj_i).sum(axis=1) / (1.0 - (kz[j] * pj_j).sum(axis=1))
    y_j = pj_i + pj_j * q[:, None]
    back = (kz[j] * y_j).sum(axis=1)
    y_i = pz[:, 3 * i:3 * i + 3, i] + pz[:, 3 * i:3 * i + 3, j] * back[:, None]
    return -(kz[i] * y_i).sum(axis=1)


def _closed_loop(ap: np.ndarray, bp: np.ndarray, cp: np.ndarray,
                 laws: list[tuple[np.ndarray, ...]], scale: float) -> np.ndarray:
    """State matrix of the sampled plant with both laws closed: ``x_p' = Ap x_p + sum_c
    Bp_c scale (C_c x_c + D_c y_c)``, ``x_c' = A_c x_c + B_c y_c``, ``y_c = Cp_c x_p``."""
    n = ap.shape[0]
    sizes = [law[0].shape[0] for law in laws]
    out = np.zeros((n + sum(sizes),) * 2)
    out[:n, :n] = ap
    o = n
    for c, (ak, bk, ck, dk) in enumerate(laws):
        cpc, bpc = cp[3 * c:3 * c + 3], bp[:, c:c + 1] * scale
        out[:n, :n] += bpc @ dk @ cpc
        q = sizes[c]
        out[:n, o:o + q] = bpc @ ck
        out[o:o + q, :n] = bk @ cpc
        out[o:o + q, o:o + q] = ak
        o += q
    return out


__all__ = ["NUMERIC_LAWS", "SETTLE_S", "is_numeric", "law_jacobians", "numeric_loop_response",
           "numeric_margins"]
