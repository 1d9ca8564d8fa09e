"""Adaptive robust backstepping on the load-pressure model (ARC), a baseline beside the
paper's controllers (docs/baselines.md).

In the line of Yao, Bu, Reedy and Chiu (2000, single-rod hydraulic actuators) with the
command filter of dynamic surface control (Swaroop, Hedrick, Yip and Gerdes, 2000), on a
third-order design model of each cylinder that, unlike the SMC's and ASMC's, holds the
pressure dynamics and uses both measured chamber pressures:

* ``M dv/dt = F - b v - W``, ``F = A1 p1 - A2 p2`` the measured hydraulic force [N], ``W``
  the load (the platform's weight share, friction, everything else) [N], estimated;
* ``dF/dt = G(x, p, sign xv) xv - H(x) v`` (:func:`~dtaas.control.design.force_rate_gain`,
  :func:`~dtaas.control.design.force_rate_damping`).

Backstepping: ``z1 = x - xr``, ``z2 = v - (vr - k1 z1)``, the desired force
``F_d = M (a_r - k1 (v - vr) - k2 z2) + b v + W_hat``, ``z3 = F - F_f`` and the opening
``xv = sat((dF_f/dt - k3 z3 + H v) / G)`` through the dead-zone inverse. ``v`` is the
filtered derivative of the position, ``a_r`` the difference of the reference velocity,
``F_f`` ``F_d`` through a first-order filter whose output rate replaces the analytic
derivative of ``F_d``. The load estimate follows ``dW_hat/dt = -gamma z2`` with projection
onto what the cylinder can push, ``[-ps A2, ps A1]``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .common import filter_rate, opening_command, sat
from .design import force_rate_damping, force_rate_gain, full_opening_speed
from .layout import (DM_A1, DM_A2, DM_MASS, DM_PS, DM_VISCOUS, G_FORCE_FILTER, G_GAMMA_LOAD, G_K1,
                     G_K2, G_K3, G_VELOCITY_FILTER, S_DFILT, S_FORCE_FILT, S_INTEG, S_STARTED,
                     S_SURFACE, S_U, S_VR_PREV, S_XPREV)


@njit(cache=True, error_model="numpy", inline="always")
def arc_update(st: np.ndarray, g: np.ndarray, d: np.ndarray, x: float, p1: float, p2: float,
               xr: float, vr: float, dt: float) -> float:
    """One sample: x [m], p1, p2 [Pa], xr [m], vr [m/s] -> command [V], unsaturated.

    k1, k2, k3 [1/s]; gamma [N/m] (load estimate rate per m/s of ``z2``); the velocity and
    force filters' time constants [s] (first order, backward Euler). On the first sample,
    and on the first good one after a fault, the filters start afresh and the load estimate
    at the measured force (a rod at rest carries its load).
    """
    force = d[DM_A1] * p1 - d[DM_A2] * p2
    if st[S_STARTED] == 0.0:
        st[S_XPREV] = x
        st[S_DFILT] = 0.0
        st[S_VR_PREV] = vr
        st[S_INTEG] = force
        st[S_FORCE_FILT] = force
        st[S_STARTED] = 1.0
    filter_rate(st, x, g[G_VELOCITY_FILTER], dt)
    v = st[S_DFILT]
    a_r = (vr - st[S_VR_PREV]) / dt
    st[S_VR_PREV] = vr
    z1 = x - xr
    # the desired speed, within what the valve can give at these pressures
    speed = vr - g[G_K1] * z1
    v_max = full_opening_speed(p1, p2, speed >= 0.0, d)
    speed = min(max(speed, -v_max), v_max)
    z2 = v - speed
    f_d = (d[DM_MASS] * (a_r - g[G_K1] * (v - vr) - g[G_K2] * z2) + d[DM_VISCOUS] * speed
           + st[S_INTEG])
    tau = g[G_FORCE_FILTER]
    f_rate = (f_d - st[S_FORCE_FILT]) / (tau + dt)
    st[S_FORCE_FILT] += dt * f_rate
    z3 = force - st[S_FORCE_FILT]
    demand = f_rate - g[G_K3] * z3 + force_rate_damping(x, d) * speed
    extend = demand >= 0.0
    xv_d = demand / force_rate_gain(x, p1, p2, extend, d)
    xv = sat(xv_d)
    if xv == xv_d:            # adapt the load only while the valve is not saturated
        load = st[S_INTEG] - dt * g[G_GAMMA_LOAD] * z2
        st[S_INTEG] = min(max(load, -d[DM_PS] * d[DM_A2]), d[DM_PS] * d[DM_A1])
    st[S_U] = xv
    st[S_SURFACE] = z1
    return opening_command(xv, extend, g, d)
