"""Adaptive sliding mode controller with the improved-RBF observer and the valve dead-zone
compensator (paper eqs. 12-19, 27-37, corrected as in docs/paper-deviations.md)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .common import integrate_allowed, opening_command, sat
from .design import drift_speed, filter_pressures, full_opening_speed
from .layout import (DM_N, DM_PS, G_ALPHA, G_BETA, G_E_SCALE, G_EPS, G_K1, G_K2, G_K3, G_PHI,
                     G_USE_RBF, G_V_SCALE, S_DHAT, S_INTEG, S_P1_FILT, S_P2_FILT, S_SURFACE, S_U)
from .rbf import rbf_step


@njit(cache=True, error_model="numpy", inline="always")
def asmc_update(st: np.ndarray, g: np.ndarray, d: np.ndarray, x: float, p1: float, p2: float,
                xr: float, vr: float, dt: float) -> float:
    """One sample -> command [V], unsaturated.

    ``e = x - xr`` (eq. 28), ``s = e + k1 int(e)`` (eq. 27 without de/dt: the first-order
    design model gives it relative degree 0). Power-rate reaching law (eq. 30 corrected):
    ``r = eps |s|^alpha sat(s/phi) + k2 |s|^beta s``. Desired rod speed (eq. 34 corrected)
    ``v_d = -f - f1_hat + vr - k1 e - k3 s - r``; desired opening ``xv_d = v_d / g``; command
    from the dead-zone inverse (eqs. 12-14 corrected). The design model (``f``, ``g`` and the
    observer's load-pressure input) sees the filtered measured pressures.
    Units (SI): k1, k3 [1/s], eps [m^(1-alpha)/s], k2 [1/(m^beta s)], phi [m].
    """
    filter_pressures(st, g, p1, p2, dt)
    p1f, p2f = st[S_P1_FILT], st[S_P2_FILT]
    e = x - xr
    s = e + g[G_K1] * st[S_INTEG]
    a_s = abs(s)
    pow_alpha = a_s ** g[G_ALPHA]
    pow_beta = pow_alpha if g[G_BETA] == g[G_ALPHA] else a_s ** g[G_BETA]   # one pow if equal
    reach = g[G_EPS] * pow_alpha * sat(s / g[G_PHI]) + g[G_K2] * pow_beta * s
    v_known = -drift_speed(p1f, p2f, d) + vr - g[G_K1] * e - g[G_K3] * s - reach
    # observer estimate at the current input; adaptation is frozen while the previous
    # sample's desired opening saturated the valve
    f_hat = 0.0
    if g[G_USE_RBF] != 0.0:
        z_p = (p1f - d[DM_N] * p2f) / d[DM_PS]
        f_hat = rbf_step(st, g, e / g[G_E_SCALE], vr / g[G_V_SCALE], z_p, s, dt,
                         abs(st[S_U]) < 1.0)
    st[S_DHAT] = f_hat
    v_d = v_known - f_hat
    extend = v_d >= 0.0
    xv_d = v_d / full_opening_speed(p1f, p2f, extend, d)
    st[S_U] = xv_d
    if integrate_allowed(xv_d, 1.0, -e):
        st[S_INTEG] += e * dt
    st[S_SURFACE] = s
    xv_c = sat(xv_d)
    return opening_command(xv_c, extend, g, d)
