"""Truth model of the two-cylinder platform: pure, compiled functions of (state, input, params).

Sub-models follow docs/model.md secs. 3-6 and the paper's equation numbers. Every function is a
numba ``njit`` kernel with an on-disk cache and without ``fastmath`` (bit-reproducible); with
``NUMBA_DISABLE_JIT=1`` the same source runs as plain Python.

Speed (docs/performance.md). The kernels use ``error_model="numpy"``: a division by zero gives
inf/nan instead of raising (no divisor of a valid plant can vanish: volumes, pressure scales,
the Stribeck velocity, the mass matrix). It is not ``fastmath``: IEEE arithmetic is unchanged,
but without the exception branches numba can drop the reference counting of the array
arguments. The per-cylinder rates and the full derivative are inlined (numba IR) into the
integrators of :mod:`.integrate`, so one step is a single function without calls other than
libm's ``exp``, and what is constant over a sample is computed once per sample. The
shortcuts below (closed valve edges, saturated bulk modulus, friction at speed, no leak)
return the same bits as the full expressions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import (D_CMD_OFFSET, D_FORCE, D_LEAK, D_LEAK_SCALE, D_SPOOL_OFFSET,
                     D_SPOOL_STUCK, D_SUPPLY_DROP, K_A1, K_A2, K_BETA, K_BMIN, K_BV, K_CE,
                     K_CI, K_CNULL, K_CSTOP, K_FBRK, K_FC, K_G1, K_G2, K_IM11, K_IM12, K_IM22,
                     K_INV_VCOUL, K_INV_VST, K_KFLOW, K_KRELIEF, K_KSTOP, K_KVR, K_KVS, K_L,
                     K_M, K_PAIR, K_PCAV, K_PCR, K_PRELIEF, K_PS, K_PT, K_RELIEF_W, K_ULIM,
                     K_UVR, K_UVS, K_V01, K_V02, K_WV, K_ZV, N_CYL_STATE, N_DIST, N_STATE, P1,
                     P2, V, X, XV, XVD)

_SQRT_2E = math.sqrt(2.0 * math.e)
_LEAK_FADE = 1.0e5   # Pa: a disturbance leak fades out as the chamber nears tank pressure
# exp(-38) = 3.1e-17 is below half an ulp of 1.0 (2^-54 = 5.6e-17): 1 - exp(-z) == 1.0 exactly
_EXP_NEGLIGIBLE = 38.0
_TANH_ONE = 22.0   # tanh(x) below is exactly +-1.0 for |x| >= 22: exp(-44) < 2^-54
_STRIBECK_NEGLIGIBLE = 60.0   # r^2 beyond which exp(-r^2) r < 7e-26

_STUCK_VELOCITY_DECAY = 1.0e3   # 1/s: a stuck spool's velocity state decays in about 1 ms
_JIT = dict(cache=True, error_model="numpy")
_INLINE = dict(_JIT, inline="always")


@njit(**_JIT)
def saturate(u, limit):
    """Valve amplifier input range (paper eq. 8) [V]."""
    return min(max(u, -limit), limit)


@njit(**_JIT)
def dead_zone(u: float, u_vr: float, u_vs: float, k_vr: float, k_vs: float) -> float:
    """Dead zone (paper eqs. 10-11): command [V] -> spool reference [fraction of full opening]."""
    if u > u_vs:
        return k_vs * (u - u_vs)
    if u < u_vr:
        return k_vr * (u - u_vr)
    return 0.0


@njit(**_JIT)
def orifice_flow(k_flow, opening, dp, p_cr):
    """Turbulent orifice flow with laminar regularisation [m^3/s] (docs/model.md sec. 4).

    ``Q = Cd w xv sqrt(2/rho) dp / (dp^2 + p_cr^2)^(1/4)``; ``k_flow`` is ``Cd w_max sqrt(2/rho)``.
    """
    return k_flow * opening * dp / math.sqrt(math.sqrt(dp * dp + p_cr * p_cr))


@njit(**_JIT)
def bulk_modulus(p, k):
    """Effective bulk modulus [Pa], falling smoothly to a floor near the cavitation pressure.

    ``beta (1 - exp(-(p - p_cav)/p_air))`` above ``p_cav``, floored at ``beta * min_fraction``.
    Beyond ``_EXP_NEGLIGIBLE`` scales (0.76 MPa nominal) the bracket is exactly 1.0 in float64,
    so neither the division nor ``exp`` is evaluated there (the same bits).
    """
    d = p - k[K_PCAV]
    if d > _EXP_NEGLIGIBLE * k[K_PAIR]:
        frac = 1.0
    elif d > 0.0:
        frac = 1.0 - math.exp(-d / k[K_PAIR])
    else:
        frac = 0.0
    return k[K_BETA] * max(frac, k[K_BMIN])


@njit(**_JIT)
def relief_flow(p, k):
    """Port relief to tank [m^3/s]: gain times the smoothed overpressure."""
    d = p - k[K_PRELIEF]
    w = k[K_RELIEF_W]
    return k[K_KRELIEF] * 0.5 * (d + math.sqrt(d * d + w * w))


@njit(**_INLINE)
def friction_force(v, k):
    """Stribeck + Coulomb + viscous friction [N] (Simscape Translational Friction form).

    ``sqrt(2e) (F_brk - F_C) exp(-r^2) r + F_C tanh(v / v_coul) + b v`` with ``r = v / v_st``
    and ``v_coul = v_st / (10 sqrt 2)`` (both divisions as products with the packed
    reciprocals). ``tanh |a|`` is computed as ``(1 - e) / (1 + e)`` with ``e = exp(-2 |a|)``:
    one ``exp`` instead of glibc's ``tanh`` (its ``expm1`` costs twice as much), within 1e-16
    of the force scale ``F_C`` everywhere (1 - e loses relative, not absolute, precision near
    0). At speed the first two terms are evaluated without ``exp`` where that gives the same
    bits: the ``tanh`` is exactly +-1.0 beyond 22, and once ``r^2 > 60`` the Stribeck term is
    below 2e-19 F_C (for |F_brk - F_C| < 1e6 F_C), under half an ulp of the Coulomb term
    (5.6e-17 F_C), so adding it changes nothing.
    """
    r = v * k[K_INV_VST]
    a = v * k[K_INV_VCOUL]
    fc, dfb = k[K_FC], k[K_FBRK] - k[K_FC]
    if a >= _TANH_ONE:
        coulomb = fc
    elif a <= -_TANH_ONE:
        coulomb = -fc
    else:                                   # tanh |a| = (1 - e) / (1 + e), e = exp(-2 |a|)
        e = math.exp(-2.0 * abs(a))
        coulomb = math.copysign(fc * ((1.0 - e) / (1.0 + e)), a)
    r2 = r * r
    if r2 > _STRIBECK_NEGLIGIBLE and abs(a) >= _TANH_ONE and abs(dfb) < 1.0e6 * fc:
        return coulomb + k[K_BV] * v
    return _SQRT_2E * dfb * math.exp(-r * r) * r + coulomb + k[K_BV] * v


@njit(**_JIT)
def end_stop_force(x, v, k):
    """Spring-damper contact beyond [0, L] [N]; it pushes, never pulls."""
    if x < 0.0:
        return max(-k[K_KSTOP] * x - k[K_CSTOP] * v, 0.0)
    over = x - k[K_L]
    if over > 0.0:
        return min(-k[K_KSTOP] * over - k[K_CSTOP] * v, 0.0)
    return 0.0


@njit(**_JIT)
def valve_flows(opening, p1, p2, k):
    """Four-edge valve at the nominal supply pressure (see :func:`valve_flows_at`)."""
    return valve_flows_at(opening, p1, p2, k[K_PS], k)


@njit(**_JIT)
def valve_flows_at(opening, p1, p2, ps, k):
    """Four-edge valve: (Q_PA - Q_AT, Q_PB - Q_BT) [m^3/s] for a spool opening in [-1, 1]
    and the supply pressure ``ps`` [Pa].

    Each edge passes its orifice flow (P->A and B->T open for ``opening > 0``, A->T and P->B
    for ``opening < 0``) plus the laminar null leakage. A closed edge's orifice term is
    exactly zero, so it is not evaluated (two square roots saved per closed edge).
    """
    pt, pcr, kf, cn = k[K_PT], k[K_PCR], k[K_KFLOW], k[K_CNULL]
    kb = kf * k[K_M]
    q_pa = cn * (ps - p1)
    q_at = cn * (p1 - pt)
    q_pb = cn * (ps - p2)
    q_bt = cn * (p2 - pt)
    if opening > 0.0:
        q_pa += orifice_flow(kf, opening, ps - p1, pcr)
        q_bt += orifice_flow(kb, opening, p2 - pt, pcr)
    elif opening < 0.0:
        q_at += orifice_flow(kf, -opening, p1 - pt, pcr)
        q_pb += orifice_flow(kb, -opening, ps - p2, pcr)
    return q_pa - q_at, q_pb - q_bt


@njit(**_JIT)
def spool_reference(u, dist, i, k):
    """Command path of cylinder ``i``: command [V] -> spool reference [fraction of full].

    Offset, saturation, dead zone, null shift (paper eqs. 8, 10, 11).
    """
    uc = saturate(u + dist[i, D_CMD_OFFSET], k[K_ULIM])
    return dead_zone(uc, k[K_UVR], k[K_UVS], k[K_KVR], k[K_KVS]) + dist[i, D_SPOOL_OFFSET]


@njit(**_JIT)
def cylinder_rates(y, i, u, dist, k, dydt):
    """Hydraulic and spool derivatives of cylinder ``i``; returns its net hydraulic force [N].

    Chamber continuity (docs/model.md sec. 5):
    ``dp1/dt = beta/V1 (Q_PA - Q_AT - A1 v - Ci (p1-p2) - Ce p1 - Q_relief - Q_leak)``,
    ``dp2/dt = beta/V2 (Q_PB - Q_BT + A2 v + Ci (p1-p2) - Ce p2 - Q_relief)``.
    """
    return _cylinder_rates(y, i, spool_reference(u, dist, i, k), dist, k, dydt)


@njit(**_JIT)
def spool_rates(y, i, xv_ref, dist, k, dydt):
    """Spool derivatives of cylinder ``i``: 2nd order toward the held reference ``xv_ref``
    [fraction of full], or stuck (a fault). The only part of the derivative that depends on
    the command, so an integrator may refresh just these two entries when only the command
    changes (:func:`dtaas.plant.integrate.dopri5_sample`)."""
    o = i * N_CYL_STATE
    xv, xvd = y[o + XV], y[o + XVD]
    wv = k[K_WV]
    if dist[i, D_SPOOL_STUCK] != 0.0:          # fault: the spool sticks where it is
        dydt[o + XV] = 0.0
        dydt[o + XVD] = -xvd * _STUCK_VELOCITY_DECAY   # and its velocity state dies out
    else:
        dydt[o + XV] = xvd
        dydt[o + XVD] = wv * wv * (xv_ref - xv) - 2.0 * k[K_ZV] * wv * xvd


@njit(**_INLINE)
def _cylinder_rates(y, i, xv_ref, dist, k, dydt):
    """``cylinder_rates`` with the spool reference (constant over a sample) given."""
    o = i * N_CYL_STATE
    x, v, p1, p2, xv = y[o + X], y[o + V], y[o + P1], y[o + P2], y[o + XV]
    a1, a2 = k[K_A1], k[K_A2]
    spool_rates(y, i, xv_ref, dist, k, dydt)
    # faults: supply pressure falling at this valve, cross-piston leakage multiplied
    ps = k[K_PS]
    if dist[i, D_SUPPLY_DROP] != 0.0:
        ps = ps * (1.0 - dist[i, D_SUPPLY_DROP])
    q_a, q_b = valve_flows_at(min(max(xv, -1.0), 1.0), p1, p2, ps, k)
    q_int = k[K_CI] * (p1 - p2)
    if dist[i, D_LEAK_SCALE] != 0.0:
        q_int = q_int * (1.0 + dist[i, D_LEAK_SCALE])
    # a disturbance leak fades out near tank pressure; without a leak the term is exactly 0
    leak = dist[i, D_LEAK]
    if leak != 0.0:
        leak = leak * min(max((p1 - k[K_PT]) / _LEAK_FADE, 0.0), 1.0)
    v1 = k[K_V01] + a1 * x
    v2 = k[K_V02] + a2 * (k[K_L] - x)
    dydt[o + P1] = bulk_modulus(p1, k) / v1 * (q_a - a1 * v - q_int - k[K_CE] * p1
                                               - relief_flow(p1, k) - leak)
    dydt[o + P2] = bulk_modulus(p2, k) / v2 * (q_b + a2 * v + q_int - k[K_CE] * p2
                                               - relief_flow(p2, k))
    dydt[o + X] = v
    return (a1 * p1 - a2 * p2 - friction_force(v, k) + end_stop_force(x, v, k)
            + dist[i, D_FORCE])


@njit(**_JIT)
def rhs(y, u, dist, k, dydt):
    """Full truth-model derivative (12 states) for held commands ``u`` [V] and disturbances."""
    _rhs(y, spool_reference(u[0], dist, 0, k), spool_reference(u[1], dist, 1, k), dist, k,
         dydt)


@njit(**_INLINE)
def _rhs(y, xv_ref0, xv_ref1, dist, k, dydt):
    """``rhs`` with the spool references given (inlined into the integrators)."""
    f1 = _cylinder_rates(y, 0, xv_ref0, dist, k, dydt) - k[K_G1]
    f2 = _cylinder_rates(y, 1, xv_ref1, dist, k, dydt) - k[K_G2]
    # rigid platform: [M11 M12; M12 M22] acc = F - G (docs/model.md sec. 6), M^-1 packed
    im12 = k[K_IM12]
    dydt[V] = k[K_IM11] * f1 + im12 * f2
    dydt[N_CYL_STATE + V] = im12 * f1 + k[K_IM22] * f2


def rhs_python(t, y, u, dist, k):
    """``rhs`` as a SciPy ``solve_ivp`` callback (allocates; for references, not the hot path)."""
    dydt = np.zeros(N_STATE)
    rhs(np.ascontiguousarray(y, dtype=np.float64), u, dist, k, dydt)
    return dydt


def zero_disturbance() -> np.ndarray:
    """A (2, N_DIST) array of zero disturbances."""
    return np.zeros((2, N_DIST))
