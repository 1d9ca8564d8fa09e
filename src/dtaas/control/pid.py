"""PID (paper sec. 4.1) with saturation, conditional-integration anti-windup and a filtered
derivative on the measurement (no derivative kick on reference steps)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .common import filter_rate, integrate_allowed
from .layout import (DM_ULIM, G_KD, G_KFF, G_KI, G_KP, G_TF, S_DFILT, S_INTEG, S_STARTED, S_SURFACE,
                     S_XPREV)


@njit(cache=True, error_model="numpy", inline="always")
def pid_update(st: np.ndarray, g: np.ndarray, d: np.ndarray, x: float, xr: float, vr: float,
               dt: float) -> float:
    """One sample: position x, reference xr [m] and its velocity vr [m/s] -> command [V].

    ``u = kP e + kI integral(e) - kD dx_f/dt + kFF vr`` with ``e = xr - x``; kP [V/m],
    kI [V/(m s)], kD [V s/m], kFF [V s/m] (velocity feed-forward, 0 in the paper's PID); the
    derivative filter has time constant G_TF [s] (first order, backward Euler). Unsaturated.
    """
    if st[S_STARTED] == 0.0:
        st[S_XPREV] = x
        st[S_DFILT] = 0.0
        st[S_STARTED] = 1.0
    e = xr - x
    filter_rate(st, x, g[G_TF], dt)
    u = g[G_KP] * e + g[G_KI] * st[S_INTEG] - g[G_KD] * st[S_DFILT] + g[G_KFF] * vr
    if integrate_allowed(u, d[DM_ULIM], g[G_KI] * e):
        st[S_INTEG] += e * dt
    st[S_SURFACE] = e
    return u
