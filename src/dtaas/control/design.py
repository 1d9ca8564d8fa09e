"""Design model of one cylinder: ``dx/dt = f + g u + d`` (paper eq. 9, corrected).

Built from nominal parameters only; evaluated at the measured pressures. ``g`` is the rod
speed at full valve opening (paper eqs. 3-4 at the measured load pressure, eq. 2), so it
never vanishes: the dead zone is not part of it (paper-errata.md, eqs. 6 and 9).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..params import Params
from .layout import (DM_A1, DM_A2, DM_CI, DM_G_FLOOR, DM_KFLOW, DM_KVR, DM_KVS, DM_L, DM_M, DM_N,
                     DM_PS, DM_PT, DM_UVR, DM_UVS, DM_ULIM, N_DESIGN)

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
    return d


@njit(cache=True, error_model="numpy", inline="always")
def full_opening_speed(p1, p2, extend, d):
    """Rod speed [m/s] at full opening for the measured chamber pressures [Pa].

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
def drift_speed(p1, p2, d):
    """Known part ``f`` [m/s]: rod drift from cross-piston leakage ``-Ci (p1 - p2) / A1``."""
    return -d[DM_CI] * (p1 - p2) / d[DM_A1]
