"""Integration of the truth model over one sample with held inputs: the adaptive default and
the fixed-step alternative.

``dopri5`` (the default) is the Dormand-Prince 5(4) pair (Dormand & Prince 1980; Hairer,
Norsett & Wanner, *Solving ODEs I*, sec. II.4-5; the method of SciPy's ``RK45``) with its
embedded error estimate and the standard step-size control. Each sample is integrated
exactly to its end (the held command jumps there); the step size carries over from sample to
sample, so a quiet plant takes one step per sample and a stiff one as many as its accuracy
needs. ``rk4`` is the classical Runge-Kutta method with ``substeps`` fixed steps per sample:
a constant cost per sample, as on a real-time target.

The tolerances bound each step's local error per state ``j``:
``|err_j| <= atol_j + rtol max(|y_j|, |y_j_new|)`` in the root-mean-square sense (as SciPy).
The absolute parts (:func:`absolute_tolerances`) are far below what the sensors resolve; they
decide for states near zero, above all the velocity of a rod at rest, and ``rtol`` elsewhere.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import N_CYL_STATE, N_STATE, P1, P2, V, X, XV, XVD
from .model import _rhs, spool_rates, spool_reference

DOPRI5, RK4 = 0, 1
INTEGRATORS = {"dopri5": DOPRI5, "rk4": RK4}
N_WORK = 8               # scratch rows: seven stages and the stage state
N_STATS = 3              # derivative evaluations, accepted steps, rejected steps
MIN_STEP_FRACTION = 1e-9   # a step below this fraction of the sample time is a failure

# Butcher tableau of Dormand-Prince 5(4) (autonomous with held input: no stage times)
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84   # 5th order
# 5th-order minus embedded 4th-order weights (stage 7 is the derivative at the new state)
E1, E3, E4, E5, E6, E7 = (71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525,
                          -1 / 40)
_SAFETY, _FAC_MIN, _FAC_MAX = 0.9, 0.2, 5.0
_ERR_FAC_MAX = (_SAFETY / _FAC_MAX) ** 5   # below it SAFETY err^-1/5 exceeds FAC_MAX: no pow
_JIT = dict(cache=True, error_model="numpy")


def absolute_tolerances(reference: bool = False) -> np.ndarray:
    """Per-state absolute tolerances: position 1e-12 m, velocity 1e-10 m/s, pressures 1e-3 Pa,
    spool 1e-9 (of full opening) and spool rate 1e-6 1/s.

    ``reference=True`` tightens the spool entries 1000 times (1e-12, 1e-9 1/s), for the Radau
    oracle of :mod:`dtaas.reference`. For dopri5 the looser spool entries cost no accuracy in
    the rod positions (on every built-in scenario, and on drawn plants near their stability
    limit) and save about a fifth of the steps on drawn plants (docs/performance.md); the
    position, velocity and pressure entries do matter there, and stay tight.
    """
    spool, spool_rate = (1e-12, 1e-9) if reference else (1e-9, 1e-6)
    atol = np.empty(N_STATE)
    for i in range(2):
        o = i * N_CYL_STATE
        atol[o + X], atol[o + V] = 1e-12, 1e-10
        atol[o + P1] = atol[o + P2] = 1e-3
        atol[o + XV], atol[o + XVD] = spool, spool_rate
    return atol


def failure_message(where: str, integrator: str) -> str:
    """The one-line error of a plant that :func:`advance` could not take ``where``."""
    return (f"the plant could not be integrated past {where} ({integrator}): its state became "
            f"non-finite or too stiff to step (step below {MIN_STEP_FRACTION:g} Ts); check "
            f"the plant parameters")


@njit(**_JIT)
def rk4_steps(y, u, dist, k, h, n, work):
    """Advance ``y`` in place by ``n`` classical RK4 steps of ``h`` [s] with held inputs.

    ``work`` is a scratch array of at least (5, N_STATE). The spool references, constant over
    the sample, are computed once.
    """
    k1, k2, k3, k4, ys = work[0], work[1], work[2], work[3], work[4]
    r0, r1 = spool_reference(u[0], dist, 0, k), spool_reference(u[1], dist, 1, k)
    for _ in range(n):
        _rhs(y, r0, r1, dist, k, k1)
        for j in range(N_STATE):
            ys[j] = y[j] + 0.5 * h * k1[j]
        _rhs(ys, r0, r1, dist, k, k2)
        for j in range(N_STATE):
            ys[j] = y[j] + 0.5 * h * k2[j]
        _rhs(ys, r0, r1, dist, k, k3)
        for j in range(N_STATE):
            ys[j] = y[j] + h * k3[j]
        _rhs(ys, r0, r1, dist, k, k4)
        for j in range(N_STATE):
            y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(**_JIT)
def dopri5_sample(y, u, dist, k, ts, rtol, atol, step, work, stats, only_command_changed):
    """Advance ``y`` in place over one sample ``ts`` [s] with held inputs, adaptively.

    ``step[0]`` [s] is the step size to try first; on return it holds the size proposed for
    the next sample. Within the sample the remaining time is split into equal steps no longer
    than the proposal, so the last step ends exactly at ``ts``. ``stats`` (int64) counts
    derivative evaluations, accepted and rejected steps. ``work`` is (N_WORK, N_STATE); on
    return ``work[0]`` is the derivative at the new ``y``. With ``only_command_changed`` the
    call continues the previous one with the same disturbances: only the spool entries of
    ``work[0]`` are refreshed for the new command (the same bits as a full evaluation, one
    evaluation saved per sample).
    Returns False if the step size falls below ``MIN_STEP_FRACTION * ts`` (``y`` then holds
    the state after one last such step): the plant is not integrable as given (non-finite
    states).
    """
    k1, k2, k3, k4, k5, k6, k7, ys = (work[0], work[1], work[2], work[3], work[4], work[5],
                                      work[6], work[7])
    r0, r1 = spool_reference(u[0], dist, 0, k), spool_reference(u[1], dist, 1, k)
    if only_command_changed:
        spool_rates(y, 0, r0, dist, k, k1)
        spool_rates(y, 1, r1, dist, k, k1)
    else:
        _rhs(y, r0, r1, dist, k, k1)
        stats[0] += 1
    t, h, rejected, failed = 0.0, min(step[0], ts), False, False
    while True:
        rest = ts - t
        n_left = max(math.ceil(rest / h - 1e-9), 1)
        hh = rest / n_left
        for j in range(N_STATE):
            ys[j] = y[j] + hh * A21 * k1[j]
        _rhs(ys, r0, r1, dist, k, k2)
        for j in range(N_STATE):
            ys[j] = y[j] + hh * (A31 * k1[j] + A32 * k2[j])
        _rhs(ys, r0, r1, dist, k, k3)
        for j in range(N_STATE):
            ys[j] = y[j] + hh * (A41 * k1[j] + A42 * k2[j] + A43 * k3[j])
        _rhs(ys, r0, r1, dist, k, k4)
        for j in range(N_STATE):
            ys[j] = y[j] + hh * (A51 * k1[j] + A52 * k2[j] + A53 * k3[j] + A54 * k4[j])
        _rhs(ys, r0, r1, dist, k, k5)
        for j in range(N_STATE):
            ys[j] = y[j] + hh * (A61 * k1[j] + A62 * k2[j] + A63 * k3[j] + A64 * k4[j]
                                 + A65 * k5[j])
        _rhs(ys, r0, r1, dist, k, k6)
        for j in range(N_STATE):
            ys[j] = y[j] + hh * (B1 * k1[j] + B3 * k3[j] + B4 * k4[j] + B5 * k5[j]
                                 + B6 * k6[j])
        _rhs(ys, r0, r1, dist, k, k7)
        stats[0] += 6
        total = 0.0
        for j in range(N_STATE):
            e = hh * (E1 * k1[j] + E3 * k3[j] + E4 * k4[j] + E5 * k5[j] + E6 * k6[j]
                      + E7 * k7[j])
            scale = atol[j] + rtol * max(abs(y[j]), abs(ys[j]))
            total += (e / scale) ** 2
        err = math.sqrt(total / N_STATE)
        if err <= 1.0 or failed:
            fac = _FAC_MAX if err < _ERR_FAC_MAX else min(_FAC_MAX, _SAFETY * err ** -0.2)
            h = hh * (min(fac, 1.0) if rejected else fac)
            rejected = False
            stats[1] += 1
            for j in range(N_STATE):
                y[j] = ys[j]
                k1[j] = k7[j]                     # first same as last
            if n_left == 1 or failed:        # one exit only: an early return costs 20 %
                step[0] = min(h, ts)
                return not failed
            t += hh
        else:                                    # also a NaN error: retry smaller
            fac = _SAFETY * err ** -0.2 if err == err else _FAC_MIN
            h = hh * max(_FAC_MIN, min(fac, 1.0))
            rejected = True
            stats[2] += 1
            failed = h < MIN_STEP_FRACTION * ts   # take one last step and give up


@njit(**_JIT, inline="always")
def advance(method, y, u, dist, k, ts, substeps, rtol, atol, step, work, stats,
            only_command_changed):
    """Advance ``y`` over one sample with ``method`` (``DOPRI5`` or ``RK4``); False on failure.

    ``only_command_changed``: this sample continues the previous call's with the same
    disturbances (see :func:`dopri5_sample`)."""
    if method == RK4:
        rk4_steps(y, u, dist, k, ts / substeps, substeps, work)
        stats[0] += 4 * substeps
        stats[1] += substeps
        for j in range(N_STATE):
            if not math.isfinite(y[j]):
                return False
        return True
    return dopri5_sample(y, u, dist, k, ts, rtol, atol, step, work, stats,
                         only_command_changed)
