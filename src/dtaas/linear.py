"""Linear analysis of the sampled loops on the linearised truth model (python-control).

The tuning's stability margins are computed here, on the plant the simulator integrates
rather than on the controllers' first-order design model:

* **Plant.** :func:`~dtaas.plant.model.rhs` linearised (central differences,
  :func:`~dtaas.plant.analysis.finite_difference_jacobian`) about an operating point
  (:func:`operating_points`): both chambers of both cylinders, the coupled platform, both
  spools; inputs the two spool references [fraction of full opening], outputs the measured
  position [m] and chamber pressures [Pa] of each cylinder. It holds the load resonance
  (12-26 Hz on the drawn plants), and the valve's flow gain and flow-pressure coefficient at
  the operating opening. Sampled with a zero-order hold at the controllers' rate, with the
  one-sample computation delay.
* **Controllers.** Each law's linear part from its cylinder's measurements to the spool
  reference it commands (:func:`controller_model`), including for the SMC and ASMC the
  division by the design gain ``g`` evaluated on the filtered pressures (the pressure
  feedback that cancels the valve's damping when unfiltered), and the active damping every
  law may add (:func:`damping_coefficients`: the high-passed load pressure).
* **Dead zone.** The command reaches the spool through the dead zone. The PID and the SMC
  see its slope beyond the band (gain 1 relative to it); the ASMC's dead-zone inverse followed
  by the dead zone has a local gain from 0 inside the smoothing band up to
  :func:`dead_zone_composite_gain_range`'s maximum (about 2.7 for the paper's 0.35 V) near its
  edges. The margins of a loop are taken at every gain of that range: the phase margin at
  gain 1 (beyond the band, where the loop spends its moves) and the gain margin left above
  the range's largest gain.
* **Loop at a time.** Cylinder ``i``'s loop is broken at its spool reference while the
  other cylinder's loop stays closed by its own controller (same law, same gains).

Margins come from :func:`control.stability_margins`; stability of the closed loop from the
poles of :func:`control.feedback`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from numba import njit, types
from numba.extending import intrinsic
from scipy.optimize import brentq

from .control.common import dead_zone_inverse
from .control.design import full_opening_speed, pack_design
from .errors import InputError
from .params import Params
from .plant.analysis import finite_difference_jacobian, steady_flow_state
from .plant.equilibrium import equilibrium_state
from .plant.layout import (CYLINDERS, K_G1, K_G2, K_WV, N_CYL_STATE, N_DIST, N_STATE, P1, P2,
                           V, X, XV, XVD, pack)
from .plant.model import friction_force

OPERATING_SPEED = 0.05    # m/s: rod speed of the operating points (5 x the Stribeck velocity)
HOLD_OPENING = 2.0e-3     # -: spool just off null at a hold (one-sided flow gains)
STABILITY_TOLERANCE = 1e-9   # a closed-loop pole at |z| >= 1 - this is not stable
FREQUENCY_POINTS = 2000      # log grid of the margins' frequency response


@dataclass(frozen=True)
class OperatingPoint:
    """Where the loops are linearised: both rods at mid stroke under their static loads.

    ``kind`` is ``"hold"`` (the valve just off null on the ``direction`` side, so that its
    one-sided flow gain applies while its flow-pressure coefficient is nearly 0, and friction
    linearised as its viscous part: a rod passing through the hold, the least damped state of
    the loop) or ``"moving"`` (cylinder ``cylinder`` moving steadily at
    :data:`OPERATING_SPEED`, the other at rest). ``state`` is the truth model's state (tuple
    of N_STATE floats, SI), ``opening`` the cylinder's spool position [fraction of full],
    ``design_speed`` the design model's full-opening speed ``g`` [m/s] at its chamber
    pressures (what the SMC and ASMC divide by), ``slope`` the dead zone's slope on that
    side [1/V].
    """
    kind: str                      # "hold" or "moving"
    cylinder: int                  # 0 front, 1 rear
    direction: str                 # "extend" or "retract"
    speed: float                   # m/s, signed (0 for a hold)
    opening: float
    p1: float                      # Pa
    p2: float                      # Pa
    design_speed: float            # m/s
    slope: float                   # 1/V
    state: tuple[float, ...]

    @property
    def name(self) -> str:
        return f"{CYLINDERS[self.cylinder]} {self.direction} ({self.kind})"


def _moving_state(params: Params, k: np.ndarray, y: np.ndarray, i: int, speed: float
                  ) -> np.ndarray:
    """``y`` with cylinder ``i`` moving steadily at ``speed`` [m/s] (at most half its
    full-opening speed): the spool opening and chamber pressures at which the valve and
    chamber flows carry that speed against the static load and the friction
    (:func:`~dtaas.plant.analysis.steady_flow_state`)."""
    load = (k[K_G1], k[K_G2])[i] + friction_force(speed, k)
    sign = 1.0 if speed > 0.0 else -1.0
    full = abs(steady_flow_state(params, sign, load)[0])
    speed = sign * min(abs(speed), 0.5 * full)     # a slow valve: half its full-open speed
    load = (k[K_G1], k[K_G2])[i] + friction_force(speed, k)
    opening = sign * brentq(lambda xv: steady_flow_state(params, sign * xv, load)[0] - speed,
                            1e-3, 1.0, xtol=1e-12, rtol=1e-12)
    _, p1, p2 = steady_flow_state(params, opening, load)
    o = i * N_CYL_STATE
    z = y.copy()
    z[o + V], z[o + P1], z[o + P2], z[o + XV] = speed, p1, p2, opening
    return z


def operating_points(params: Params | None = None) -> list[OperatingPoint]:
    """Each cylinder extending and retracting, at a hold and moving: eight points."""
    return list(_operating_points(params or Params()))


@functools.lru_cache(maxsize=8)
def _operating_points(params: Params) -> tuple[OperatingPoint, ...]:
    k = pack(params)
    d = pack_design(params)
    mid = 0.5 * params.cylinder.stroke
    rest = equilibrium_state(params, mid, mid)
    out = []
    for kind in ("hold", "moving"):
        for i in range(2):
            for direction, sign, slope in (("extend", 1.0, params.valve.slope_upper),
                                           ("retract", -1.0, params.valve.slope_lower)):
                if kind == "moving":
                    y = _moving_state(params, k, rest, i, sign * OPERATING_SPEED)
                else:
                    y = rest.copy()
                    y[i * N_CYL_STATE + XV] = sign * HOLD_OPENING
                o = i * N_CYL_STATE
                g = float(full_opening_speed(y[o + P1], y[o + P2], sign > 0.0, d))
                out.append(OperatingPoint(kind, i, direction, float(y[o + V]),
                                          float(y[o + XV]), float(y[o + P1]), float(y[o + P2]),
                                          g, slope, tuple(float(v) for v in y)))
    return tuple(out)


# ------------------------------------------------------------------------------- plant

def _held_commands(params: Params, y: np.ndarray) -> np.ndarray:
    """Commands [V] whose dead-zone output is each spool's position in ``y``."""
    v = params.valve
    u = np.zeros(2)
    for i in range(2):
        xv = y[i * N_CYL_STATE + XV]
        if xv > 0.0:
            u[i] = v.deadzone_upper + xv / v.slope_upper
        elif xv < 0.0:
            u[i] = v.deadzone_lower + xv / v.slope_lower
    return u


@functools.lru_cache(maxsize=32)
def plant_model(params: Params, op: OperatingPoint) -> control.StateSpace:
    """Continuous linearised truth model at ``op``: inputs the spool references of the front
    and rear valve [fraction of full opening], outputs ``x, p1, p2`` of the front then the
    rear cylinder [m, Pa, Pa]; states as :mod:`dtaas.plant.layout` (SI). Friction is
    linearised as its viscous part alone: the Coulomb and Stribeck parts are constant at speed,
    and their slope at rest is the smoothed stiction, which holds a still rod but not one that
    oscillates through the hold (taking it would damp every mode of a resting cylinder)."""
    y = np.array(op.state)
    k = pack(params.replace(friction={"coulomb": 0.0}))
    a = finite_difference_jacobian(y, _held_commands(params, y), np.zeros((2, N_DIST)), k)
    b = np.zeros((N_STATE, 2))
    c = np.zeros((6, N_STATE))
    for i in range(2):
        o = i * N_CYL_STATE
        b[o + XVD, i] = k[K_WV] ** 2          # spool: xv'' = wv^2 (xv_ref - xv) - ...
        for r, j in enumerate((X, P1, P2)):
            c[3 * i + r, o + j] = 1.0
    return control.ss(a, b, c, np.zeros((6, 2)),
                      inputs=["xv_ref[0]", "xv_ref[1]"],
                      outputs=[f"y[{n}]" for n in range(6)])


@functools.lru_cache(maxsize=32)
def sampled_plant(params: Params, op: OperatingPoint) -> control.StateSpace:
    """:func:`plant_model` sampled with a zero-order hold at the controllers' sample time.

    Inputs ``xv_cmd[0]``, ``xv_cmd[1]``: the spool references the controllers compute at a
    sample, which reach the valves one sample later when the plant has the computation
    delay; outputs as :func:`plant_model`.
    """
    ts = params.simulation.sample_time
    pd = control.c2d(plant_model(params, op), ts, method="zoh")
    if not params.sensors.computation_delay:
        return control.ss(pd, inputs=["xv_cmd[0]", "xv_cmd[1]"])
    delays = [control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], ts, inputs=[f"xv_cmd[{i}]"],
                         outputs=[f"xv_ref[{i}]"]) for i in range(2)]
    return control.interconnect([*delays, pd], inplist=["xv_cmd[0]", "xv_cmd[1]"],
                                outlist=[f"y[{n}]" for n in range(6)],
                                inputs=["xv_cmd[0]", "xv_cmd[1]"],
                                outputs=[f"y[{n}]" for n in range(6)])


# -------------------------------------------------------------------------- controllers

def reaching_law(controller: str, values: dict[str, Any]):
    """Speed ``r(|s|)`` [mm/s] a sliding law demands at ``|s|`` [mm], and its slope [1/s]."""
    phi, k3 = values["phi"], values["k3"]
    if controller == "smc":
        kl, eps = values["k2"] + k3, values["eps"]

        def speed(x):
            return kl * x + eps * min(x / phi, 1.0)

        def slope(x):
            return kl + (eps / phi if x <= phi else 0.0)
        return speed, slope
    al, be, eps, k2 = values["alpha"], values["beta"], values["eps"], values["k2"]

    def speed(x):
        return k3 * x + eps * x ** al * min(x / phi, 1.0) + k2 * x ** (1.0 + be)

    def slope(x):
        sw = (1.0 + al) * eps * x ** al / phi if x <= phi else al * eps * x ** (al - 1.0)
        return k3 + sw + (1.0 + be) * k2 * x ** be
    return speed, slope


def surface_slopes(controller: str, values: dict[str, Any], full_speed: float,
                   n: int = 16) -> list[tuple[float, float]]:
    """Tangent slopes ``K(|s|) = dr/ds`` [1/s] of a sliding law's reaching terms.

    ``r(s)`` is the speed [mm/s] a law demands for a sliding variable ``s`` [mm] (file units):
    SMC ``(k2 + k3) s + eps sat(s/phi)``, ASMC ``k3 s + eps |s|^alpha sat(s/phi)
    + k2 |s|^beta s``. Returned at ``|s| = 0``, on a geometric grid of ``n`` points from
    ``phi/100`` up to ``s_sat``, where ``r`` reaches the full-opening speed ``full_speed``
    [m/s] (beyond it the valve saturates and the incremental gain falls), and on both sides of
    the boundary-layer edge ``|s| = phi``. The margins are taken at the worst of them, so a
    gain that grows with ``|s|`` (the ASMC's power-rate term) is held to the same margins as
    a constant one.
    """
    speed, slope = reaching_law(controller, values)
    phi = values["phi"]
    v = full_speed * 1e3                                       # mm/s
    lo, hi = 0.0, phi
    while speed(hi) < v and hi < 1e6:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if speed(mid) < v else (lo, mid)
    top = max(hi, phi * (1.0 + 1e-9))
    grid = {0.0, phi, phi * (1.0 + 1e-9)} | set(np.geomspace(phi / 100.0, top, n).tolist())
    return [(x, slope(x)) for x in sorted(grid) if x <= top]



@njit(cache=True, error_model="numpy")
def _inverse_on_grid(xv, u_vr, u_vs, k_vr, k_vs, width):
    """:func:`~dtaas.control.common.dead_zone_inverse` [V] at every demanded opening of
    ``xv`` (compiled: the tuning evaluates it for every candidate)."""
    u = np.empty_like(xv)
    for i in range(xv.shape[0]):
        u[i] = dead_zone_inverse(xv[i], u_vr, u_vs, k_vr, k_vs, width)
    return u


def dead_zone_composite_gain_range(values: dict[str, Any], params: Params,
                                   design: Params | None = None) -> tuple[float, float]:
    """Smallest and largest local gain ``d xv_ref / d xv_d`` of the ASMC's dead-zone inverse
    (on the ``design`` model's breakpoints; default: the plant's) followed by the plant's dead
    zone: 0 well inside the smoothing band, 1 beyond it (for equal breakpoints), and a peak
    near its edges (where the inverse's blend already crosses the breakpoint while the
    demanded opening is still small). Without the inverse (PID, SMC,
    ``dead_zone_compensation = false``) the range is (1, 1) relative to the dead zone's slope
    beyond the band."""
    if not values.get("dead_zone_compensation", False):
        return 1.0, 1.0
    v, b = params.valve, (design or params).valve
    xv = np.linspace(-0.2, 0.2, 40001)
    u = _inverse_on_grid(xv, b.deadzone_lower, b.deadzone_upper, b.slope_lower, b.slope_upper,
                         float(values["dead_zone_width"]))
    out = np.where(u > v.deadzone_upper, v.slope_upper * (u - v.deadzone_upper),
                   np.where(u < v.deadzone_lower, v.slope_lower * (u - v.deadzone_lower), 0.0))
    gain = np.gradient(out, xv)
    return float(gain.min()), float(gain.max())


def _z(ts: float) -> control.TransferFunction:
    return control.tf([1.0, 0.0], [1.0], ts)


def _integral(ts: float) -> control.TransferFunction:
    """The laws' integral state at sample k, ``Ts sum_{j<k} e_j``: ``Ts / (z - 1)``."""
    return control.tf([ts], [1.0, -1.0], ts)


def _first_order_filter(tau: float, ts: float) -> control.TransferFunction:
    """Backward-Euler low pass of time constant ``tau`` [s] updated before use:
    ``a z / (z - (1 - a))``, ``a = Ts / (tau + Ts)``."""
    a = ts / (tau + ts)
    return control.tf([a, 0.0], [1.0, -(1.0 - a)], ts)


def sliding_speed_law(controller: str, values: dict[str, Any], ts: float,
                      surface_slope: float) -> control.TransferFunction:
    """``-d v_d / d x`` [1/s] of a sliding law's demanded rod speed ``v_d``:
    SMC ``k1 + K (1 + k1 I)``; ASMC ``k1 + (K + F) (1 + k1 I)`` with ``I`` the integral,
    ``K`` the reaching terms' slope at the point considered and ``F`` the observer seen as
    one Gaussian node at its centre (``h = 1``), ``F = gamma Ts / (z - (1 - sigma Ts))``
    (the weight update ``W += Ts (gamma s h - sigma W)``; 0 with ``observer = false``)."""
    k1 = values["k1"]
    observed = controller == "asmc" and values.get("observer", True)
    observer, outer = _slope_free_parts(k1, values["gamma"] if observed else None,
                                        values["sigma"] if observed else None, ts)
    inner = control.tf([surface_slope], [1.0], ts)
    if observer is not None:
        inner = inner + observer
    return k1 + inner * outer


@functools.lru_cache(maxsize=64)
def _slope_free_parts(k1: float, gamma: float | None, sigma: float | None, ts: float
                      ) -> tuple[control.TransferFunction | None, control.TransferFunction]:
    """The parts of :func:`sliding_speed_law` that do not depend on the slope ``K``, built once
    for all the slopes of a law: the observer ``F`` (``None`` without one; ``gamma``
    [1/s^2], ``sigma`` [1/s]) and ``1 + k1 I`` (``k1`` [1/s])."""
    observer = (None if gamma is None else
                control.tf([gamma * ts], [1.0, -(1.0 - sigma * ts)], ts))
    return observer, 1 + k1 * _integral(ts)


def adrc_speed_law(values: dict[str, Any], ts: float) -> control.TransferFunction:
    """``-d v_d / d x`` [1/s] of the ADRC (:mod:`dtaas.control.adrc`): its observer and law
    as one linear system from the measured position to the demanded speed, in the observer
    states after their update ``a = z1``, ``b = z2`` and the previous demanded speed ``v``
    (which the observer is fed, the design gain cancelling in the linearisation)::

        a_k = (1 - Ts l1) a + Ts b + Ts v + Ts l1 x_k      (l1 = 2 omega_o)
        b_k = -Ts l2 a + b + Ts l2 x_k                     (l2 = omega_o^2)
        v_k = -omega_c a_k - b_k
    """
    wc, wo = values["omega_c"], values["omega_o"]
    l1, l2 = 2.0 * wo, wo * wo
    a = np.array([[1.0 - ts * l1, ts, ts], [-ts * l2, 1.0, 0.0], [0.0, 0.0, 0.0]])
    b = np.array([[ts * l1], [ts * l2], [0.0]])
    a[2] = -wc * a[0] - a[1]                      # v_k in the previous states ...
    b[2] = -wc * b[0] - b[1]                      # ... and the new measurement
    return -control.tf(control.ss(a, b, a[2:3], b[2:3], ts))


def _damping_path(tau: float, ts: float) -> control.TransferFunction:
    """The active damping's high pass: the load pressure minus its low pass
    (:func:`_first_order_filter`, time constant ``tau`` [s]),
    ``(1 - a)(z - 1) / (z - (1 - a))``."""
    a = ts / (tau + ts)
    return control.tf([1.0 - a, -(1.0 - a)], [1.0, -(1.0 - a)], ts)


def damping_coefficients(values: dict[str, Any], params: Params, op: OperatingPoint,
                         design: Params | None = None) -> tuple[float, float, float]:
    """``(0, d_p1, d_p2)``: the active damping's part of ``d xv_cmd`` per Pa of ``p1``, ``p2``
    through the high pass ``H`` (:func:`_damping_path`), ``-k_v k_d (1, -n)``: ``k_d`` the
    damping gain [V/Pa], ``n`` the design model's area ratio, ``k_v`` the plant's dead-zone
    slope on the operating side (the damping's volts reach the valve after any dead-zone
    inverse); zeros without damping."""
    k = values.get("damping_gain", 0.0) * 1.0e-6                  # V/MPa -> V/Pa
    if k == 0.0:
        return 0.0, 0.0, 0.0
    cyl = (design or params).cylinder
    slope = params.valve.slope_upper if op.direction == "extend" else params.valve.slope_lower
    return 0.0, -slope * k, slope * k * cyl.area_rod / cyl.area_cap


def _key(values: dict[str, Any]) -> tuple:
    return tuple(sorted((k, v) for k, v in values.items()))


def _pressure_path(controller: str, pressure_filter: float | None, ts: float
                   ) -> control.TransferFunction:
    """The law's pressure filter ``F``: first order of time constant ``pressure_filter`` [s]
    with unit gain (SMC, ASMC); 0 for the PID, which has no pressure input."""
    if controller == "pid":
        return control.tf([0.0], [1.0], ts)
    return _first_order_filter(pressure_filter, ts)


@functools.lru_cache(maxsize=256)
def _law_parts(controller: str, key: tuple, ts: float, surface_slope: float | None
               ) -> tuple[control.TransferFunction, control.TransferFunction]:
    """``(S, F)``: the law's path from the position (PID: ``kp + ki I + kd D`` [V/m]; SMC and
    ASMC: :func:`sliding_speed_law` [1/s]) and the pressure filter (:func:`_pressure_path`)."""
    values = dict(key)
    if controller == "pid":
        kp, ki, kd = (values["kp"] * 1e3, values["ki"] * 1e3, values["kd"] * 1e3)   # SI
        a = ts / (values["derivative_filter"] + ts)
        deriv = control.tf([a / ts, -a / ts], [1.0, -(1.0 - a)], ts)
        return kp + ki * _integral(ts) + kd * deriv, _pressure_path(controller, None, ts)
    if controller == "adrc":
        return (adrc_speed_law(values, ts),
                _pressure_path(controller, values["pressure_filter"], ts))
    if controller not in ("smc", "asmc"):
        raise InputError(f"unknown controller {controller!r}; allowed: pid, smc, asmc, adrc "
                         f"(arc: dtaas.linear_law)")
    if surface_slope is None:
        surface_slope = reaching_law(controller, values)[1](values["phi"])
    return (sliding_speed_law(controller, values, ts, surface_slope),
            _pressure_path(controller, values["pressure_filter"], ts))


def law_coefficients(controller: str, values: dict[str, Any], params: Params,
                     op: OperatingPoint, cylinder: int, composite_gain: float = 1.0,
                     design: Params | None = None) -> tuple[float, float, float]:
    """``(c_x, c_p1, c_p2)`` of :func:`controller_model`: ``d xv_cmd = c_x S dx + (c_p1 dp1 +
    c_p2 dp2) F`` with ``(S, F)`` from :func:`_law_parts`, at ``op`` for ``cylinder``.

    ``params`` is the plant, ``design`` what the law believes (default: the plant). A
    cylinder at rest in ``op`` (not the moving one) is taken at its own hold on the same side
    (no demanded speed, so no pressure feedback); its design gain from its pressures. The
    command reaches the spool through the plant's dead-zone slope: the SMC and ASMC divide by
    the design model's, so their gain carries the ratio of the two.
    """
    design = design or params
    extend = op.direction == "extend"
    slope = params.valve.slope_upper if extend else params.valve.slope_lower
    if controller == "pid":
        return -slope, 0.0, 0.0
    d = pack_design(design)
    o = cylinder * N_CYL_STATE
    p1, p2 = op.state[o + P1], op.state[o + P2]
    g0 = float(full_opening_speed(p1, p2, extend, d))
    xv_d = op.state[o + V] / g0
    step = 1e3                                                     # Pa
    dg1 = (full_opening_speed(p1 + step, p2, extend, d)
           - full_opening_speed(p1 - step, p2, extend, d)) / (2 * step)
    dg2 = (full_opening_speed(p1, p2 + step, extend, d)
           - full_opening_speed(p1, p2 - step, extend, d)) / (2 * step)
    leak = design.cylinder.internal_leakage / design.cylinder.area_cap
    gain = (composite_gain if controller in ("asmc", "adrc") else 1.0) * slope / (
        design.valve.slope_upper if extend else design.valve.slope_lower)
    return -gain / g0, gain / g0 * (leak - xv_d * dg1), gain / g0 * (-leak - xv_d * dg2)


def controller_model(controller: str, values: dict[str, Any], params: Params,
                     op: OperatingPoint, cylinder: int, surface_slope: float | None = None,
                     composite_gain: float = 1.0, design: Params | None = None
                     ) -> control.StateSpace:
    """A law's linearisation at ``op``: from its cylinder's measured ``x, p1, p2`` [m, Pa, Pa]
    to the spool reference it commands [fraction of full opening], ``d xv_cmd / d y``.

    * PID: ``-k_v (kp + ki I + kd D)`` on ``x`` (D the filtered derivative), ``k_v`` the
      dead zone's slope on the operating side; no pressure input.
    * SMC, ASMC: the demanded speed ``v_d`` divided by the design gain ``g`` of the filtered
      pressures ``p_f = F p``: ``d xv = (d v_d - xv_d d g) / g`` with ``xv_d = v_d / g`` the
      demanded opening at the operating point and ``d g = (dg/dp1 d p1f + dg/dp2 d p2f)``;
      ``v_d`` also holds the drift ``-f = Ci (p1f - p2f) / A1``. The ASMC's output is scaled
      by ``composite_gain`` (:func:`dead_zone_composite_gain_range`).
    * Every law: the active damping's high pass on ``p1``, ``p2`` (:func:`damping_coefficients`).
    ``surface_slope`` [1/s]: the reaching terms' slope (default: at ``|s| = phi``);
    ``design``: what the law believes (default: the plant ``params``).
    """
    ts = params.simulation.sample_time
    s_path, f_path = _law_parts(controller, _key(values), ts, surface_slope)
    cx, c1, c2 = law_coefficients(controller, values, params, op, cylinder, composite_gain,
                                  design)
    parts = [cx * s_path, c1 * f_path, c2 * f_path]
    _, e1, e2 = damping_coefficients(values, params, op, design)
    if e1 != 0.0:
        h_path = _damping_path(values["damping_filter"], ts)
        parts[1:] = [c1 * f_path + e1 * h_path, c2 * f_path + e2 * h_path]
    return _row(parts,
                dict(inputs=[f"y[{3 * cylinder + r}]" for r in range(3)],
                     outputs=[f"xv_cmd[{cylinder}]"]))


def _row(parts: list[control.TransferFunction], names: dict) -> control.StateSpace:
    """The 1 x 3 state-space system ``[K_x, K_p1, K_p2]`` from its three SISO parts."""
    ts = parts[0].dt
    blocks = control.append(*[control.ss(p) for p in parts])
    return control.ss(control.ss([], [], [], np.ones((1, 3)), ts) * blocks, **names)


# ------------------------------------------------------------------------------- loops

@dataclass(frozen=True)
class LoopMargins:
    """Margins of one loop broken at one cylinder's spool reference (negative feedback).

    ``phase_margin_deg`` is read at the loop's first (lowest) gain crossover, where the
    tracking bandwidth is set; a resonance peak that rises above ``|L| = 1`` at higher
    frequency is judged by ``stable`` and ``gain_margin_db``, the smallest distance in dB
    from ``|L|`` to 1 over every phase crossover (an upper margin where ``|L| < 1``, a lower
    one where ``|L| > 1``), resonances included.
    """
    stable: bool                  # every closed-loop pole inside the unit circle
    phase_margin_deg: float       # inf if |L| never crosses 1
    gain_margin_db: float         # inf if the phase never crosses -180 deg
    crossover_rad_s: float        # first gain crossover (nan if none)
    phase_crossover_rad_s: float  # where the gain margin is read (nan if none)
    max_pole_radius: float        # of the closed loop

    def meets(self, pm_min: float, gm_min: float) -> bool:
        return (self.stable and self.phase_margin_deg >= pm_min
                and self.gain_margin_db >= gm_min)


def frequency_grid(ts: float, n: int = FREQUENCY_POINTS) -> np.ndarray:
    """Log-spaced frequencies [rad/s] from 1e-3 rad/s up to the Nyquist frequency."""
    return np.geomspace(1e-3, math.pi / ts, n)


def _wrap180(deg):
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


_DEGREES = 180.0 / math.pi      # what np.degrees multiplies by
_LN10 = math.log(10.0)          # |L| in dB = 20 ln|L| / ln 10


@njit(cache=True, error_model="numpy")
def _sign(x):
    """``np.sign`` of a float (NaN stays NaN)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x * 0.0


@njit(cache=True, error_model="numpy")
def _crossings(lm, angle):
    """The crossings :func:`margins_from_response` reads, from ``lm = ln|L|`` and the
    wrapped phase ``angle`` [rad] on the grid (compiled; the same operations in the same
    order as ``np.unwrap``, ``np.degrees`` and the array expressions they replace, so the
    result is the same bit for bit).

    Returns ``(i_gc, f_gc, pm_deg, gm_db, i_pc, f_pc)``: the first gain crossover between
    grid points ``i_gc`` and ``i_gc + 1`` at fraction ``f_gc`` (``i_gc = -1``: none) with the
    phase there plus 180 deg, not yet wrapped; the smallest distance [dB] of ``|L|`` from 1 over
    every phase crossover, between ``i_pc`` and ``i_pc + 1`` at ``f_pc`` (``inf``, -1: none).
    """
    n = lm.shape[0]
    ph = np.empty(n)                                   # unwrapped phase [deg]
    ph[0] = angle[0] * _DEGREES
    correction = 0.0
    for k in range(n - 1):
        dd = angle[k + 1] - angle[k]
        # a float % as Python's and NumPy's: fmod, moved to the sign of the divisor
        ddmod = (dd - (-math.pi)) % (2.0 * math.pi) + (-math.pi)
        if ddmod == -math.pi and dd > 0.0:
            ddmod = math.pi
        fix = 0.0 if abs(dd) < math.pi else ddmod - dd
        correction = fix if k == 0 else correction + fix
        ph[k + 1] = (angle[k + 1] + correction) * _DEGREES
    i_gc, f_gc, pm_deg = -1, math.nan, math.nan
    for i in range(n - 1):
        if _sign(lm[i]) != _sign(lm[i + 1]):
            f_gc = lm[i] / (lm[i] - lm[i + 1])
            i_gc, pm_deg = i, ph[i] + f_gc * (ph[i + 1] - ph[i]) + 180.0
            break
    gm, i_pc, f_pc = math.inf, -1, math.nan
    for i in range(n - 1):
        q0, q1 = (ph[i] + 180.0) / 360.0, (ph[i + 1] + 180.0) / 360.0
        k0, k1 = np.floor(q0), np.floor(q1)             # floats, as NumPy's (NaN stays)
        if k0 != k1:
            f = ((k1 if k1 > k0 else k0) - q0) / (q1 - q0)
            db = abs(lm[i] + f * (lm[i + 1] - lm[i])) * 20.0 / _LN10
            if db < gm:
                gm, i_pc, f_pc = db, i, f
    return i_gc, f_gc, pm_deg, gm, i_pc, f_pc


def margins_from_response(response: np.ndarray, omega: np.ndarray) -> tuple[float, ...]:
    """``(pm_deg, gm_db, w_gc, w_pc)`` of a loop's frequency response ``L(exp(j w Ts))`` on
    the grid ``omega`` [rad/s]: crossings located between grid points by interpolation in
    log frequency (phase unwrapped along the grid), as :class:`LoopMargins` defines them."""
    lm = np.log(np.abs(response))
    i_gc, f_gc, pm_deg, gm, i_pc, f_pc = _crossings(lm, np.angle(response))
    pm, w_gc = math.inf, math.nan
    if i_gc >= 0:
        pm = float(_wrap180(pm_deg))
        w_gc = float(omega[i_gc] * (omega[i_gc + 1] / omega[i_gc]) ** f_gc)
    w_pc = math.nan if i_pc < 0 else float(omega[i_pc] * (omega[i_pc + 1] / omega[i_pc]) ** f_pc)
    last = response[-1]                 # at Nyquist a real negative L is a phase crossover
    if abs(last.imag) <= 1e-9 * abs(last) and last.real < 0.0:
        db = abs(20.0 * math.log10(-last.real))
        if db < gm:
            gm, w_pc = db, float(omega[-1])
    return pm, gm, w_gc, w_pc


def _state_space(sys) -> tuple[np.ndarray, ...]:
    ss = control.ss(sys)
    return (np.asarray(ss.A, float), np.asarray(ss.B, float), np.asarray(ss.C, float),
            np.asarray(ss.D, float))


def _response(abcd: tuple[np.ndarray, ...], z: np.ndarray) -> np.ndarray:
    """``C (zI - A)^-1 B + D`` at every ``z``: shape (len(z), outputs, inputs)."""
    a, b, c, d = abcd
    if a.shape[0] == 0:
        return np.broadcast_to(d, (len(z),) + d.shape).astype(complex)
    m = z[:, None, None] * np.eye(a.shape[0]) - a
    return c @ np.linalg.solve(m, np.broadcast_to(b, (len(z),) + b.shape)) + d


@functools.lru_cache(maxsize=8)
def _frequency_points(ts: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`frequency_grid` [rad/s] and its points ``z = exp(j w Ts)`` on the unit circle,
    computed once per sample time ``ts`` [s] (read-only: every cached response shares them)."""
    omega = frequency_grid(ts)
    z = np.exp(1j * omega * ts)
    omega.flags.writeable = z.flags.writeable = False
    return omega, z


@functools.lru_cache(maxsize=32)
def _plant_data(params: Params, op: OperatingPoint) -> tuple:
    """The sampled plant's matrices and its frequency response on :func:`frequency_grid`."""
    abcd = _state_space(sampled_plant(params, op))
    omega, z = _frequency_points(params.simulation.sample_time)
    return abcd, omega, z, _response(abcd, z)


def _system_data(sys: control.TransferFunction, ts: float) -> tuple:
    """State-space matrices of a SISO law part and its response on :func:`_frequency_points`
    (shape (len(grid),))."""
    abcd = _state_space(sys)
    return abcd, _response(abcd, _frequency_points(ts)[1])[:, 0, 0]


@functools.lru_cache(maxsize=16)
def _filter_data(controller: str, pressure_filter: float | None, ts: float) -> tuple:
    """:func:`_system_data` of :func:`_pressure_path`: keyed on the filter alone, so every
    candidate of a tuning with the same (fixed) ``pressure_filter`` [s] shares it."""
    return _system_data(_pressure_path(controller, pressure_filter, ts), ts)


@functools.lru_cache(maxsize=16)
def _damping_data(tau: float, ts: float) -> tuple:
    """:func:`_system_data` of :func:`_damping_path` (time constant ``tau`` [s])."""
    return _system_data(_damping_path(tau, ts), ts)


@functools.lru_cache(maxsize=256)
def _law_data(controller: str, key: tuple, ts: float, surface_slope: float | None) -> tuple:
    """State-space matrices and responses on :func:`_frequency_points` of :func:`_law_parts`:
    ``((S_abcd, F_abcd), (S(z), F(z)))``."""
    s_abcd, s_z = _system_data(_law_parts(controller, key, ts, surface_slope)[0], ts)
    f_abcd, f_z = _filter_data(controller, dict(key).get("pressure_filter"), ts)
    return (s_abcd, f_abcd), (s_z, f_z)


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``fma``)."""
    def codegen(context, builder, signature, args):
        return builder.fma(*args)
    return types.float64(types.float64, types.float64, types.float64), codegen


@njit(cache=True, error_model="numpy")
def _cmul(a, b):
    """``a * b`` rounded as NumPy's complex multiply rounds it (with fused multiply-adds:
    NumPy's SIMD loop), so the compiled loop response equals the array expression bit for
    bit."""
    return complex(_fma(a.real, b.real, -(a.imag * b.imag)),
                   _fma(a.real, b.imag, a.imag * b.real))


@njit(cache=True, error_model="numpy")
def _cdiv(a, b):
    """``a / b`` rounded as NumPy's complex divide rounds it (Smith's method, multiplying by
    the reciprocal of the scaled denominator)."""
    if abs(b.real) >= abs(b.imag):
        rat = b.imag / b.real
        scl = 1.0 / (b.real + b.imag * rat)
        return complex((a.real + a.imag * rat) * scl, (a.imag - a.real * rat) * scl)
    rat = b.real / b.imag
    scl = 1.0 / (b.imag + b.real * rat)
    return complex((a.real * rat + a.imag) * scl, (a.imag * rat - a.real) * scl)


@njit(cache=True, error_model="numpy")
def _loop_response(pz, i, coef, s_z, f_z, damp, h_z):
    """``L(z) = -K_i P_i`` of cylinder ``i``'s loop with the other loop closed, at every
    frequency of the grid (compiled: the tuning evaluates thousands of loops).

    ``pz`` (len(grid), 6, 2): the sampled plant's response from the spool commands to
    ``x, p1, p2`` of each cylinder [m, Pa per unit opening]; ``coef`` (2, 3): each cylinder's
    :func:`law_coefficients`; ``s_z``, ``f_z``: the responses of the law's position path and
    pressure filter. Law of cylinder ``c``: ``K_c = coef[c] * (S, F, F)``, plus
    ``damp[c] * (0, H, H)`` with ``h_z`` the damping's high pass where ``damp`` (2, 3,
    :func:`damping_coefficients`) is not all zero. The other cylinder
    ``j``'s outputs with its loop closed: ``y_j = (I - a K_j)^-1 c`` with ``a = P[j, j]``,
    ``c = P[j, i]`` (Sherman-Morrison, ``K_j`` a rank-one loop); cylinder ``i``'s:
    ``y_i = P[i, i] + P[i, j] K_j y_j``. Every product, quotient and sum in the order and
    rounding of NumPy's array expression of the same formulas (:func:`_cmul`, :func:`_cdiv`).
    """
    j = 1 - i
    out = np.empty(pz.shape[0], dtype=np.complex128)
    ki = np.empty(3, dtype=np.complex128)
    kj = np.empty(3, dtype=np.complex128)
    y_j = np.empty(3, dtype=np.complex128)
    damped = np.any(damp != 0.0)
    for k in range(pz.shape[0]):
        for r in range(3):
            part = s_z[k] if r == 0 else f_z[k]
            ki[r] = _cmul(complex(coef[i, r], 0.0), part)
            kj[r] = _cmul(complex(coef[j, r], 0.0), part)
            if damped and r > 0:
                ki[r] += _cmul(complex(damp[i, r], 0.0), h_z[k])
                kj[r] += _cmul(complex(damp[j, r], 0.0), h_z[k])
        num = (_cmul(kj[0], pz[k, 3 * j, i]) + _cmul(kj[1], pz[k, 3 * j + 1, i])
               + _cmul(kj[2], pz[k, 3 * j + 2, i]))
        den = (_cmul(kj[0], pz[k, 3 * j, j]) + _cmul(kj[1], pz[k, 3 * j + 1, j])
               + _cmul(kj[2], pz[k, 3 * j + 2, j]))
        q = _cdiv(num, complex(1.0 - den.real, 0.0 - den.imag))
        for r in range(3):
            y_j[r] = pz[k, 3 * j + r, i] + _cmul(pz[k, 3 * j + r, j], q)
        back = _cmul(kj[0], y_j[0]) + _cmul(kj[1], y_j[1]) + _cmul(kj[2], y_j[2])
        total = _cmul(ki[0], pz[k, 3 * i, i] + _cmul(pz[k, 3 * i, j], back))
        for r in range(1, 3):
            total += _cmul(ki[r], pz[k, 3 * i + r, i] + _cmul(pz[k, 3 * i + r, j], back))
        out[k] = complex(-total.real, -total.imag)
    return out


@njit(cache=True, error_model="numpy")
def _close_block(a_cl, o, ap_n, bp, cp, cyl, r, ak, bk, ck, dk, scale):
    """Write law block ``r`` of cylinder ``cyl`` (matrices ``ak .. dk``, output scaled by
    ``scale``, input ``y = cp[3 cyl + r] x_p``) into the closed-loop matrix ``a_cl`` at state
    offset ``o``; returns the next offset. Each entry is the one product NumPy's outer
    products (BLAS ``gemm``) form, added in the same order; ``+ 0.0`` turns a product of
    ``-0.0`` into ``+0.0`` as ``gemm``'s zeroed accumulator does."""
    t = scale * dk[0, 0]
    for a in range(ap_n):
        bt = t * bp[a, cyl]
        for b in range(ap_n):
            a_cl[a, b] += bt * cp[3 * cyl + r, b] + 0.0
    q = ak.shape[0]
    for a in range(q):
        for b in range(q):
            a_cl[o + a, o + b] = ak[a, b]
        for b in range(ap_n):
            a_cl[o + a, b] = bk[a, 0] * cp[3 * cyl + r, b] + 0.0
    for a in range(ap_n):
        sb = scale * bp[a, cyl]
        for b in range(q):
            a_cl[a, o + b] = sb * ck[0, b] + 0.0
    return o + q


@njit(cache=True, error_model="numpy")
def _closed_loop_matrix(ap, bp, cp, a_s, b_s, c_s, d_s, a_f, b_f, c_f, d_f, coef,
                        a_h, b_h, c_h, d_h, damp):
    """State matrix of the sampled plant ``(ap, bp, cp)`` with both cylinders' laws closed
    (compiled). The law of cylinder ``c`` acts on ``y_c = cp[3c:3c+3] x_p`` through its blocks
    ``(S, F, F)`` scaled by ``coef[c]``, and where ``damp`` is not all zero the damping's
    ``(H, H)`` on the pressures scaled by ``damp[c, 1:]``:
    ``x_p' = Ap x_p + Bp_c (C_k x_k + D_k y_c)``, ``x_k' = A_k x_k + B_k y_c``."""
    n = ap.shape[0]
    damped = np.any(damp != 0.0)
    size = n + 2 * (a_s.shape[0] + 2 * a_f.shape[0] + (2 * a_h.shape[0] if damped else 0))
    a_cl = np.zeros((size, size))
    a_cl[:n, :n] = ap
    o = n
    for cyl in range(2):
        o = _close_block(a_cl, o, n, bp, cp, cyl, 0, a_s, b_s, c_s, d_s, coef[cyl, 0])
        for r in (1, 2):
            o = _close_block(a_cl, o, n, bp, cp, cyl, r, a_f, b_f, c_f, d_f, coef[cyl, r])
        if damped:
            for r in (1, 2):
                o = _close_block(a_cl, o, n, bp, cp, cyl, r, a_h, b_h, c_h, d_h, damp[cyl, r])
    return a_cl


def fast_margins(controller: str, values: dict[str, Any], params: Params, op: OperatingPoint,
                 surface_slope: float | None = None, composite_gain: float = 1.0,
                 design: Params | None = None) -> LoopMargins:
    """:func:`loop_margins` of :func:`loop_transfer`, computed from the cached plant and law
    responses with compiled loops (:func:`_loop_response`, :func:`_closed_loop_matrix`; about
    0.2 ms instead of 0.1-0.3 s: the tuning evaluates thousands of loops).
    tests/test_linear.py checks that both agree. ``design``: what the laws believe (default:
    the plant ``params``)."""
    (ap, bp, cp, _), omega, _, pz = _plant_data(params, op)
    ts = params.simulation.sample_time
    (s_ss, f_ss), (s_z, f_z) = _law_data(controller, _key(values), ts, surface_slope)
    coef = np.array([law_coefficients(controller, values, params, op, c, composite_gain,
                                      design) for c in (0, 1)])
    damp = np.array([damping_coefficients(values, params, op, design)] * 2)
    h_ss, h_z = _damping_data(values.get("damping_filter", 1.0), ts)   # (any, if undamped)
    pm, gm, w_gc, w_pc = margins_from_response(
        _loop_response(pz, op.cylinder, coef, s_z, f_z, damp, h_z), omega)
    a_cl = _closed_loop_matrix(ap, bp, cp, *s_ss, *f_ss, coef, *h_ss, damp)
    r = float(np.max(np.abs(np.linalg.eigvals(a_cl))))
    return LoopMargins(stable=r < 1.0 - STABILITY_TOLERANCE, phase_margin_deg=pm,
                       gain_margin_db=gm, crossover_rad_s=w_gc, phase_crossover_rad_s=w_pc,
                       max_pole_radius=r)


def loop_transfer(controller: str, values: dict[str, Any], params: Params,
                  op: OperatingPoint, surface_slope: float | None = None,
                  composite_gain: float = 1.0, design: Params | None = None
                  ) -> control.StateSpace:
    """``L = -K_i P_i`` of ``op``'s cylinder ``i`` with the other loop closed by its own
    law (same gains, same slope and composite gain), as a discrete state-space system;
    ``params`` is the plant, ``design`` what the laws believe (default: the plant)."""
    i, j = op.cylinder, 1 - op.cylinder
    plant = sampled_plant(params, op)
    own = control.ss(controller_model(controller, values, params, op, i, surface_slope,
                                      composite_gain, design), outputs=["loop_out"])
    other = controller_model(controller, values, params, op, j, surface_slope, composite_gain,
                             design)
    # signals of the same name connect: the plant's outputs to both laws, the other law to
    # its valve; cylinder i's valve input and its law's output stay open
    g = control.interconnect([plant, own, other], inplist=[f"xv_cmd[{i}]"],
                             outlist=["loop_out"], inputs=["in"], outputs=["out"],
                             check_unused=False)
    return -g


def loop_margins(loop: control.StateSpace) -> LoopMargins:
    """Margins of a discrete SISO loop by python-control: :func:`control.stability_margins`
    (every crossing, on the frequency response over :func:`frequency_grid`: the polynomial
    method is ill-conditioned for these loops, with integrators, pressure states of 1e7 Pa
    and a 270 Hz spool pole) and the closed loop's poles from :func:`control.feedback`."""
    omega = frequency_grid(loop.dt)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(control.frd(loop, omega),
                                                      returnall=True)
    first = int(np.argmin(wgc)) if len(wgc) else None
    gms = [abs(20.0 * math.log10(g)) for g in gm if np.isfinite(g) and g > 0]
    poles = control.feedback(loop, 1).poles()
    r = float(np.max(np.abs(poles))) if poles.size else 0.0
    return LoopMargins(stable=r < 1.0 - STABILITY_TOLERANCE,
                       phase_margin_deg=math.inf if first is None else float(pm[first]),
                       gain_margin_db=min(gms) if gms else math.inf,
                       crossover_rad_s=math.nan if first is None else float(wgc[first]),
                       phase_crossover_rad_s=(float(wpc[int(np.argmin(
                           [abs(math.log(g)) for g in gm]))]) if gms else math.nan),
                       max_pole_radius=r)
