"""Design model of one cylinder: ``dx/dt = f + g u + d`` (paper eq. 9, corrected).

Built from nominal parameters only; evaluated at the low-pass filtered measured pressures
(:func:`filter_pressures`). ``g`` is the rod speed at full valve opening (paper eqs. 3-4 at
the load pressure, eq. 2), so it never vanishes: the dead zone is not part of it
(docs/paper-deviations.md, eqs. 6 and 9).

Why filtered: through a turbulent edge the flow is ``Q ~ xv sqrt(dp)``; a law that divides its
opening by ``g ~ sqrt(dp)`` computed from the pressures of the same sample cancels the valve's
flow-pressure coefficient ``Kc`` at every frequency, and with it the main damping of the
cylinder's hydraulic resonance (docs/paper-deviations.md, "Design gain on filtered
pressures"). Evaluated on pressures filtered well below that resonance, ``g`` still follows
the load, and ``Kc`` acts at the resonance as it does for a fixed-gain loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..params import Params
from ..plant.layout import platform_matrices
from .layout import (DM_A1, DM_A2, DM_BULK, DM_CI, DM_G_FLOOR, DM_KFLOW, DM_KVR, DM_KVS, DM_L,
                     DM_M, DM_MASS, DM_N, DM_PS, DM_PT, DM_UVR, DM_UVS, DM_ULIM, DM_V01, DM_V02,
                     DM_VISCOUS, G_P_FILTER, N_DESIGN, S_P1_FILT, S_P2_FILT, S_STARTED)

G_FLOOR = 0.1   # the pressure margin under the root is kept above 10 % of its no-load value


def pack_design(params: Params) -> np.ndarray:
    """The controllers' design vector from (nominal) parameters."""
    c, v, f, s = params.cylinder, params.valve, params.fluid, params.supply
    d = np.zeros(N_DESIGN)
    d[DM_A1], d[DM_A2] = c.area_cap, c.area_rod
    d[DM_N], d[DM_M] = c.area_rod / c.area_cap, v.gradient_ratio
    d[DM_PS], d[DM_PT] = s.supply_pressure, s.tank_pressure
    d[DM_KFLOW] = v.flow_gain(f)
    d[DM_KVR], d[DM_KVS] = v.slope_lower, v.slope_upper
    d[DM_UVR], d[DM_UVS], d[DM_ULIM] = v.deadzone_lower, v.deadzone_upper, v.command_limit
    d[DM_CI], d[DM_L], d[DM_G_FLOOR] = c.internal_leakage, c.stroke, G_FLOOR
    m11, _, m22, _, _ = platform_matrices(params)
    d[DM_MASS] = 0.5 * (m11 + m22)
    d[DM_BULK], d[DM_V01], d[DM_V02] = f.bulk_modulus, c.dead_volume_cap, c.dead_volume_rod
    d[DM_VISCOUS] = params.friction.viscous
    return d


@njit(cache=True, error_model="numpy", inline="always")
def filter_pressures(st: np.ndarray, g: np.ndarray, p1: float, p2: float, dt: float) -> None:
    """Low-pass filter the chamber pressures p1, p2 [Pa] for the design model into
    ``st[S_P1_FILT]``, ``st[S_P2_FILT]``.

    First order, time constant ``g[G_P_FILTER]`` [s] (0: no filter), backward Euler as the
    PID's derivative filter; the filter starts at the first measurement, and again on the
    first good sample after a fault (the guard clears ``S_STARTED``).
    """
    if st[S_STARTED] == 0.0:
        st[S_P1_FILT], st[S_P2_FILT] = p1, p2
        st[S_STARTED] = 1.0
    a = dt / (g[G_P_FILTER] + dt)
    st[S_P1_FILT] += a * (p1 - st[S_P1_FILT])
    st[S_P2_FILT] += a * (p2 - st[S_P2_FILT])


@njit(cache=True, error_model="numpy", inline="always")
def full_opening_speed(p1: float, p2: float, extend: bool, d: np.ndarray) -> float:
    """Rod speed [m/s] at full opening for the chamber pressures p1, p2 [Pa].

    Extension (xv > 0), load pressure ``pL = p1 - n p2`` (eq. 2):
    ``v = m Kf sqrt((ps - n pt - pL) / (m^2 + n^3)) / A1`` (eq. 3 with a tank pressure).
    Retraction (xv < 0), ``pL = p2 - p1/n``:
    ``v = m Kf sqrt(n^3 (ps - pt/n - pL) / (m^2 + n^3)) / A2``.
    ``Kf = Cd w sqrt(2/rho)``. The pressure margin is floored at ``G_FLOOR`` of its no-load
    value, so the speed stays bounded away from zero (1/g in eqs. 26, 34).
    """
    n, m, ps, pt, kf = d[DM_N], d[DM_M], d[DM_PS], d[DM_PT], d[DM_KFLOW]
    den = m * m + n * n * n
    if extend:
        margin0 = ps - n * pt
        margin = max(margin0 - (p1 - n * p2), d[DM_G_FLOOR] * margin0)
        return m * kf * math.sqrt(margin / den) / d[DM_A1]
    margin0 = ps - pt / n
    margin = max(margin0 - (p2 - p1 / n), d[DM_G_FLOOR] * margin0)
    return m * kf * math.sqrt(n * n * n * margin / den) / d[DM_A2]


@njit(cache=True, error_model="numpy", inline="always")
def drift_speed(p1: float, p2: float, d: np.ndarray) -> float:
    """Known part ``f`` [m/s]: rod drift from cross-piston leakage ``-Ci (p1 - p2) / A1``."""
    return -d[DM_CI] * (p1 - p2) / d[DM_A1]


@njit(cache=True, error_model="numpy", inline="always")
def force_rate_gain(x: float, p1: float, p2: float, extend: bool, d: np.ndarray) -> float:
    """``G`` [N/s] of the load-pressure model ``dF/dt = G xv - H v`` with ``F = A1 p1 - A2 p2``
    (:func:`force_rate_damping` ``H``): the force rate at full opening, at the rod position x
    [m] and chamber pressures p1, p2 [Pa].

    ``G = beta Kf (A1 r1 / V1 + m A2 r2 / V2)``, ``V1 = V01 + A1 x``, ``V2 = V02 + A2 (L - x)``;
    extending ``r1 = sqrt(ps - p1)``, ``r2 = sqrt(p2 - pt)``, retracting ``r1 = sqrt(p1 - pt)``,
    ``r2 = sqrt(ps - p2)``; each pressure drop floored at ``G_FLOOR`` of ``ps - pt``, so that
    ``G`` stays bounded away from zero.
    """
    ps, pt = d[DM_PS], d[DM_PT]
    least = d[DM_G_FLOOR] * (ps - pt)
    if extend:
        r1 = math.sqrt(max(ps - p1, least))
        r2 = math.sqrt(max(p2 - pt, least))
    else:
        r1 = math.sqrt(max(p1 - pt, least))
        r2 = math.sqrt(max(ps - p2, least))
    return d[DM_BULK] * d[DM_KFLOW] * (d[DM_A1] * r1 / cap_volume(x, d)
                                       + d[DM_M] * d[DM_A2] * r2 / rod_volume(x, d))


@njit(cache=True, error_model="numpy", inline="always")
def force_rate_damping(x: float, d: np.ndarray) -> float:
    """``H = beta (A1^2 / V1 + A2^2 / V2)`` [N s/m]: the oil columns' stiffness seen through
    the rod speed in ``dF/dt = G xv - H v`` (:func:`force_rate_gain`)."""
    return d[DM_BULK] * (d[DM_A1] * d[DM_A1] / cap_volume(x, d)
                         + d[DM_A2] * d[DM_A2] / rod_volume(x, d))


@njit(cache=True, error_model="numpy", inline="always")
def cap_volume(x: float, d: np.ndarray) -> float:
    """Cap chamber volume [m^3] at the rod position x [m] (clipped to the stroke)."""
    return d[DM_V01] + d[DM_A1] * min(max(x, 0.0), d[DM_L])


@njit(cache=True, error_model="numpy", inline="always")
def rod_volume(x: float, d: np.ndarray) -> float:
    """Rod chamber volume [m^3] at the rod position x [m] (clipped to the stroke)."""
    return d[DM_V02] + d[DM_A2] * (d[DM_L] - min(max(x, 0.0), d[DM_L]))
