"""Linear active disturbance rejection control (ADRC) on the first-order design model, a
baseline beside the paper's controllers (docs/baselines.md).

Design model ``dx/dt = f + g xv + d`` (:mod:`dtaas.control.design`): ``g`` the rod speed at
full opening at the filtered measured pressures, ``f`` the known leakage drift, ``d`` all
the rest (load, friction, model error, and without the dead-zone inverse the dead zone). A
linear extended state observer (Gao, 2003: bandwidth parameterisation) estimates the position
``z1`` and the total disturbance ``z2 ~ d`` [m/s]; the law cancels ``z2`` and closes a
proportional loop of bandwidth ``omega_c`` on ``z1`` with reference-velocity feed-forward.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .common import opening_command, sat
from .design import drift_speed, filter_pressures, full_opening_speed
from .layout import (G_OMEGA_C, G_OMEGA_O, S_DHAT, S_P1_FILT, S_P2_FILT, S_STARTED, S_SURFACE,
                     S_U, S_XHAT)


@njit(cache=True, error_model="numpy", inline="always")
def adrc_update(st: np.ndarray, g: np.ndarray, d: np.ndarray, x: float, p1: float, p2: float,
                xr: float, vr: float, dt: float) -> float:
    """One sample -> command [V], unsaturated.

    Observer (forward Euler, gains ``l1 = 2 omega_o``, ``l2 = omega_o^2``: both discrete
    poles at ``1 - omega_o dt``), driven by the opening ``xv`` it commanded at the previous
    sample, which the valve holds over this one:
    ``z1 += dt (z2 + f + g xv + l1 (x - z1))``, ``z2 += dt l2 (x - z1)``.
    Law: ``v_d = vr + omega_c (xr - z1) - z2 - f``, ``xv = sat(v_d / g)``, and the command
    from the dead-zone inverse (or ``xv / k_v`` without it). omega_c, omega_o [rad/s].
    """
    if st[S_STARTED] == 0.0:          # first sample, or the first good one after a fault
        st[S_XHAT] = x
        st[S_DHAT] = 0.0
        st[S_U] = 0.0
    filter_pressures(st, g, p1, p2, dt)
    p1f, p2f = st[S_P1_FILT], st[S_P2_FILT]
    drift = drift_speed(p1f, p2f, d)
    xv_prev = st[S_U]
    error = x - st[S_XHAT]
    w_o = g[G_OMEGA_O]
    model_speed = drift + xv_prev * full_opening_speed(p1f, p2f, xv_prev >= 0.0, d)
    st[S_XHAT] += dt * (st[S_DHAT] + model_speed + 2.0 * w_o * error)
    st[S_DHAT] += dt * w_o * w_o * error
    v_d = vr + g[G_OMEGA_C] * (xr - st[S_XHAT]) - st[S_DHAT] - drift
    extend = v_d >= 0.0
    xv_c = sat(v_d / full_opening_speed(p1f, p2f, extend, d))
    st[S_U] = xv_c
    st[S_SURFACE] = x - xr
    return opening_command(xv_c, extend, g, d)
