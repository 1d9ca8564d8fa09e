"""Adaptive sliding mode controller with the improved-RBF observer and the valve dead-zone
compensator (paper eqs. 12-19, 27-37, corrected as in docs/paper-deviations.md)."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..plant.model import dead_zone
from .common import filter_rate, integrate_allowed, opening_command, sat
from .design import drift_speed, filter_pressures, full_opening_speed
from .layout import (DM_KVR, DM_KVS, DM_N, DM_PS, DM_UVR, DM_UVS, G_ALPHA, G_BETA, G_E_SCALE,
                     G_EPS, G_K1, G_K2, G_K3, G_PHI, G_PRED_FILTER, G_PRED_GAIN, G_USE_RBF,
                     G_V_SCALE, S_DFILT, S_DHAT, S_INTEG, S_LAST_U, S_MODEL_FILT, S_P1_FILT,
                     S_P2_FILT, S_STARTED, S_SURFACE, S_U, S_XPREV)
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
    With ``prediction_gain`` > 0 the weights also follow the prediction error
    (:func:`prediction_error`, composite adaptation).
    """
    if st[S_STARTED] == 0.0:
        st[S_XPREV] = x
        st[S_DFILT] = 0.0
        st[S_MODEL_FILT] = 0.0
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
        pred = 0.0
        if g[G_PRED_GAIN] != 0.0:
            pred = g[G_PRED_GAIN] * prediction_error(st, g, d, x, p1f, p2f, dt)
        f_hat = rbf_step(st, g, e / g[G_E_SCALE], vr / g[G_V_SCALE], z_p, s, dt,
                         abs(st[S_U]) < 1.0, pred)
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


@njit(cache=True, error_model="numpy", inline="always")
def prediction_error(st: np.ndarray, g: np.ndarray, d: np.ndarray, x: float, p1f: float,
                     p2f: float, dt: float) -> float:
    """Composite adaptation (Slotine and Li, 1989): the measured rod speed minus the design
    model's under the command the valve holds now [m/s], both through the same first-order
    filter (``prediction_filter`` [s], backward Euler).

    The model speed is ``f + g xv + f1_hat`` with ``xv`` the design dead zone's output for the
    previous command (the guard's, held over this sample), so an opening the dead-zone
    inverse swallows predicts no motion; ``f1_hat`` is the previous sample's estimate.
    """
    xv = dead_zone(st[S_LAST_U], d[DM_UVR], d[DM_UVS], d[DM_KVR], d[DM_KVS])
    model = drift_speed(p1f, p2f, d) + xv * full_opening_speed(p1f, p2f, xv >= 0.0, d) \
        + st[S_DHAT]
    filter_rate(st, x, g[G_PRED_FILTER], dt)
    st[S_MODEL_FILT] += dt / (g[G_PRED_FILTER] + dt) * (model - st[S_MODEL_FILT])
    return st[S_DFILT] - st[S_MODEL_FILT]
