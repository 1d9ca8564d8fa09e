"""Independent checks of the margins dtaas reports and the tuning constrains (issue 27, item 2).

What dtaas computes (``dtaas.tuning.design_margins``: ``dtaas.linear.fast_margins`` for the
analytic laws, ``dtaas.linear_law.numeric_margins`` for the ARC and the ASMC's second check)
is compared with a path that shares none of its loop code:

* **Plant.** Only the continuous linearised truth model (``dtaas.linear.plant_model``: the
  matrices) and the operating points are taken from dtaas. The zero-order hold is done here
  (``scipy.linalg.expm`` of the augmented matrix, in scaled coordinates: pressures in MPa),
  and the one-sample computation delay added as two states.
* **Laws.** Each law's linearisation is written here as a state-space system, state by state,
  from the difference equations of the law modules (``dtaas/control/*.py``: PID, SMC, ASMC
  with the observer as one node at ``h = 1``, ADRC, ARC) and of the kernel's active damping,
  with the design model's gain ``g`` and its pressure gradient derived by hand from the
  docstrings of ``dtaas.control.design``. The ASMC's composite adaptation, which has no
  analytic model in dtaas either, is the compiled law linearised here by central differences
  (with dtaas's documented steps for the margins; with others for the Jacobians).
* **Loop.** ``control.append`` / ``control.series`` / ``control.feedback``: both laws on the
  sampled plant, the other cylinder's loop closed, ``L = -T_ii``.
* **Margins.** Read here at the exact crossings (the frequency response on a grid only
  brackets them; ``brentq`` on ``ln|L|`` and on ``Im L`` finds them), cross-checked with
  ``control.stability_margins`` on a fine grid; stability from the poles of
  ``control.feedback(L, 1)``.

The margins are held to the issue's 0.05 deg / 0.02 dB; every other tolerance is three times
the agreement measured (given beside each). None is loosened to pass: what does not agree is
named, each as a strict xfail that fails once dtaas is fixed:

* ``GRID_LIMITED``: loops whose reported gain margin is off by up to 0.16 dB because dtaas
  reads its crossings on a 2000-point grid (``test_grid_limited_loops``);
* the numeric laws (ARC, the ASMC's composite adaptation) are linearised without the kernel's
  active damping (``test_numeric_laws_see_the_active_damping``); with it the tuned ARC misses
  the 6 dB gain margin (``test_tuned_gains_meet_the_constraints_by_the_independent_path``);
* the numeric ASMC at a cylinder at rest is linearised across a kink, so that it depends on
  the difference step (``test_numeric_asmc_at_a_held_cylinder_does_not_depend_on_the_step``);
* dtaas's sampled plant is inaccurate below 0.1 rad/s, where no margin is read
  (``test_dtaas_sampled_plant_tends_to_the_continuous_one_at_low_frequency``).
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from scipy.linalg import expm, matrix_balance, schur
from scipy.optimize import brentq, minimize_scalar

from dtaas import linear as L
from dtaas.control import layout as CL
from dtaas.control.design import pack_design
from dtaas.control.gains import GainSet, builtin_gains, load_gains
from dtaas.control.kernel import controller_step
from dtaas.linear_law import (ABSOLUTE_STEP, RELATIVE_STEP, SETTLE_S, STEPS,
                              law_jacobians)
from dtaas.params import Params
from dtaas.plant.layout import N_CYL_STATE, P1, P2, V, X, XVD
from dtaas.tuning import GM_MIN_DB, PM_MIN_DEG, design_margins

GAIN_SETS = ("tuned", "paper")
LAWS = ("pid", "smc", "asmc", "adrc", "arc")
MM = 1.0e-3

# --- tolerances (measured agreement in the comments; "3 x" = three times the achieved) ----
# (a) margins of every loop against design_margins: the target. Achieved, where
#     dtaas's 2000-point grid resolves the loop: PID, SMC, ASMC (analytic and numeric), ARC
#     3e-4 deg / 3e-4 dB; ADRC 5e-3 deg / 6e-3 dB (dtaas's ADRC model leaves the pressure terms
#     of the observer's model speed out: adrc_speed_law); the paper ARC's front holds 0.018 dB
#     and the tuned ASMC's rear holds 0.015 dB (the grid, as GRID_LIMITED, but inside 0.02).
PM_TOL_DEG = 0.05
GM_TOL_DB = 0.02
POLE_TOL = 7.5e-7       # largest closed-loop |pole|: 3 x 2.5e-7 (paper ADRC), else <= 1e-8
# (b) the numeric laws' Jacobians, entry by entry, against the differences taken here:
JACOBIAN_TOL = {"arc": 3.5e-6,     # 3 x 1.2e-6: the rounding of the differences
                "asmc": 2.7e-3}    # 3 x 9.1e-4: dtaas's step on x meets |s|^alpha (see test)
HAND_ARC_TOL = 1.0e-5   # hand-derived ARC against the differences of its step: 3 x 3.3e-6
ROOT_TOL = 1.5e-5       # deg and dB: crossings read here against control.stability_margins
#                         on the binding loops: 3 x 4.8e-6
GRID_CHECK_TOL = 2.2e-3  # dB: GRID_LIMITED loops read by control.stability_margins (3 x
#                          7.5e-4) and by dtaas on a 20 times finer grid (1.4e-4)
PLANT_TOL = 6.3e-7      # sampled plant against dtaas's, 1 rad/s to Nyquist: 3 x 2.1e-7
LOW_TOL = 1.4e-4        # sampled plant against the continuous one below 0.01 rad/s: 3 x 4.5e-5
PEAK_TOL = 1.2e-3       # composite gain's peak, relative: 3 x 3.9e-4 (dtaas's is the lower)

# Central-difference steps of the differences taken here in (b), not dtaas's: a relative step
# of a state entry (at least an absolute one), and the steps of x [m], p1, p2 [Pa]. Between
# these and dtaas's steps the ARC's Jacobian agrees to 1.2e-6, the rounding of differences of
# entries up to 1e7 Pa and 2e4 N. The x step is small because of the ASMC's |s|^alpha s / phi,
# which is not twice differentiable at s = 0: its central difference carries eps h^alpha / phi,
# at h = 1e-9 m about 1e-4 of the slope k3.
OWN_STEPS = (1.0e-5, 1.0e-9, (1.0e-9, 100.0, 100.0))   # relative, absolute; x [m], p [Pa]
# The loops of (a) and (c) linearise the numeric laws with dtaas's documented steps instead,
# so that they check the loop and its margins, not the choice of step (which (b) does).
DOC_STEPS = (RELATIVE_STEP, ABSOLUTE_STEP, STEPS)

# Loops whose reported gain margin is off by more than GM_TOL_DB because dtaas reads its
# crossings on a 2000-point grid (linear interpolation in log frequency): near the phase
# crossover the loop has a lightly damped pole pair (zeta 0.01-0.02: the other cylinder's loop,
# closed, at the load resonance), where the phase turns within a grid step. Key: (gain set, law,
# operating point, composite gain 1 or "peak", |s| [mm]); measured reported / exact [dB].
GRID_LIMITED = {
    ("paper", "pid", "rear extend (hold)", 1, None),            # 16.473 / 16.325
    ("paper", "pid", "rear retract (hold)", 1, None),           # 16.778 / 16.622
    ("paper", "pid", "rear extend (moving)", 1, None),          # 16.962 / 16.924
    ("paper", "pid", "rear retract (moving)", 1, None),         # 17.423 / 17.378
    ("paper", "asmc", "rear extend (hold)", "peak", 1.000000001),   # 4.876 / 4.853
    ("paper", "asmc", "rear retract (hold)", "peak", 1.000000001),  # 4.718 / 4.688
    ("paper", "arc", "rear extend (hold)", 1, None),            # 9.576 / 9.536
    ("paper", "arc", "rear extend (hold)", "peak", None),       # 0.821 / 0.782
    ("paper", "arc", "rear retract (hold)", 1, None),           # 10.215 / 10.175
    ("paper", "arc", "rear retract (hold)", "peak", None),      # 1.460 / 1.420
    ("paper", "arc", "rear retract (moving)", "peak", None),    # 12.273 / 12.250
}


# ============================================================ plant: sampled and delayed here

def sampled_plant(params: Params, op: L.OperatingPoint) -> control.StateSpace:
    """The continuous linearised plant (inputs the spool references, outputs x, p1, p2 of
    each cylinder) held over a sample and delayed by one: ``xv_ref[k] = xv_cmd[k - 1]``."""
    pc = L.plant_model(params, op)
    a, b, c = (np.asarray(m, dtype=float) for m in (pc.A, pc.B, pc.C))
    n = a.shape[0]
    scale = np.ones(n)                       # pressures in MPa, spool rate in 100/s
    for i in range(2):
        o = i * N_CYL_STATE
        scale[o + P1] = scale[o + P2] = 1.0e6
        scale[o + XVD] = 1.0e2
    a, b, c = a * scale / scale[:, None], b / scale[:, None], c * scale
    ts = params.simulation.sample_time
    aug = np.zeros((n + 2, n + 2))
    aug[:n, :n], aug[:n, n:] = a * ts, b * ts
    e = expm(aug)
    big_a = np.zeros((n + 2, n + 2))
    big_a[:n, :n], big_a[:n, n:] = e[:n, :n], e[:n, n:]
    big_b = np.zeros((n + 2, 2))
    big_b[n:] = np.eye(2)
    big_c = np.hstack([c, np.zeros((6, 2))])
    return control.ss(big_a, big_b, big_c, np.zeros((6, 2)), ts)


# ======================================================== design model, derived by hand

def areas(params: Params) -> tuple[float, float]:
    c = params.cylinder
    return math.pi / 4 * c.bore ** 2, math.pi / 4 * (c.bore ** 2 - c.rod ** 2)


def full_opening_speed(params: Params, p1: float, p2: float, extend: bool
                       ) -> tuple[float, float, float]:
    """``g`` [m/s] (dtaas.control.design.full_opening_speed's docstring, floor inactive) and
    its gradient ``dg/dp1``, ``dg/dp2`` [m/s/Pa]."""
    v, f, s = params.valve, params.fluid, params.supply
    a1, a2 = areas(params)
    n, m = a2 / a1, v.gradient_ratio
    kf = v.discharge_coefficient * v.port_area * math.sqrt(2.0 / f.density)
    ps, pt, den = s.supply_pressure, s.tank_pressure, m * m + n ** 3
    if extend:
        margin = ps - n * pt - (p1 - n * p2)
        g = m * kf * math.sqrt(margin / den) / a1
        return g, -g / (2 * margin), n * g / (2 * margin)
    margin = ps - pt / n - (p2 - p1 / n)
    g = m * kf * math.sqrt(n ** 3 * margin / den) / a2
    return g, g / (2 * margin) / n, -g / (2 * margin)


def force_rate_model(params: Params, x: float, p1: float, p2: float, extend: bool
                     ) -> tuple[float, ...]:
    """``G, dG/dx, dG/dp1, dG/dp2, H, dH/dx`` of the ARC's ``dF/dt = G xv - H v``
    (docstrings of dtaas.control.design.force_rate_gain and force_rate_damping)."""
    c, v, f, s = params.cylinder, params.valve, params.fluid, params.supply
    a1, a2 = areas(params)
    beta, m = f.bulk_modulus, v.gradient_ratio
    kf = v.discharge_coefficient * v.port_area * math.sqrt(2.0 / f.density)
    ps, pt = s.supply_pressure, s.tank_pressure
    v1, v2 = c.dead_volume_cap + a1 * x, c.dead_volume_rod + a2 * (c.stroke - x)
    d1, d2 = (ps - p1, p2 - pt) if extend else (p1 - pt, ps - p2)
    r1, r2 = math.sqrt(d1), math.sqrt(d2)
    sign = 1.0 if extend else -1.0
    g = beta * kf * (a1 * r1 / v1 + m * a2 * r2 / v2)
    gx = beta * kf * (-a1 * a1 * r1 / v1 ** 2 + m * a2 * a2 * r2 / v2 ** 2)
    gp1 = -sign * beta * kf * a1 / (2 * r1 * v1)
    gp2 = sign * beta * kf * m * a2 / (2 * r2 * v2)
    h = beta * (a1 * a1 / v1 + a2 * a2 / v2)
    hx = beta * (-a1 ** 3 / v1 ** 2 + a2 ** 3 / v2 ** 2)
    return g, gx, gp1, gp2, h, hx


def rod_mass(params: Params) -> float:
    """The ARC's design mass: the mean of the platform's two diagonal mass entries plus a
    piston (dtaas.plant.layout.platform_matrices' docstring)."""
    pl, mp = params.platform, params.cylinder.piston_mass
    a, b = 0.5 + pl.cg_offset / pl.spacing, 0.5 - pl.cg_offset / pl.spacing
    j = pl.pitch_inertia / pl.spacing ** 2
    return 0.5 * (pl.mass * a * a + pl.mass * b * b) + j + mp


def composite_peak(values: dict, params: Params) -> float:
    """Largest local gain of the smoothed dead-zone inverse followed by the dead zone
    (dtaas.control.common.dead_zone_inverse's docstring), from its analytic derivative."""
    v = params.valve
    kvs, kvr, uvs, uvr = v.slope_upper, v.slope_lower, v.deadzone_upper, v.deadzone_lower
    band = kvs * values["dead_zone_width"]

    def gain(xv):
        chi = 0.5 * (1.0 + math.tanh(xv / band))
        dchi = 0.5 / band / math.cosh(xv / band) ** 2
        up, lo = xv / kvs + uvs, xv / kvr + uvr
        u, du = up * chi + lo * (1.0 - chi), chi / kvs + (1.0 - chi) / kvr + dchi * (up - lo)
        return kvs * du if u > uvs else kvr * du if u < uvr else 0.0

    grid = np.linspace(-0.2, 0.2, 4001)
    k = int(np.argmax([gain(x) for x in grid]))
    best = minimize_scalar(lambda x: -gain(x), bounds=(grid[k - 1], grid[k + 1]),
                           method="bounded", options={"xatol": 1e-13})
    return max(-best.fun, gain(grid[k]))


def reaching_speed(law: str, values: dict, s_mm: float) -> float:
    """Speed [mm/s] the reaching terms demand at |s| [mm] (file units, docs/tuning.md)."""
    phi, k3 = values["phi"], values["k3"]
    if law == "smc":
        return (values["k2"] + k3) * s_mm + values["eps"] * min(s_mm / phi, 1.0)
    al, be = values["alpha"], values["beta"]
    return (k3 * s_mm + values["eps"] * s_mm ** al * min(s_mm / phi, 1.0)
            + values["k2"] * s_mm ** (1.0 + be))


def reaching_slope(law: str, values: dict, s_mm: float) -> float:
    """Its tangent slope d r / d|s| [1/s]."""
    phi, k3 = values["phi"], values["k3"]
    if law == "smc":
        return values["k2"] + k3 + (values["eps"] / phi if s_mm <= phi else 0.0)
    al, be, eps = values["alpha"], values["beta"], values["eps"]
    sw = (1 + al) * eps * s_mm ** al / phi if s_mm <= phi else al * eps * s_mm ** (al - 1)
    return k3 + sw + (1 + be) * values["k2"] * s_mm ** be


# ================================================================ laws, linearised by hand
# A law is written as its update equations in the deviations from the operating point: each
# quantity a dict {state or input: coefficient}; inputs "x", "p1", "p2" (the cylinder's
# measurements), states named by the quantity they hold (the value stored at the previous
# sample, as in the law's state vector).

def comb(*terms: tuple[float, dict]) -> dict:
    out: dict = {}
    for coef, row in terms:
        for k, v in row.items():
            out[k] = out.get(k, 0.0) + coef * v
    return out


def law_system(update: dict, output: dict, ts: float) -> control.StateSpace:
    states = list(update)
    idx, inp = {s: i for i, s in enumerate(states)}, {"x": 0, "p1": 1, "p2": 2}
    n = len(states)
    a, b, c, d = np.zeros((n, n)), np.zeros((n, 3)), np.zeros((1, n)), np.zeros((1, 3))
    for s, row in update.items():
        for k, v in row.items():
            (a[idx[s]] if k in idx else b[idx[s]])[idx.get(k, inp.get(k))] += v
    for k, v in output.items():
        (c[0] if k in idx else d[0])[idx.get(k, inp.get(k))] += v
    return control.ss(a, b, c, d, ts)


def low_pass(name: str, signal: dict, tau: float, ts: float) -> dict:
    """Backward-Euler low pass updated before use: ``f_k = (1 - a) f_{k-1} + a u_k``."""
    a = ts / (tau + ts)
    return comb((1.0 - a, {name: 1.0}), (a, signal))


def damping(values: dict, params: Params, update: dict) -> dict:
    """The kernel's active damping ``k_d (pL - LP(pL))`` [V], ``pL = p1 - n p2``
    (dtaas.control.kernel.controller_step); adds its low pass to ``update``."""
    k = values.get("damping_gain", 0.0) * 1.0e-6
    if k == 0.0:
        return {}
    a1, a2 = areas(params)
    load = {"p1": 1.0, "p2": -a2 / a1}
    update["pl_low"] = low_pass("pl_low", load, values["damping_filter"],
                                params.simulation.sample_time)
    return comb((k, load), (-k, update["pl_low"]))


def side_slope(params: Params, op: L.OperatingPoint) -> float:
    """The dead zone's slope beyond the band on the operating side [1/V]."""
    return params.valve.slope_upper if op.direction == "extend" else params.valve.slope_lower


def pid_law(values, params, op, cyl, surface_slope=None, kg=1.0) -> control.StateSpace:
    """dtaas.control.pid: ``u = kp e + ki I - kd D + kff vr``, ``e = xr - x``, ``I`` summed
    after use, ``D`` the filtered rate (dtaas.control.common.filter_rate); the command
    reaches the spool through the dead zone's slope."""
    ts = params.simulation.sample_time
    kp, ki, kd = (values[k] / MM for k in ("kp", "ki", "kd"))
    a = ts / (values["derivative_filter"] + ts)
    rate = comb((1.0 - a, {"d": 1.0}), (a / ts, {"x": 1.0, "xprev": -1.0}))
    u = comb((-kp, {"x": 1.0}), (ki, {"i": 1.0}), (-kd, rate))
    update = {"i": {"i": 1.0, "x": -ts}, "d": rate, "xprev": {"x": 1.0}}
    damp = damping(values, params, update)
    k = side_slope(params, op)
    return law_system(update, comb((k, u), (-k, damp)), ts)


def speed_terms(values, params, op, cyl):
    """What the SMC, ASMC and ADRC linearisations share at ``op``: the sample time [s], the
    full-opening speed and its pressure gradients ``g0, g1, g2``, the opening ``xv0`` of the
    rod's speed there, the leakage drift per pressure [m/s/Pa] and the filtered pressures."""
    ts = params.simulation.sample_time
    o = cyl * N_CYL_STATE
    g = full_opening_speed(params, op.state[o + P1], op.state[o + P2],
                           op.direction == "extend")
    leak = params.cylinder.internal_leakage / areas(params)[0]
    tau = values["pressure_filter"]
    p1f, p2f = (low_pass(n, {p: 1.0}, tau, ts) for n, p in (("p1f", "p1"), ("p2f", "p2")))
    return ts, g, op.state[o + V] / g[0], leak, p1f, p2f


def sliding_law(law, values, params, op, cyl, surface_slope, kg=1.0) -> control.StateSpace:
    """dtaas.control.smc and asmc: ``s = e + k1 I`` (``e = x - xr``), demanded speed
    ``v_d = -f + vr - k1 e - K s - f1`` (``K`` the reaching terms' slope, ``f`` the leakage
    drift on the filtered pressures, ``f1`` the ASMC's observer: one node at its centre,
    ``W_{k+1} = (1 - sigma Ts) W_k + Ts gamma s_k``), opening ``xv_d = v_d / g(p_f)`` at the
    documented operating point (``v_d`` the rod's speed there). SMC: the command
    ``xv_d / k_v`` through the plant's slope; ASMC: through the dead-zone composite ``kg``.
    """
    ts, (g0, g1, g2), xv0, leak, p1f, p2f = speed_terms(values, params, op, cyl)
    k1 = values["k1"]
    s = {"x": 1.0, "i": k1}
    update = {"p1f": p1f, "p2f": p2f, "i": {"i": 1.0, "x": ts}}
    vd = comb((leak, p1f), (-leak, p2f), (-k1, {"x": 1.0}), (-surface_slope, s))
    if law == "asmc" and values.get("observer", True):
        vd = comb((1.0, vd), (-1.0, {"w": 1.0}))
        update["w"] = comb((1.0 - values["sigma"] * ts, {"w": 1.0}), (values["gamma"] * ts, s))
    xv = comb((1.0 / g0, vd), (-xv0 / g0 * g1, p1f), (-xv0 / g0 * g2, p2f))
    damp = damping(values, params, update)
    gain = 1.0 if law == "smc" else kg        # design model = plant: k_v / k_v
    return law_system(update, comb((gain, xv), (-side_slope(params, op), damp)), ts)


def adrc_law(values, params, op, cyl, surface_slope=None, kg=1.0) -> control.StateSpace:
    """dtaas.control.adrc, every term linearised: observer ``z1 += Ts (z2 + f + g(p_f) xv_prev
    + l1 (x - z1))``, ``z2 += Ts l2 (x - z1)``, law ``v_d = -omega_c z1 - z2 - f``,
    ``xv = v_d / g(p_f)`` held for the next sample's observer (``g xv_prev`` linearised as
    ``g0 d xv_prev + xv0 d g``)."""
    ts, (g0, g1, g2), xv0, leak, p1f, p2f = speed_terms(values, params, op, cyl)
    wc, wo = values["omega_c"], values["omega_o"]
    drift = comb((-leak, p1f), (leak, p2f))
    dg = comb((g1, p1f), (g2, p2f))
    err = {"x": 1.0, "z1": -1.0}
    model = comb((1.0, drift), (g0, {"xvp": 1.0}), (xv0, dg))
    z1 = comb((1.0, {"z1": 1.0, "z2": ts}), (ts, model), (ts * 2 * wo, err))
    z2 = comb((1.0, {"z2": 1.0}), (ts * wo * wo, err))
    vd = comb((-wc, z1), (-1.0, z2), (-1.0, drift))
    xv = comb((1.0 / g0, vd), (-xv0 / g0, dg))
    update = {"p1f": p1f, "p2f": p2f, "z1": z1, "z2": z2, "xvp": xv}
    damp = damping(values, params, update)
    return law_system(update, comb((kg, xv), (-side_slope(params, op), damp)), ts)


def arc_law(values, params, op, cyl, xv0, kg=1.0, damped=True) -> control.StateSpace:
    """dtaas.control.arc (module docstring), linearised at the opening ``xv0`` the settled
    law demands: velocity ``v`` the filtered rate, ``z2 = v - (vr - k1 z1)``, ``F_d = M(-k1
    (v - vr) - k2 z2) + b speed + W``, ``F_f += Ts (F_d - F_f)/(tau + Ts)``, ``z3 = F - F_f``,
    ``xv = (dF_f/dt - k3 z3 + H speed) / G``, ``W_{k+1} = W_k - Ts gamma z2``. At a zero
    demand (a hold) ``G`` switches side, and central differences see the mean of ``1/G`` of
    both sides: that is taken here too. ``damped``: with the kernel's active damping."""
    ts = params.simulation.sample_time
    o = cyl * N_CYL_STATE
    x0, p1, p2, speed0 = (op.state[o + j] for j in (X, P1, P2, V))
    x0 += speed0 * ts                  # linearised one sample on (the settled run's next x)
    if xv0 == 0.0:
        e, r = (force_rate_model(params, x0, p1, p2, side) for side in (True, False))
        g, gx, gp1, gp2, h, hx = 2.0 / (1.0 / e[0] + 1.0 / r[0]), 0.0, 0.0, 0.0, e[4], e[5]
    else:
        g, gx, gp1, gp2, h, hx = force_rate_model(params, x0, p1, p2, xv0 > 0.0)
    a1, a2 = areas(params)
    k1, k2, k3 = values["k1"], values["k2"], values["k3"]
    mass, b = rod_mass(params), params.friction.viscous
    av, tau = ts / (values["velocity_filter"] + ts), values["force_filter"]
    v = comb((1.0 - av, {"v": 1.0}), (av / ts, {"x": 1.0, "xprev": -1.0}))
    speed = {"x": -k1}                             # vr - k1 z1, z1 = x - xr
    z2 = comb((1.0, v), (-1.0, speed))
    fd = comb((-mass * k1, v), (-mass * k2, z2), (b, speed), (1.0, {"w": 1.0}))
    rate = comb((1.0 / (tau + ts), fd), (-1.0 / (tau + ts), {"ff": 1.0}))
    ff = comb((1.0, {"ff": 1.0}), (ts, rate))
    z3 = comb((1.0, {"p1": a1, "p2": -a2}), (-1.0, ff))
    demand = comb((1.0, rate), (-k3, z3), (h, speed), (hx * speed0, {"x": 1.0}))
    xv = comb((1.0 / g, demand), (-xv0 / g, {"x": gx, "p1": gp1, "p2": gp2}))
    update = {"v": v, "xprev": {"x": 1.0}, "ff": ff,
              "w": comb((1.0, {"w": 1.0}), (-ts * values["load_adaptation"] * 1.0e3, z2))}
    damp = damping(values, params, update) if damped else {}
    return law_system(update, comb((kg, xv), (-side_slope(params, op), damp)), ts)


HAND_LAWS = {"pid": pid_law, "smc": sliding_law, "asmc": sliding_law, "adrc": adrc_law}


# ============================================= the compiled law, settled and differenced here

def law_vectors(law: str, values: dict, params: Params):
    gains = GainSet("checked", {**builtin_gains("paper").values, law: dict(values)})
    g = gains.vector(law, params)
    g[CL.G_WATCHDOG] = g[CL.G_TRACK_LIMIT] = 0.0        # supervision off
    return CL.KINDS[law], g, pack_design(params)


def settled_law(law, values, params, op, cyl):
    """The compiled law run for SETTLE_S on the operating point's measurements (the rod at
    its position or moving through it at the point's speed, the reference on the rod), as
    dtaas.linear_law's docstring defines the state it linearises at."""
    kind, g, d = law_vectors(law, values, params)
    ts = params.simulation.sample_time
    o = cyl * N_CYL_STATE
    x0, p1, p2 = op.state[o + X], op.state[o + P1], op.state[o + P2]
    speed = op.speed if op.cylinder == cyl else 0.0
    st = np.zeros(CL.N_STATE)
    n = round(SETTLE_S / ts)
    for k in range(n + 1):
        x = x0 + speed * (k - n) * ts
        controller_step(kind, st, g, d, x, p1, p2, x, speed, ts)
    return kind, g, d, st, np.array([x0 + speed * ts, p1, p2]), speed


def fd_jacobians(law, values, params, op, cyl, steps) -> tuple[np.ndarray, ...]:
    """``(A, B, C, D)`` of the compiled step at the settled state by central differences
    (``steps``: relative and absolute step of a state entry, steps of x, p1, p2): rows of C,
    D the opening the law demands (its S_U with the dead-zone inverse) and the kernel's
    damping [V]."""
    rel, absolute, measured = steps
    kind, g, d, s0, y0, speed = settled_law(law, values, params, op, cyl)
    ts = params.simulation.sample_time
    inverse = bool(values.get("dead_zone_compensation", False))
    k_d = side_slope(params, op)

    def step(s, y):
        s = s.copy()
        u = controller_step(kind, s, g, d, y[0], y[1], y[2], y0[0], speed, ts)
        damp = g[CL.G_DAMP_GAIN] * (y[1] - d[CL.DM_N] * y[2] - s[CL.S_PL_LOW])
        return s, np.array([s[CL.S_U] if inverse else (u + damp) * k_d, damp])

    n = len(s0)
    a, b, c, dd = np.zeros((n, n)), np.zeros((n, 3)), np.zeros((2, n)), np.zeros((2, 3))
    for j in range(n):
        h = max(rel * abs(s0[j]), absolute)
        up, down = s0.copy(), s0.copy()
        up[j] += h
        down[j] -= h
        (su, ou), (sd, od) = step(up, y0), step(down, y0)
        a[:, j], c[:, j] = (su - sd) / (2 * h), (ou - od) / (2 * h)
    for j, h in enumerate(measured):
        up, down = y0.copy(), y0.copy()
        up[j] += h
        down[j] -= h
        (su, ou), (sd, od) = step(s0, up), step(s0, down)
        b[:, j], dd[:, j] = (su - sd) / (2 * h), (ou - od) / (2 * h)
    return a, b, c, dd


def connected(a, b, c) -> np.ndarray:
    """The state entries the inputs reach and the outputs see (by the nonzero pattern)."""
    link = a != 0.0
    seen, reached = (c != 0.0).any(axis=0), (b != 0.0).any(axis=1)
    for _ in range(a.shape[0]):
        seen, reached = seen | link[seen].any(axis=0), reached | link[:, reached].any(axis=1)
    return np.flatnonzero(seen & reached)


def fd_law(jac, params, op, kg, damped) -> control.StateSpace:
    """The differenced law as the loop sees it: the opening through the composite ``kg``,
    minus the damping's volts through the dead zone's slope (``damped``)."""
    a, b, c, d = jac
    k = side_slope(params, op) if damped else 0.0
    c_out, d_out = kg * c[0] - k * c[1], kg * d[0] - k * d[1]
    keep = connected(a, b, c_out[None, :])
    return control.ss(a[np.ix_(keep, keep)], b[keep], c_out[None, keep], d_out[None, :],
                      params.simulation.sample_time)


# ============================================================ loop and margins, read here

def open_loop(plant: control.StateSpace, laws, i: int) -> control.StateSpace:
    """``L = -T_ii``: both laws on the plant, cylinder ``j``'s command fed back (positive:
    the law's output is the command), cylinder ``i``'s loop open at its command."""
    j = 1 - i
    g = control.series(plant, control.append(*laws))          # commands -> commands
    sel = np.zeros((2, 2))
    sel[j, j] = 1.0
    t = control.feedback(g, control.ss([], [], [], sel, plant.dt), sign=1)
    return -t[i, i]


class Response:
    """``L(z)`` of a SISO discrete system, balanced by a diagonal similarity; on a grid by its
    complex Schur form (unitary) and back substitution, at one point by an LU solve."""

    def __init__(self, sys: control.StateSpace):
        a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
        a, t = matrix_balance(a, permute=False, separate=False)
        self.a, self.b, self.c, self.d = a, np.linalg.solve(t, b)[:, 0], (c @ t)[0], d[0, 0]
        self.t, z = schur(a, output="complex")
        self.tb, self.tc = z.conj().T @ self.b, self.c @ z

    def grid(self, z: np.ndarray) -> np.ndarray:
        n = self.t.shape[0]
        w = np.empty((n, len(z)), complex)
        out = np.full(len(z), self.d, complex)
        for k in range(n - 1, -1, -1):
            acc = np.full(len(z), self.tb[k], complex)
            for m in range(k + 1, n):
                if self.t[k, m] != 0.0:
                    acc += self.t[k, m] * w[m]
            w[k] = acc / (z - self.t[k, k])
            out += self.tc[k] * w[k]
        return out

    def __call__(self, z: complex) -> complex:
        n = self.a.shape[0]
        return complex(self.c @ np.linalg.solve(z * np.eye(n) - self.a, self.b) + self.d)


def margins(loop: control.StateSpace, points: int = 6000) -> dict:
    """Phase margin at the first gain crossover, gain margin the smallest |dB| over every
    phase crossover (Im L = 0 with Re L < 0, the Nyquist end included), as docs/tuning.md
    defines them, at the exact crossings; largest closed-loop |pole|."""
    ts = loop.dt
    resp = Response(loop)
    omega = np.geomspace(1e-3, math.pi / ts, points)
    h = resp.grid(np.exp(1j * omega * ts))

    def at(w):
        return resp(np.exp(1j * w * ts))

    out = {"pm": math.inf, "gm": math.inf, "w_gc": math.nan, "w_pc": math.nan}
    lm = np.log(np.abs(h))
    gc = np.flatnonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))
    if gc.size:
        w = brentq(lambda w: math.log(abs(at(w))), omega[gc[0]], omega[gc[0] + 1],
                   xtol=1e-12, rtol=1e-14)
        out["pm"] = (math.degrees(np.angle(at(w))) + 360.0) % 360.0 - 180.0
        out["w_gc"] = w
    im = h.imag
    for k in np.flatnonzero(np.sign(im[:-1]) != np.sign(im[1:])):
        if (h[k].real > 0.0 and h[k + 1].real > 0.0) or k == len(omega) - 2:
            continue                      # the positive real axis; the Nyquist end below
        w = brentq(lambda w: at(w).imag, omega[k], omega[k + 1], xtol=1e-12, rtol=1e-14)
        value = at(w)
        if value.real < 0.0 and abs(20 * math.log10(-value.real)) < out["gm"]:
            out["gm"], out["w_pc"] = abs(20 * math.log10(-value.real)), w
    end = h[-1]                           # at Nyquist L is real: a crossover if negative
    if end.real < 0.0 and abs(end.imag) <= 1e-9 * abs(end) \
            and abs(20 * math.log10(-end.real)) < out["gm"]:
        out["gm"], out["w_pc"] = abs(20 * math.log10(-end.real)), omega[-1]
    out["r"] = float(np.max(np.abs(control.feedback(loop, 1).poles())))
    return out


# ===================================================================== shared fixtures

@pytest.fixture(scope="module")
def params() -> Params:
    return Params()


@pytest.fixture(scope="module")
def ops(params):
    return L.operating_points(params)


@pytest.fixture(scope="module")
def plants(params, ops):
    return {op: sampled_plant(params, op) for op in ops}


class Study:
    """Everything computed once per module: dtaas's loops and margins per gain set and law,
    the loops built here, the numeric laws' Jacobians."""

    def __init__(self, params, ops, plants):
        self.params, self.ops, self.plants = params, ops, plants
        self._reported, self._loops, self._jac, self._xv0 = {}, {}, {}, {}

    def values(self, gains, law):
        return load_gains(gains).values[law]

    def reported(self, gains, law):
        if (gains, law) not in self._reported:
            self._reported[gains, law] = design_margins(law, self.values(gains, law),
                                                        self.params)[1]
        return self._reported[gains, law]

    def jacobians(self, gains, law, op, cyl, steps=DOC_STEPS):
        key = (gains, law, op, cyl, steps)
        if key not in self._jac:
            self._jac[key] = fd_jacobians(law, self.values(gains, law), self.params, op, cyl,
                                          steps)
        return self._jac[key]

    def demanded_opening(self, gains, law, op, cyl):
        key = (gains, law, op, cyl)
        if key not in self._xv0:
            st = settled_law(law, self.values(gains, law), self.params, op, cyl)[3]
            self._xv0[key] = float(st[CL.S_U])
        return self._xv0[key]

    def laws(self, gains, law, op, kg, surface_slope, kind):
        """Both cylinders' linear laws. ``kind``: "hand" (the documented model: for the ARC
        without the damping, as dtaas models it), "hand+damping" (ARC with it), "fd" (the
        compiled law differenced here, as dtaas models it: no damping), "fd+damping"."""
        values = self.values(gains, law)
        out = []
        for cyl in (0, 1):
            if kind.startswith("fd"):
                out.append(fd_law(self.jacobians(gains, law, op, cyl), self.params, op, kg,
                                  damped=kind == "fd+damping"))
            elif law == "arc":
                out.append(arc_law(values, self.params, op, cyl,
                                   self.demanded_opening(gains, law, op, cyl), kg,
                                   damped=kind == "hand+damping"))
            else:
                out.append(HAND_LAWS[law](law, values, self.params, op, cyl, surface_slope,
                                          kg) if law in ("smc", "asmc") else
                           HAND_LAWS[law](values, self.params, op, cyl, surface_slope, kg))
        return out

    def margins(self, gains, law, op, kg, surface_slope=None, kind="hand"):
        key = (gains, law, op, kg, surface_slope, kind)
        if key not in self._loops:
            loop = open_loop(self.plants[op],
                             self.laws(gains, law, op, kg, surface_slope, kind), op.cylinder)
            self._loops[key] = (loop, margins(loop))
        return self._loops[key][1]

    def loop(self, *key):
        self.margins(*key)
        return self._loops[key][0]

    def compared(self, gains, law):
        """Per reported loop: its key, dtaas's margins and the margins found here."""
        rows = []
        values = self.values(gains, law)
        for e in self.reported(gains, law):
            slope, kind = None, "hand"
            if e.surface_mm is not None:
                slope = reaching_slope(law, values, e.surface_mm)
            elif law == "asmc":
                kind = "fd"                       # the composite adaptation's numeric check
            mine = self.margins(gains, law, e.op, e.composite_gain, slope, kind)
            key = (gains, law, e.op.name, 1 if e.composite_gain == 1.0 else "peak",
                   None if e.surface_mm is None else round(e.surface_mm, 12))
            rows.append((key, e, mine))
        return rows


@pytest.fixture(scope="module")
def study(params, ops, plants) -> Study:
    return Study(params, ops, plants)


def _deviations(rows):
    return [(key, m["pm"] - e.margins.phase_margin_deg, m["gm"] - e.margins.gain_margin_db,
             m["r"] - e.margins.max_pole_radius, e, m) for key, e, m in rows]


# ======================================================== checks of the pieces taken over

def test_sampled_plant_is_the_one_dtaas_closes_its_loops_on(params, ops, plants):
    """The zero-order hold and delay done here against dtaas.linear.sampled_plant (c2d and
    interconnect), every channel, 200 frequencies from 1 rad/s (below every loop's crossings)
    to Nyquist, relative to each channel's largest."""
    omega = np.geomspace(1.0, math.pi / params.simulation.sample_time, 200)
    for op in ops:
        mine = np.asarray(plants[op].frequency_response(omega).complex)
        theirs = np.asarray(L.sampled_plant(params, op).frequency_response(omega).complex)
        err = np.max(np.abs(mine - theirs), axis=2) / np.max(np.abs(theirs), axis=2)
        assert err.max() <= PLANT_TOL, (op.name, err.max())


def _continuous_low(params, op, omega):
    """The continuous plant's response C (jw - A)^-1 B at ``omega`` (balanced), times the
    hold's and the delay's e^(-1.5 j w Ts): what the sampled plant tends to at low frequency."""
    pc = L.plant_model(params, op)
    a, b, c = (np.asarray(m, dtype=float) for m in (pc.A, pc.B, pc.C))
    a, t = matrix_balance(a, permute=False, separate=False)
    b, c = np.linalg.solve(t, b), c @ t
    ts = params.simulation.sample_time
    return np.stack([c @ np.linalg.solve(1j * w * np.eye(a.shape[0]) - a, b)
                     * np.exp(-1.5j * w * ts) for w in omega], axis=-1)


def test_sampled_plant_tends_to_the_continuous_one_at_low_frequency(params, ops, plants):
    """Below 0.01 rad/s the sampled plant built here is the continuous one (the hold and the
    delay: e^(-1.5 j w Ts)), every channel, relative to each channel's largest there: the
    hold in scaled coordinates keeps the slow modes of the integrating rods."""
    omega = np.geomspace(1e-3, 1e-2, 20)
    for op in ops:
        mine = np.asarray(plants[op].frequency_response(omega).complex)
        ref = _continuous_low(params, op, omega)
        err = np.max(np.abs(mine - ref), axis=2) / np.max(np.abs(ref), axis=2)
        assert err.max() <= LOW_TOL, (op.name, err.max())


@pytest.mark.xfail(strict=True, reason="dtaas.linear.sampled_plant holds the SI model (pressures "
                   "in Pa) with c2d's unscaled matrix exponential; its rounding shows below "
                   "0.1 rad/s in the cross channels (front valve to rear rod: 3 times the "
                   "continuous response at 1e-3 rad/s, 2 % off at 0.01). No margin is read "
                   "there (every crossover is at 5 rad/s or above), and the slow closed-loop "
                   "poles agree to 1e-8")
def test_dtaas_sampled_plant_tends_to_the_continuous_one_at_low_frequency(params, ops):
    omega = np.geomspace(1e-3, 1e-2, 20)
    for op in ops:
        theirs = np.asarray(L.sampled_plant(params, op).frequency_response(omega).complex)
        ref = _continuous_low(params, op, omega)
        err = np.max(np.abs(theirs - ref), axis=2) / np.max(np.abs(ref), axis=2)
        assert err.max() <= LOW_TOL, (op.name, err.max())


def test_operating_points_carry_the_design_gain_derived_here(params, ops):
    for op in ops:
        o = op.cylinder * N_CYL_STATE
        g = full_opening_speed(params, op.state[o + P1], op.state[o + P2],
                               op.direction == "extend")[0]
        assert g == pytest.approx(op.design_speed, rel=1e-12), op.name


@pytest.mark.parametrize("gains", GAIN_SETS)
@pytest.mark.parametrize("law", ["asmc", "adrc", "arc"])
def test_composite_gain_peak_derived_here(study, params, gains, law):
    """The peak gain dtaas checks the gain margin at (np.gradient on a grid) against the
    supremum of the analytic derivative: dtaas's is slightly lower, never higher (a central
    difference averages the derivative over its step; the peak sits at the kink where the
    inverse's output crosses the breakpoint). Achieved 3.9e-4 (0.0034 dB)."""
    reported = {e.composite_gain for e in study.reported(gains, law)} - {1.0}
    assert len(reported) == 1
    theirs, mine = reported.pop(), composite_peak(study.values(gains, law), params)
    assert 0.0 <= mine / theirs - 1.0 <= PEAK_TOL


@pytest.mark.parametrize("gains", GAIN_SETS)
@pytest.mark.parametrize("law", ["smc", "asmc"])
def test_reaching_slopes_cover_zero_to_valve_saturation(study, ops, gains, law):
    """design_margins' |s| grid: 0, both sides of the layer's edge, and up to where the
    demanded speed reaches the fastest full-opening speed; each slope as derived here."""
    values = study.values(gains, law)
    entries = [e for e in study.reported(gains, law) if e.surface_mm is not None]
    for e in entries:
        assert e.surface_slope == pytest.approx(reaching_slope(law, values, e.surface_mm),
                                                rel=1e-12)
    full = max(op.design_speed for op in ops) / MM
    top = brentq(lambda s: reaching_speed(law, values, s) - full, 1e-12, 1e6, xtol=1e-14)
    s = sorted({e.surface_mm for e in entries})
    assert s[0] == 0.0 and s[-1] == pytest.approx(top, rel=1e-9)
    assert values["phi"] in s and any(values["phi"] < x < values["phi"] * (1 + 1e-6) for x in s)


# ================================================== (a) margins by the independent path

@pytest.mark.parametrize("gains", GAIN_SETS)
@pytest.mark.parametrize("law", LAWS)
def test_margins_agree_with_the_independent_path(study, gains, law):
    """Every loop design_margins computes (every point, slope and composite gain; the
    ASMC's numeric check too) against the loop built here: phase margin, gain margin,
    stability and the largest closed-loop |pole|. Loops of GRID_LIMITED are left to
    test_grid_limited_loops."""
    rows = study.compared(gains, law)
    assert rows
    bad = []
    for key, dpm, dgm, dr, e, m in _deviations(rows):
        if math.isinf(m["pm"]) or math.isinf(e.margins.phase_margin_deg):
            assert m["pm"] == e.margins.phase_margin_deg, key
        elif abs(dpm) > PM_TOL_DEG:
            bad.append((key, "pm", e.margins.phase_margin_deg, m["pm"]))
        assert (m["r"] < 1.0 - L.STABILITY_TOLERANCE) == e.margins.stable, key
        assert abs(dr) <= POLE_TOL, key
        if key in GRID_LIMITED:
            continue
        if abs(dgm) > GM_TOL_DB:
            bad.append((key, "gm", e.margins.gain_margin_db, m["gm"]))
    assert not bad, bad


@pytest.mark.xfail(strict=True, reason="dtaas reads the crossings on its 2000-point grid "
                   "(dtaas.linear.FREQUENCY_POINTS): up to 0.16 dB off where the other "
                   "cylinder's closed loop puts a sharp feature near the phase crossover "
                   "(GRID_LIMITED); the reported margin is the optimistic one")
def test_grid_limited_loops(study):
    rows = {key: (dgm, e, m) for gains in GAIN_SETS for law in LAWS
            for key, _, dgm, _, e, m in _deviations(study.compared(gains, law))
            if key in GRID_LIMITED}
    assert set(rows) == set(GRID_LIMITED)
    assert all(abs(dgm) <= GM_TOL_DB for dgm, _, _ in rows.values()), rows


def test_grid_limited_loops_are_what_they_are_said_to_be(study):
    """For each GRID_LIMITED loop: the reported gain margin is above the one found here (the
    grid's reading is the optimistic one); control.stability_margins reads the one found here
    from the loop built here (CHECK_POINTS); and dtaas's own loop (dtaas.linear.loop_transfer,
    analytic laws) read by its own code on a 20 times finer grid gives it too: the deviation
    is the grid's, not the model's."""
    params = study.params
    found = {key: (e, m) for gains in GAIN_SETS for law in LAWS
             for key, e, m in study.compared(gains, law) if key in GRID_LIMITED}
    assert set(found) == set(GRID_LIMITED)
    ts = params.simulation.sample_time
    fine = L.frequency_grid(ts, 20 * L.FREQUENCY_POINTS)
    for key, (e, m) in found.items():
        assert e.margins.gain_margin_db > m["gm"] + GM_TOL_DB, key
        assert _python_control(study.loop(*_loop_key(study, key[0], key[1], e)))[0] \
            == pytest.approx(m["gm"], abs=GRID_CHECK_TOL), key
        if key[1] != "arc":
            theirs = L.loop_transfer(key[1], study.values(*key[:2]), params, e.op,
                                     e.surface_slope, e.composite_gain)
            gm = L.margins_from_response(Response(theirs).grid(np.exp(1j * fine * ts)), fine)[1]
            assert gm == pytest.approx(m["gm"], abs=GRID_CHECK_TOL), key


CHECK_POINTS = 8000     # log grid of the python-control cross-check (its FRD margins refine
#                         the crossings on a spline of the data: 8e-4 dB at 8000 points)


def _loop_key(study, gains, law, e):
    """The Study key of the loop built here for a reported loop ``e`` (as in compared)."""
    slope = (None if e.surface_mm is None
             else reaching_slope(law, study.values(gains, law), e.surface_mm))
    kind = "fd" if law == "asmc" and e.surface_mm is None else "hand"
    return gains, law, e.op, e.composite_gain, slope, kind


def _python_control(loop) -> tuple[float, float]:
    """(gain margin [dB] over every phase crossover, phase margin [deg] at the first gain
    crossover) by control.stability_margins on the loop's response on CHECK_POINTS
    frequencies."""
    omega = L.frequency_grid(loop.dt, CHECK_POINTS)
    data = control.frd(Response(loop).grid(np.exp(1j * omega * loop.dt)), omega)
    gm, pm, _, _, wgc, _ = control.stability_margins(data, returnall=True)
    gms = [abs(20 * math.log10(g)) for g in gm if np.isfinite(g) and g > 0]
    return min(gms, default=math.inf), (float(pm[int(np.argmin(wgc))]) if len(wgc)
                                        else math.inf)


@pytest.mark.parametrize("gains", GAIN_SETS)
def test_the_crossing_search_agrees_with_python_control(study, gains):
    """The margins read here against control.stability_margins (CHECK_POINTS) for the loop
    that binds each law's phase margin (composite gain 1) and gain margin. Achieved 4.8e-6 dB
    and 6e-8 deg."""
    for law in LAWS:
        rows = study.compared(gains, law)
        by_pm = min(rows, key=lambda r: r[2]["pm"] if r[1].composite_gain == 1.0 else math.inf)
        by_gm = min(rows, key=lambda r: r[2]["gm"])
        for key, e, m in {id(r): r for r in (by_pm, by_gm)}.values():
            gm, pm = _python_control(study.loop(*_loop_key(study, gains, law, e)))
            assert gm == pytest.approx(m["gm"], abs=ROOT_TOL), key
            assert pm == pytest.approx(m["pm"], abs=ROOT_TOL), key


# ===================================== (b) numeric linearisations against finite differences

def _response_of(sys, omega, out=0):
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    z = np.exp(1j * omega * sys.dt)
    n = a.shape[0]
    res = np.array([np.linalg.solve(zz * np.eye(n) - a, b) for zz in z])      # (nz, n, 3)
    return (c[out] @ res) + d[out]                                               # (nz, 3)


def _entry_error(mine, theirs) -> float:
    """Largest relative difference of two matrices' entries (entries below 1e-9 of the
    largest count against that floor)."""
    floor = 1.0e-9 * np.max(np.abs(mine))
    return float(np.max(np.abs(mine - theirs) / np.maximum(np.abs(mine), floor)))


def _differentiable(law, op, cyl) -> bool:
    """Whether the law is differentiable where it is linearised. The ARC everywhere: at a
    hold its demand is exactly 0, where ``G`` switches side, and a central difference gives
    the mean of both sides' slopes whatever its step. The ASMC only at the moving cylinder:
    at a cylinder at rest it demands -2.5e-8 to -3.9e-7 m/s, within dtaas's step of the switch
    of ``g``'s side, so that its central difference depends on the step
    (test_numeric_asmc_at_a_held_cylinder_does_not_depend_on_the_step)."""
    return law == "arc" or (op.kind == "moving" and op.cylinder == cyl)


NUMERIC = [("tuned", "arc"), ("paper", "arc"), ("tuned", "asmc")]


@pytest.mark.parametrize("gains, law", NUMERIC)
def test_numeric_law_jacobians_match_finite_differences(study, gains, law):
    """dtaas.linear_law.law_jacobians against the central differences of the compiled step
    taken here with other steps (OWN_STEPS: relative 1e-5, absolute 1e-9, x 1e-9 m, p 100 Pa)
    and an own reduction to the entries that matter: the same entries, and A, B, C, D entry
    by entry, at both cylinders of every point where the law is differentiable. Achieved: ARC
    1.2e-6 (the rounding of the differences); ASMC 9.1e-4, in the position gain: dtaas's
    1e-7 m step meets the reaching law's |s|^alpha s / phi, whose central difference at s = 0
    is eps h^alpha / phi too steep (0.19 % of k3 at dtaas's step, 0.01 % at this one). dtaas
    linearises the ASMC numerically only with composite adaptation (the tuned set)."""
    params = study.params
    values = study.values(gains, law)
    worst, compared = 0.0, 0
    for op in study.ops:
        for cyl in (0, 1):
            if not _differentiable(law, op, cyl):
                continue
            theirs = law_jacobians(law, values, params, op, cyl)
            a, b, c, d = study.jacobians(gains, law, op, cyl, OWN_STEPS)
            keep = connected(a, b, c[:1])
            mine = (a[np.ix_(keep, keep)], b[keep], c[:1, keep], d[:1])
            assert [m.shape for m in mine] == [t.shape for t in theirs], (op.name, cyl)
            err = max(_entry_error(m, t) for m, t in zip(mine, theirs))
            assert err <= JACOBIAN_TOL[law], (op.name, cyl, err)
            worst, compared = max(worst, err), compared + 1
    assert compared == (16 if law == "arc" else 4)
    assert worst > 0.0              # other differences than dtaas's: a check that can fail


@pytest.mark.xfail(strict=True, reason="a cylinder at rest has the ASMC demand almost nothing "
                   "(the leak's drift less the observer's estimate of it: -2.5e-8 m/s front, "
                   "-3.9e-7 m/s rear), closer to the switch of the design gain g between its "
                   "extend and retract sides than dtaas's 1e-7 m step reaches: the central "
                   "difference mixes both sides' slopes with a term v_d0 / (2 h) that depends "
                   "on the step (position gain of the resting rear cylinder at the front holds "
                   "-37.57 with dtaas's step; -38.36 one-sided on the retract side, h <= 1e-8 "
                   "m; -35.36 on the extend side)")
def test_numeric_asmc_at_a_held_cylinder_does_not_depend_on_the_step(study):
    params = study.params
    values = study.values("tuned", "asmc")
    op = study.ops[0]                               # front extend (hold): the rear at rest
    theirs = law_jacobians("asmc", values, params, op, 1)
    d = study.jacobians("tuned", "asmc", op, 1, OWN_STEPS)[3]
    assert d[0, 0] == pytest.approx(theirs[3][0, 0], rel=JACOBIAN_TOL["asmc"])


@pytest.mark.parametrize("gains", GAIN_SETS)
def test_the_arc_derived_by_hand_is_its_compiled_law(study, gains):
    """The ARC as linearised by hand here (arc_law) against the differences of its compiled
    step (OWN_STEPS), damping included, both cylinders of every point: responses from x, p1,
    p2 to the loop's command at 200 frequencies from 1 rad/s to Nyquist, relative to each
    channel's largest. Achieved 3.3e-6."""
    params = study.params
    values = study.values(gains, "arc")
    omega = np.geomspace(1.0, math.pi / params.simulation.sample_time, 200)
    for op in study.ops:
        for cyl in (0, 1):
            fd = fd_law(study.jacobians(gains, "arc", op, cyl, OWN_STEPS), params, op, 1.0,
                        damped=True)
            hand = arc_law(values, params, op, cyl,
                           study.demanded_opening(gains, "arc", op, cyl), 1.0, damped=True)
            h_fd, h_hand = _response_of(fd, omega), _response_of(hand, omega)
            err = np.max(np.max(np.abs(h_hand - h_fd), axis=0) / np.max(np.abs(h_fd), axis=0))
            assert err <= HAND_ARC_TOL, (op.name, cyl, err)


@pytest.mark.xfail(strict=True, reason="dtaas.linear_law.law_jacobians takes a law with a "
                   "dead-zone inverse at its S_U, which the kernel's active damping never "
                   "reaches (it is subtracted from the command in volts after the law): the "
                   "ARC's and the ASMC's numeric margins are those of the undamped law, "
                   "against docs/tuning.md sec. 9")
@pytest.mark.parametrize("gains, law", [("tuned", "arc"), ("tuned", "asmc")])
def test_numeric_laws_see_the_active_damping(study, gains, law):
    """The pressure channels of law_jacobians' response against those of the compiled law
    with the kernel's damping (0.15 V/MPa through the dead zone's slope), at one hold."""
    params = study.params
    op = study.ops[0]
    omega = np.geomspace(1.0, math.pi / params.simulation.sample_time, 50)
    theirs = control.ss(*law_jacobians(law, study.values(gains, law), params, op, 0),
                        params.simulation.sample_time)
    damped = fd_law(study.jacobians(gains, law, op, 0), params, op, 1.0, damped=True)
    h_t, h_d = _response_of(theirs, omega)[:, 1:], _response_of(damped, omega)[:, 1:]
    assert np.max(np.abs(h_t - h_d) / np.abs(h_d)) < 0.01


# ================================ (c) the tuned gains' constraints by the independent path

def _independent_loops(study, law):
    """The tuned law's margins at every point, computed here from the documented definition
    (docs/tuning.md sec. 2) with this module's own pieces: composite gains 1 and the peak
    derived here; for a sliding law, slopes at |s| = 0, both sides of phi and 12 points up
    to valve saturation (3 times dtaas's grid); the ASMC also as its compiled law with the
    composite adaptation and the damping; the ARC with the damping. Yields (op, kg, what,
    margins)."""
    values = study.values("tuned", law)
    peak = composite_peak(values, study.params) if law in ("asmc", "adrc", "arc") else 1.0
    gains = (1.0, peak) if peak > 1.0 else (1.0,)
    slopes = [None]
    if law in ("smc", "asmc"):
        full = max(op.design_speed for op in study.ops) / MM
        top = brentq(lambda s: reaching_speed(law, values, s) - full, 1e-12, 1e6, xtol=1e-14)
        phi = values["phi"]
        grid = {0.0, phi, phi * (1 + 1e-9)} | set(np.geomspace(phi / 100, top, 12).tolist())
        slopes = sorted({reaching_slope(law, values, s) for s in grid if s <= top})
    for op in study.ops:
        for kg in gains:
            for k in slopes:
                kind = "hand+damping" if law == "arc" else "hand"
                yield op, kg, (k, kind), study.margins("tuned", law, op, kg, k, kind)
            if law == "asmc":
                yield op, kg, "fd+damping", study.margins("tuned", law, op, kg, None,
                                                          "fd+damping")


@pytest.mark.parametrize("law", [
    "pid", "smc", "asmc", "adrc",
    pytest.param("arc", marks=pytest.mark.xfail(strict=True, reason=(
        "with the kernel's active damping, which dtaas's numeric linearisation leaves out "
        "(test_numeric_laws_see_the_active_damping), the tuned ARC's gain margin is 4.41 dB "
        "at rear extend (hold) and 2.91 dB there at the composite's peak 1.77 (dtaas: 13.48 "
        "and 8.54 dB)")))])
def test_tuned_gains_meet_the_constraints_by_the_independent_path(study, law):
    """PM >= 45 deg at composite gain 1, GM >= 6 dB at 1 and at the peak, every closed loop
    stable, at every operating point, for the loops computed here."""
    failing = []
    points = set()
    for op, kg, what, m in _independent_loops(study, law):
        points.add(op)
        if not m["r"] < 1.0 - L.STABILITY_TOLERANCE:
            failing.append((op.name, kg, what, "unstable", m["r"]))
        if kg == 1.0 and m["pm"] < PM_MIN_DEG:
            failing.append((op.name, kg, what, "pm", m["pm"]))
        if m["gm"] < GM_MIN_DB:
            failing.append((op.name, kg, what, "gm", m["gm"]))
    assert len(points) == 8
    assert not failing, failing
