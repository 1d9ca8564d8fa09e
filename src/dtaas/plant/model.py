"""Truth model of the two-cylinder platform: pure, compiled functions of (state, input, params).

Sub-models follow model.md sec. 2 and the paper's equation numbers. Every function is a
numba ``njit`` kernel with an on-disk cache and without ``fastmath`` (bit-reproducible); with
``NUMBA_DISABLE_JIT=1`` the same source runs as plain Python.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import (D_CMD_OFFSET, D_FORCE, D_LEAK, D_SPOOL_OFFSET, K_A1, K_A2, K_BETA,
                     K_BMIN, K_BV, K_CE, K_CI, K_CNULL, K_CSTOP, K_FBRK, K_FC, K_G1, K_G2,
                     K_KFLOW, K_KRELIEF, K_KSTOP, K_KVR, K_KVS, K_L, K_M, K_M11, K_M12, K_M22,
                     K_PAIR, K_PCAV, K_PCR, K_PRELIEF, K_PS, K_PT, K_RELIEF_W, K_ULIM, K_UVR,
                     K_UVS, K_V01, K_V02, K_VST, K_WV, K_ZV, N_CYL_STATE, N_DIST, N_STATE, P1,
                     P2, V, X, XV, XVD)

_SQRT_2E = math.sqrt(2.0 * math.e)
_LEAK_FADE = 1.0e5   # Pa: a disturbance leak fades out as the chamber nears tank pressure


@njit(cache=True)
def saturate(u, limit):
    """Valve amplifier input range (paper eq. 8) [V]."""
    return min(max(u, -limit), limit)


@njit(cache=True)
def dead_zone(u, u_vr, u_vs, k_vr, k_vs):
    """Dead zone (paper eqs. 10-11): command [V] -> spool reference [fraction of full opening]."""
    if u > u_vs:
        return k_vs * (u - u_vs)
    if u < u_vr:
        return k_vr * (u - u_vr)
    return 0.0


@njit(cache=True)
def orifice_flow(k_flow, opening, dp, p_cr):
    """Turbulent orifice flow with laminar regularisation [m^3/s] (model.md sec. 2).

    ``Q = Cd w xv sqrt(2/rho) dp / (dp^2 + p_cr^2)^(1/4)``; ``k_flow`` is ``Cd w_max sqrt(2/rho)``.
    """
    return k_flow * opening * dp / math.sqrt(math.sqrt(dp * dp + p_cr * p_cr))


@njit(cache=True)
def bulk_modulus(p, k):
    """Effective bulk modulus [Pa], falling smoothly to a floor near the cavitation pressure."""
    d = p - k[K_PCAV]
    frac = 1.0 - math.exp(-d / k[K_PAIR]) if d > 0.0 else 0.0
    return k[K_BETA] * max(frac, k[K_BMIN])


@njit(cache=True)
def relief_flow(p, k):
    """Port relief to tank [m^3/s]: gain times the smoothed overpressure."""
    d = p - k[K_PRELIEF]
    w = k[K_RELIEF_W]
    return k[K_KRELIEF] * 0.5 * (d + math.sqrt(d * d + w * w))


@njit(cache=True)
def friction_force(v, k):
    """Stribeck + Coulomb + viscous friction [N] (Simscape Translational Friction form)."""
    v_st = k[K_VST]
    v_coul = v_st / (10.0 * math.sqrt(2.0))
    r = v / v_st
    return (_SQRT_2E * (k[K_FBRK] - k[K_FC]) * math.exp(-r * r) * r
            + k[K_FC] * math.tanh(v / v_coul) + k[K_BV] * v)


@njit(cache=True)
def end_stop_force(x, v, k):
    """Spring-damper contact beyond [0, L] [N]; it pushes, never pulls."""
    if x < 0.0:
        return max(-k[K_KSTOP] * x - k[K_CSTOP] * v, 0.0)
    over = x - k[K_L]
    if over > 0.0:
        return min(-k[K_KSTOP] * over - k[K_CSTOP] * v, 0.0)
    return 0.0


@njit(cache=True)
def valve_flows(opening, p1, p2, k):
    """Four-edge valve: (Q_PA - Q_AT, Q_PB - Q_BT) [m^3/s] for a spool opening in [-1, 1]."""
    ps, pt, pcr, kf, cn = k[K_PS], k[K_PT], k[K_PCR], k[K_KFLOW], k[K_CNULL]
    kb = kf * k[K_M]
    op = max(opening, 0.0)
    on = max(-opening, 0.0)
    q_pa = orifice_flow(kf, op, ps - p1, pcr) + cn * (ps - p1)
    q_at = orifice_flow(kf, on, p1 - pt, pcr) + cn * (p1 - pt)
    q_pb = orifice_flow(kb, on, ps - p2, pcr) + cn * (ps - p2)
    q_bt = orifice_flow(kb, op, p2 - pt, pcr) + cn * (p2 - pt)
    return q_pa - q_at, q_pb - q_bt


@njit(cache=True)
def cylinder_rates(y, i, u, dist, k, dydt):
    """Hydraulic and spool derivatives of cylinder ``i``; returns its net hydraulic force [N].

    Chamber continuity (model.md sec. 2):
    ``dp1/dt = beta/V1 (Q_PA - Q_AT - A1 v - Ci (p1-p2) - Ce p1 - Q_relief - Q_leak)``,
    ``dp2/dt = beta/V2 (Q_PB - Q_BT + A2 v + Ci (p1-p2) - Ce p2 - Q_relief)``.
    """
    o = i * N_CYL_STATE
    x, v, p1, p2, xv, xvd = y[o + X], y[o + V], y[o + P1], y[o + P2], y[o + XV], y[o + XVD]
    a1, a2 = k[K_A1], k[K_A2]
    # command path: offset, saturation, dead zone, null shift, 2nd-order spool (eqs. 8, 10, 11)
    uc = saturate(u + dist[i, D_CMD_OFFSET], k[K_ULIM])
    xv_ref = dead_zone(uc, k[K_UVR], k[K_UVS], k[K_KVR], k[K_KVS]) + dist[i, D_SPOOL_OFFSET]
    wv = k[K_WV]
    dydt[o + XV] = xvd
    dydt[o + XVD] = wv * wv * (xv_ref - xv) - 2.0 * k[K_ZV] * wv * xvd
    q_a, q_b = valve_flows(min(max(xv, -1.0), 1.0), p1, p2, k)
    q_int = k[K_CI] * (p1 - p2)
    fade = min(max((p1 - k[K_PT]) / _LEAK_FADE, 0.0), 1.0)
    v1 = k[K_V01] + a1 * x
    v2 = k[K_V02] + a2 * (k[K_L] - x)
    dydt[o + P1] = bulk_modulus(p1, k) / v1 * (q_a - a1 * v - q_int - k[K_CE] * p1
                                               - relief_flow(p1, k) - dist[i, D_LEAK] * fade)
    dydt[o + P2] = bulk_modulus(p2, k) / v2 * (q_b + a2 * v + q_int - k[K_CE] * p2
                                               - relief_flow(p2, k))
    dydt[o + X] = v
    return (a1 * p1 - a2 * p2 - friction_force(v, k) + end_stop_force(x, v, k)
            + dist[i, D_FORCE])


@njit(cache=True)
def rhs(y, u, dist, k, dydt):
    """Full truth-model derivative (12 states) for held commands ``u`` [V] and disturbances."""
    f1 = cylinder_rates(y, 0, u[0], dist, k, dydt) - k[K_G1]
    f2 = cylinder_rates(y, 1, u[1], dist, k, dydt) - k[K_G2]
    # rigid platform: [M11 M12; M12 M22] acc = F - G (model.md sec. 2)
    m11, m12, m22 = k[K_M11], k[K_M12], k[K_M22]
    det = m11 * m22 - m12 * m12
    dydt[V] = (m22 * f1 - m12 * f2) / det
    dydt[N_CYL_STATE + V] = (m11 * f2 - m12 * f1) / det


@njit(cache=True)
def rk4_steps(y, u, dist, k, h, n, work):
    """Advance ``y`` in place by ``n`` classical RK4 steps of ``h`` [s] with held inputs.

    ``work`` is a (5, N_STATE) scratch array (k1..k4 and the stage state).
    """
    k1, k2, k3, k4, ys = work[0], work[1], work[2], work[3], work[4]
    for _ in range(n):
        rhs(y, u, dist, k, k1)
        for j in range(N_STATE):
            ys[j] = y[j] + 0.5 * h * k1[j]
        rhs(ys, u, dist, k, k2)
        for j in range(N_STATE):
            ys[j] = y[j] + 0.5 * h * k2[j]
        rhs(ys, u, dist, k, k3)
        for j in range(N_STATE):
            ys[j] = y[j] + h * k3[j]
        rhs(ys, u, dist, k, k4)
        for j in range(N_STATE):
            y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


def rhs_python(t, y, u, dist, k):
    """``rhs`` as a SciPy ``solve_ivp`` callback (allocates; for references, not the hot path)."""
    dydt = np.zeros(N_STATE)
    rhs(np.ascontiguousarray(y, dtype=np.float64), u, dist, k, dydt)
    return dydt


def zero_disturbance() -> np.ndarray:
    """A (2, N_DIST) array of zero disturbances."""
    return np.zeros((2, N_DIST))
