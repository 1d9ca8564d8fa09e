"""Pieces shared by the laws: boundary-layer saturation, anti-windup, the filtered rate of the
measured position, the low-passed load pressure of the active damping, dead-zone inverse."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import (DM_KVR, DM_KVS, DM_N, DM_UVR, DM_UVS, G_DZ_WIDTH, G_USE_DZ, S_DFILT,
                     S_PL_LOW, S_STARTED, S_XPREV)


@njit(cache=True, error_model="numpy", inline="always")
def sat(x: float) -> float:
    """Unit saturation: x clipped to [-1, 1] (the paper's sat(.))."""
    return min(max(x, -1.0), 1.0)


@njit(cache=True, error_model="numpy", inline="always")
def integrate_allowed(command: float, bound: float, push: float) -> bool:
    """Conditional-integration anti-windup.

    ``push`` is the sign of the change the integrator's next step would make to the command.
    Integration stops while the unsaturated ``command`` is beyond ``bound`` and the step would
    push it further out; it resumes as soon as it would pull the command back.
    """
    if command >= bound and push > 0.0:
        return False
    if command <= -bound and push < 0.0:
        return False
    return True


@njit(cache=True, error_model="numpy", inline="always")
def filter_rate(st: np.ndarray, x: float, tau: float, dt: float) -> None:
    """The rod speed [m/s] from the measured position x [m], through a first-order filter of
    time constant ``tau`` [s] (backward Euler), into ``st[S_DFILT]``; ``st[S_XPREV]`` keeps
    x for the next sample (the caller starts both)."""
    a = dt / (tau + dt)
    st[S_DFILT] += a * ((x - st[S_XPREV]) / dt - st[S_DFILT])
    st[S_XPREV] = x


@njit(cache=True, error_model="numpy", inline="always")
def filter_load_pressure(st: np.ndarray, d: np.ndarray, p1: float, p2: float, tau: float,
                         dt: float) -> None:
    """The load pressure ``p1 - n p2`` [Pa] (measured chamber pressures, the design model's
    area ratio n) through a first-order low pass of time constant ``tau`` [s] (backward
    Euler, updated before use) into ``st[S_PL_LOW]``; started at the load pressure on a law's
    first sample (``S_STARTED`` still 0, before the law starts its own filters)."""
    pl = p1 - d[DM_N] * p2
    if st[S_STARTED] == 0.0:
        st[S_PL_LOW] = pl
    st[S_PL_LOW] += dt / (tau + dt) * (pl - st[S_PL_LOW])


@njit(cache=True, error_model="numpy", inline="always")
def dead_zone_inverse(xv_d: float, u_vr: float, u_vs: float, k_vr: float, k_vs: float,
                      width: float) -> float:
    """Smooth inverse of the valve dead zone (paper eqs. 12-14, corrected; Tao & Kokotovic).

    ``xv_d`` is the desired spool opening [fraction of full]. Returns the command [V]
    ``(xv_d/k_vs + u_vs) chi + (xv_d/k_vr + u_vr) (1 - chi)`` with
    ``chi = (1 + tanh(xv_d / (k_vs width))) / 2``, computed as the equal logistic
    ``1 / (1 + exp(-2 xv_d / (k_vs width)))`` (one ``exp``, exact 0 and 1 in the tails);
    ``width`` [V] is the smoothing band. With ``width = 0`` (or below 1e-12 of full opening)
    chi is the paper's hard switch (eq. 13).
    """
    band = k_vs * width
    if band > 1e-12:
        chi = 1.0 / (1.0 + math.exp(-2.0 * xv_d / band))
    else:
        chi = 1.0 if xv_d >= 0.0 else 0.0
    return (xv_d / k_vs + u_vs) * chi + (xv_d / k_vr + u_vr) * (1.0 - chi)


@njit(cache=True, error_model="numpy", inline="always")
def opening_command(xv: float, extend: bool, g: np.ndarray, d: np.ndarray) -> float:
    """The valve command [V] for the spool opening ``xv`` [-1, 1]: through the dead-zone
    inverse with ``g[G_USE_DZ]`` (smoothing ``g[G_DZ_WIDTH]`` [V]), else over the valve's
    slope beyond the dead zone on the side ``extend`` (ASMC, ADRC)."""
    if g[G_USE_DZ] != 0.0:
        return dead_zone_inverse(xv, d[DM_UVR], d[DM_UVS], d[DM_KVR], d[DM_KVS], g[G_DZ_WIDTH])
    if extend:
        return xv / d[DM_KVS]
    return xv / d[DM_KVR]
