"""Improved RBF network of the ASMC's observer (paper eqs. 15-19, corrected).

Gaussian nodes ``h_j = exp(-||z - c_j||^2 / (2 b^2))`` (eq. 16 with the squared norm) over a
normalised input ``z``; output ``f1_hat = W' h`` (eq. 19). The network is resource-allocating
(Platt 1991; MRAN, Lu et al. 1997): a node is added at ``z`` with zero weight when ``z`` is
farther than ``add_dist`` from every centre while ``|s|`` exceeds ``add_surface``, up to
``max_nodes``; the nearest centre (the paper's ``l1 = argmin_j ||x - c_j||``) moves toward the
sample; two centres closer than ``merge_dist`` (the paper's omega_1) merge into their mean
(eq. 17) and their weights add, so the output does not jump.
Weights follow the sigma-modified law ``dW/dt = gamma s h - sigma W`` (eq. 35, corrected).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import (G_ADD_DIST, G_ADD_SURFACE, G_CENTRE_RATE, G_GAMMA, G_MAX_NODES,
                     G_MERGE_DIST, G_SIGMA, G_WIDTH, RBF_DIM, S_CENTRES, S_NODES, S_WEIGHTS)

# a node farther than sqrt(2 * 40) = 8.9 widths contributes h < 4.3e-18: taken as 0, which
# spares the exp of far nodes (the nodes spread over the input space, most are far)
GAUSSIAN_CUTOFF = 40.0
# a squared distance beyond any the normalised inputs reach, standing for infinity (which the
# exported Structured Text has no literal for)
FAR = 1.0e300


@njit(cache=True, error_model="numpy", inline="always")
def _dist2(st: np.ndarray, j: int, z0: float, z1: float, z2: float) -> float:
    o = j * RBF_DIM
    a, b, c = z0 - st[S_CENTRES + o], z1 - st[S_CENTRES + o + 1], z2 - st[S_CENTRES + o + 2]
    return a * a + b * b + c * c


@njit(cache=True, error_model="numpy", inline="always")
def _remove(st: np.ndarray, j: int, n: int) -> None:
    """Delete node j by moving the last node (n - 1) into its place."""
    last = n - 1
    for c in range(RBF_DIM):
        st[S_CENTRES + j * RBF_DIM + c] = st[S_CENTRES + last * RBF_DIM + c]
        st[S_CENTRES + last * RBF_DIM + c] = 0.0
    st[S_WEIGHTS + j] = st[S_WEIGHTS + last]
    st[S_WEIGHTS + last] = 0.0


@njit(cache=True, error_model="numpy", inline="always")
def rbf_step(st: np.ndarray, g: np.ndarray, z0: float, z1: float, z2: float, s: float, dt: float,
             adapt: bool, prediction: float) -> float:
    """Estimate ``f1_hat`` [m/s] at input z, then grow, adapt, move and merge the network.

    ``prediction`` [m/s^2]: the composite adaptation's term added to ``gamma s`` in the
    weights' law (0: the paper's law)."""
    n = int(st[S_NODES])
    inv2b2 = 0.5 / (g[G_WIDTH] * g[G_WIDTH])
    gamma_s, sigma = g[G_GAMMA] * s, g[G_SIGMA]
    if prediction != 0.0:
        gamma_s += prediction
    # one pass over the nodes: the nearest centre, the output and the weight adaptation
    near = -1
    d2_near = d2_second = FAR           # squared distances from z: nearest, second nearest
    f_hat = 0.0
    for j in range(n):
        d2 = _dist2(st, j, z0, z1, z2)
        if d2 < d2_near:
            near = j
            d2_second = d2_near
            d2_near = d2
        elif d2 < d2_second:
            d2_second = d2
        q = d2 * inv2b2
        h = math.exp(-q) if q < GAUSSIAN_CUTOFF else 0.0
        w = st[S_WEIGHTS + j]
        f_hat += w * h
        if adapt:
            st[S_WEIGHTS + j] = w + dt * (gamma_s * h - sigma * w)
    # growth (resource allocation): a zero-weight node at z, whose h is 1
    if n < int(g[G_MAX_NODES]) and (n == 0 or (d2_near > g[G_ADD_DIST] * g[G_ADD_DIST]
                                               and abs(s) > g[G_ADD_SURFACE])):
        o = n * RBF_DIM
        st[S_CENTRES + o], st[S_CENTRES + o + 1], st[S_CENTRES + o + 2] = z0, z1, z2
        st[S_WEIGHTS + n] = 0.0 + dt * gamma_s if adapt else 0.0
        near = n
        n += 1
        d2_second, d2_near = d2_near, 0.0
    # the winning centre moves toward the sample
    o = near * RBF_DIM
    r = g[G_CENTRE_RATE]
    st[S_CENTRES + o] += r * (z0 - st[S_CENTRES + o])
    st[S_CENTRES + o + 1] += r * (z1 - st[S_CENTRES + o + 1])
    st[S_CENTRES + o + 2] += r * (z2 - st[S_CENTRES + o + 2])
    # merge the winner with any node closer than merge_dist (eq. 17), weights summed. The
    # winner moved to |z - c'| = |1 - r| |z - c|, so (triangle inequality) no other centre is
    # nearer to it than sqrt(d2_second) - |1 - r| sqrt(d2_near): when that clears merge_dist
    # (by a margin far above rounding) there is nothing to merge and the pass is skipped,
    # as it is for about 19 updates in 20.
    m = g[G_MERGE_DIST]
    if (math.sqrt(d2_second) - abs(1.0 - r) * math.sqrt(d2_near)
            > m + 1e-9 * (1.0 + m + math.sqrt(d2_second))):
        st[S_NODES] = n
        return f_hat
    m2 = m * m
    j = 0
    while j < n:
        if j != near and _dist2(st, j, st[S_CENTRES + o], st[S_CENTRES + o + 1],
                                st[S_CENTRES + o + 2]) < m2:
            oj = j * RBF_DIM
            for c in range(RBF_DIM):
                st[S_CENTRES + o + c] = 0.5 * (st[S_CENTRES + o + c] + st[S_CENTRES + oj + c])
            st[S_WEIGHTS + near] += st[S_WEIGHTS + j]
            if near == n - 1:          # the winner is about to be moved into slot j
                near = j
            _remove(st, j, n)
            n -= 1
            o = near * RBF_DIM
        else:
            j += 1
    st[S_NODES] = n
    return f_hat
