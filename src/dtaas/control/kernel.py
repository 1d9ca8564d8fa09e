"""One controller sample with its safety guard: the only entry point the loops call.

A non-finite, out-of-range or stale measurement (or a reference outside the stroke) puts the valve in its safe state (0 V:
closed centre, holding position), sets the fault flag and leaves the law's state untouched,
so that the controller resumes from where it was when good data return.
"""

from __future__ import annotations

import math

from numba import njit

from .asmc import asmc_update
from .layout import (ASMC, DM_L, DM_ULIM, FAULT_NONE, FAULT_NONFINITE, FAULT_RANGE,
                     FAULT_REFERENCE, FAULT_STALE,
                     G_P_MAX, G_WATCHDOG, G_X_MARGIN, PID, S_FAULT, S_FAULT_CODE, S_LAST_P1,
                     S_LAST_P2, S_LAST_X, S_STALE, S_STARTED, SMC)
from .pid import pid_update
from .smc import smc_update

MAX_REFERENCE_SPEED = 10.0   # m/s: far beyond any valve's full-opening speed


@njit(cache=True)
def _fault(st, code):
    st[S_FAULT] = 1.0
    st[S_FAULT_CODE] = code
    st[S_STARTED] = 0.0          # the PID's derivative filter restarts on good data
    return 0.0


@njit(cache=True)
def controller_step(kind, st, g, d, x, p1, p2, xr, vr, dt):
    """Measured x [m], p1, p2 [Pa]; reference xr [m], vr [m/s] -> saturated command [V]."""
    if not (math.isfinite(x) and math.isfinite(p1) and math.isfinite(p2)
            and math.isfinite(xr) and math.isfinite(vr)):
        return _fault(st, FAULT_NONFINITE)
    margin, p_max, stroke = g[G_X_MARGIN], g[G_P_MAX], d[DM_L]
    if (x < -margin or x > stroke + margin or p1 < -0.01 * p_max or p1 > 1.01 * p_max
            or p2 < -0.01 * p_max or p2 > 1.01 * p_max):
        return _fault(st, FAULT_RANGE)
    if xr < -margin or xr > stroke + margin or abs(vr) > MAX_REFERENCE_SPEED:
        return _fault(st, FAULT_REFERENCE)
    if x == st[S_LAST_X] and p1 == st[S_LAST_P1] and p2 == st[S_LAST_P2]:
        st[S_STALE] += 1.0
    else:
        st[S_STALE] = 0.0
    st[S_LAST_X], st[S_LAST_P1], st[S_LAST_P2] = x, p1, p2
    if g[G_WATCHDOG] > 0.0 and st[S_STALE] >= g[G_WATCHDOG]:
        return _fault(st, FAULT_STALE)
    if kind == PID:
        u = pid_update(st, g, d, x, xr, vr, dt)
    elif kind == SMC:
        u = smc_update(st, g, d, x, p1, p2, xr, vr, dt)
    elif kind == ASMC:
        u = asmc_update(st, g, d, x, p1, p2, xr, vr, dt)
    else:
        u = math.nan
    if not math.isfinite(u):
        return _fault(st, FAULT_NONFINITE)
    st[S_FAULT] = 0.0
    st[S_FAULT_CODE] = FAULT_NONE
    lim = d[DM_ULIM]
    return min(max(u, -lim), lim)
