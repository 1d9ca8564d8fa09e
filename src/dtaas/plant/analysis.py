"""Analysis helpers for the truth model: linearisation, analytic frequencies, fluid bookkeeping.

Pure functions used by the physics and numerics tests, and useful when studying the plant:

* :func:`finite_difference_jacobian` linearises :func:`~dtaas.plant.model.rhs` about a state;
* :func:`hydraulic_stiffness` and :func:`hydraulic_natural_frequency` give the analytic
  oil-spring stiffness ``k_h = beta (A1^2/V1 + A2^2/V2)`` and ``omega_h = sqrt(k_h / m)``
  (docs/model.md sec. 12), :func:`platform_natural_frequencies` the two modes of the coupled beam;
* :func:`steady_flow_state` solves the valve and chamber flows for the rod speed and chamber
  pressures at a constant opening and load (the truth-model counterpart of paper eq. 3);
* :func:`chamber_inflows`, :func:`fluid_content` and :func:`rk4_with_ledger` keep the books of
  the oil in each chamber (see :func:`rk4_with_ledger`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.optimize import brentq

from ..params import Params
from .layout import (D_LEAK, K_A1, K_A2, K_BETA, K_CE, K_CI, K_L, K_PS, K_PT, K_V01, K_V02,
                     N_CYL_STATE, N_DIST, N_STATE, P1, P2, V, X, XV, XVD, pack, platform_matrices)
from .model import relief_flow, rhs, valve_flows

# Typical magnitude of each state of one cylinder, for finite-difference steps.
_STATE_SCALE = {X: 1.0, V: 1.0, P1: 1.0e7, P2: 1.0e7, XV: 1.0, XVD: 1.0e2}


def state_scales() -> np.ndarray:
    """Typical magnitude of every state (m, m/s, Pa, spool fraction, 1/s), shape (N_STATE,)."""
    s = np.empty(N_STATE)
    for i in range(2):
        for j, value in _STATE_SCALE.items():
            s[i * N_CYL_STATE + j] = value
    return s


def finite_difference_jacobian(y: np.ndarray, u: np.ndarray, dist: np.ndarray, k: np.ndarray,
                               rel_step: float = 1.0e-6) -> np.ndarray:
    """Central-difference Jacobian ``d rhs / d y`` (N_STATE, N_STATE) at ``y``.

    The step of state ``j`` is ``rel_step`` times its typical magnitude (:func:`state_scales`).
    ``u`` [V] are the held commands, ``dist`` the (2, N_DIST) disturbances, ``k`` from
    :func:`~dtaas.plant.layout.pack`. At a closed valve the spool column is the mean of the two
    one-sided slopes (the port opening has a corner at zero).
    """
    y = np.ascontiguousarray(y, dtype=np.float64)
    steps = rel_step * state_scales()
    jac = np.empty((N_STATE, N_STATE))
    f_plus, f_minus = np.empty(N_STATE), np.empty(N_STATE)
    for j in range(N_STATE):
        yp, ym = y.copy(), y.copy()
        yp[j] += steps[j]
        ym[j] -= steps[j]
        rhs(yp, u, dist, k, f_plus)
        rhs(ym, u, dist, k, f_minus)
        jac[:, j] = (f_plus - f_minus) / (2.0 * steps[j])
    return jac


def chamber_volumes(params: Params, x: float) -> tuple[float, float]:
    """Cap- and rod-side volumes [m^3] at rod position ``x`` [m]: ``V01 + A1 x``,
    ``V02 + A2 (L - x)`` (docs/model.md sec. 5)."""
    c = params.cylinder
    return (c.dead_volume_cap + c.area_cap * x,
            c.dead_volume_rod + c.area_rod * (c.stroke - x))


def hydraulic_stiffness(params: Params, x: float) -> float:
    """Oil-spring stiffness [N/m] of one cylinder at ``x`` [m]: ``beta (A1^2/V1 + A2^2/V2)``.

    Uses the nominal bulk modulus, i.e. chambers well above the cavitation floor.
    """
    c = params.cylinder
    v1, v2 = chamber_volumes(params, x)
    return params.fluid.bulk_modulus * (c.area_cap ** 2 / v1 + c.area_rod ** 2 / v2)


def hydraulic_natural_frequency(params: Params, x: float, mass: float) -> float:
    """Undamped hydraulic natural frequency [rad/s] ``sqrt(k_h / mass)``, mass [kg]."""
    return math.sqrt(hydraulic_stiffness(params, x) / mass)


def platform_natural_frequencies(params: Params, x_front: float, x_rear: float) -> np.ndarray:
    """Undamped natural frequencies [rad/s] of the two rods on the platform, ascending.

    The square roots of the eigenvalues of ``M^-1 K`` with the platform mass matrix ``M``
    (:func:`~dtaas.plant.layout.platform_matrices`) and ``K = diag(k_h1, k_h2)``.
    """
    m11, m12, m22, _, _ = platform_matrices(params)
    mass = np.array([[m11, m12], [m12, m22]])
    stiff = np.diag([hydraulic_stiffness(params, x_front), hydraulic_stiffness(params, x_rear)])
    return np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(mass, stiff)).real))


@njit(cache=True)
def chamber_inflows(y, i, dist, k):
    """Net oil inflow [m^3/s] into the cap and rod chambers of cylinder ``i``, apart from the
    piston's displacement: valve edges and null leakage, cross-piston leakage, external leakage
    and port relief (docs/model.md sec. 5).

    The disturbance leak ``dist[i, D_LEAK]`` is counted at full strength: valid while the
    cap-side pressure is well above tank (the model fades it out only near tank pressure).
    """
    o = i * N_CYL_STATE
    p1, p2 = y[o + P1], y[o + P2]
    q_a, q_b = valve_flows(min(max(y[o + XV], -1.0), 1.0), p1, p2, k)
    q_int = k[K_CI] * (p1 - p2)
    q1 = q_a - q_int - k[K_CE] * p1 - relief_flow(p1, k) - dist[i, D_LEAK]
    q2 = q_b + q_int - k[K_CE] * p2 - relief_flow(p2, k)
    return q1, q2


@njit(cache=True)
def fluid_content(y, i, k):
    """``(V1 exp(p1/beta), V2 exp(p2/beta))`` [m^3] of cylinder ``i``: the oil mass of each
    chamber over its density at zero gauge pressure, for a constant bulk modulus ``beta``."""
    o = i * N_CYL_STATE
    x = y[o + X]
    v1 = k[K_V01] + k[K_A1] * x
    v2 = k[K_V02] + k[K_A2] * (k[K_L] - x)
    return v1 * math.exp(y[o + P1] / k[K_BETA]), v2 * math.exp(y[o + P2] / k[K_BETA])


@njit(cache=True)
def _ledger_rates(y, dist, k, out):
    for i in range(2):
        o = i * N_CYL_STATE
        q1, q2 = chamber_inflows(y, i, dist, k)
        out[2 * i] = math.exp(y[o + P1] / k[K_BETA]) * q1
        out[2 * i + 1] = math.exp(y[o + P2] / k[K_BETA]) * q2


@njit(cache=True)
def rk4_with_ledger(y, u, dist, k, h, n, ledger):
    """Classical RK4 (as :func:`~dtaas.plant.model.rk4_steps`) of the state ``y`` augmented
    with four fluid ledgers, advanced in place by ``n`` steps of ``h`` [s].

    With a constant bulk modulus ``beta`` (chambers above the cavitation floor) the oil mass of
    a chamber is ``rho0 V exp(p/beta)``, and continuity ``dp/dt = beta/V (Q_in - dV/dt)`` is
    the same as ``d/dt [V exp(p/beta)] = exp(p/beta) Q_in``, where ``Q_in``
    (:func:`chamber_inflows`) is everything but the piston displacement. ``ledger`` (4,)
    [front cap, front rod, rear cap, rear rod] integrates the right-hand side, so
    ``fluid_content(y) - fluid_content(y0) - ledger`` stays zero up to the RK4 error.
    """
    nz = 4
    k1, k2, k3, k4, ys = (np.empty(N_STATE), np.empty(N_STATE), np.empty(N_STATE),
                          np.empty(N_STATE), np.empty(N_STATE))
    z1, z2, z3, z4 = np.empty(nz), np.empty(nz), np.empty(nz), np.empty(nz)
    for _ in range(n):
        rhs(y, u, dist, k, k1)
        _ledger_rates(y, dist, k, z1)
        for j in range(N_STATE):
            ys[j] = y[j] + 0.5 * h * k1[j]
        rhs(ys, u, dist, k, k2)
        _ledger_rates(ys, dist, k, z2)
        for j in range(N_STATE):
            ys[j] = y[j] + 0.5 * h * k2[j]
        rhs(ys, u, dist, k, k3)
        _ledger_rates(ys, dist, k, z3)
        for j in range(N_STATE):
            ys[j] = y[j] + h * k3[j]
        rhs(ys, u, dist, k, k4)
        _ledger_rates(ys, dist, k, z4)
        for j in range(N_STATE):
            y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        for j in range(nz):
            ledger[j] += h / 6.0 * (z1[j] + 2.0 * z2[j] + 2.0 * z3[j] + z4[j])


def steady_flow_state(params: Params, opening: float, load: float) -> tuple[float, float, float]:
    """Rod speed [m/s] and chamber pressures ``(v, p1, p2)`` [Pa] at a constant spool
    ``opening`` (fraction of full, nonzero) and a constant ``load`` [N] opposing extension.

    Solves the truth model's flows (regularised orifices, leakages, relief): the force balance
    ``A1 p1 - A2 p2 = load`` and equal rod speeds implied by both chambers,
    ``Q1/A1 = -Q2/A2 = v`` (:func:`chamber_inflows` with zero disturbance). Friction is not
    included: add it at the expected speed to ``load``.
    """
    k = pack(params)
    a1, a2 = k[K_A1], k[K_A2]
    y = np.zeros(N_STATE)
    y[XV] = opening
    dist = np.zeros((2, N_DIST))

    def state(p2: float) -> np.ndarray:
        y[P1], y[P2] = (load + a2 * p2) / a1, p2
        return y

    def mismatch(p2: float) -> float:
        q1, q2 = chamber_inflows(state(p2), 0, dist, k)
        return q1 / a1 + q2 / a2

    # p1 must lie in [pt, ps]: bracket p2 accordingly (and inside [pt, ps] itself).
    lo = max(k[K_PT], (a1 * k[K_PT] - load) / a2)
    hi = min(k[K_PS], (a1 * k[K_PS] - load) / a2)
    p2 = brentq(mismatch, lo, hi, xtol=1e-9, rtol=1e-15)
    q1, _ = chamber_inflows(state(p2), 0, dist, k)
    return q1 / a1, float(y[P1]), float(p2)
