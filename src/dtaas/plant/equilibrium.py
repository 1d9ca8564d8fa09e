"""Static equilibrium of the closed-centre valve: the initial state of every scenario."""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from ..params import Params
from .layout import (K_A1, K_A2, K_CE, K_CI, K_G1, K_G2, K_PS, K_PT, N_CYL_STATE, N_STATE, P1,
                     P2, X, pack)
from .model import relief_flow, valve_flows


def equilibrium_state(params: Params, x_front: float, x_rear: float) -> np.ndarray:
    """State at rest with the valves at null and the rods at ``x_front``, ``x_rear`` [m].

    Each rod carries its static load ``G_i``: ``A1 p1 - A2 p2 = G_i``. Of that family of
    pressures, the one kept is where both chambers' null-leakage flows imply the same (tiny)
    rod velocity, ``Q1/A1 + Q2/A2 = 0``, so that the pressures start on their slow manifold.
    """
    k = pack(params)
    y = np.zeros(N_STATE)
    a1, a2 = k[K_A1], k[K_A2]
    for i, (x, load) in enumerate(((x_front, k[K_G1]), (x_rear, k[K_G2]))):
        def drift_mismatch(p2: float) -> float:
            p1 = (load + a2 * p2) / a1
            q_a, q_b = valve_flows(0.0, p1, p2, k)
            q_int = k[K_CI] * (p1 - p2)
            q1 = q_a - q_int - k[K_CE] * p1 - relief_flow(p1, k)
            q2 = q_b + q_int - k[K_CE] * p2 - relief_flow(p2, k)
            return q1 / a1 + q2 / a2
        p2 = brentq(drift_mismatch, k[K_PT], k[K_PS], xtol=1e-6, rtol=1e-14)
        o = i * N_CYL_STATE
        y[o + X], y[o + P2], y[o + P1] = x, p2, (load + a2 * p2) / a1
    return y
