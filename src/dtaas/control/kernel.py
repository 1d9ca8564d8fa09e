"""One controller sample with its safety guard: the only entry point the loops call.

A non-finite, out-of-range or stale measurement (readings frozen while the valve is
commanded open), a reference outside the stroke, or a tracking error that stays large
without decreasing (a stuck valve) puts the valve in its safe state (0 V: closed centre,
holding position), sets the fault flag and leaves the law's state untouched, so that the
controller resumes from where it was when good data return.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .adrc import adrc_update
from .arc import arc_update
from .asmc import asmc_update
from .common import filter_load_pressure
from .layout import (ADRC, ARC, ASMC, DM_L, DM_N, DM_ULIM, DM_UVR, DM_UVS, FAULT_NONE,
                     FAULT_NONFINITE, FAULT_RANGE, FAULT_REFERENCE, FAULT_STALE, FAULT_TRACKING,
                     G_DAMP_FILTER, G_DAMP_GAIN, G_P_MAX, G_TRACK_LIMIT, G_TRACK_SAMPLES,
                     G_WATCHDOG, G_X_MARGIN, PID, S_FAULT, S_FAULT_CODE, S_LAST_P1, S_LAST_P2,
                     S_LAST_U, S_LAST_X, S_PL_LOW, S_STALE, S_STARTED, S_TRACK_COUNT,
                     S_TRACK_PHASE, S_TRACK_REF, SMC)
from .pid import pid_update
from .smc import smc_update

MAX_REFERENCE_SPEED = 10.0   # m/s: far beyond any valve's full-opening speed
TRACK_CHECK = 50.0           # samples between two looks of the tracking supervision
TRACK_MIN_STEP = 5.0e-5      # m: progress toward the reference that counts (2.5 x noise)
# V beyond a design-model dead-zone breakpoint for a command to count as open (stale watchdog):
# covers breakpoints off by up to 0.8 V (the Monte Carlo ranges), as a command counted open on a
# valve still shut would trip a healthy still sensor
STALE_OPEN_MARGIN = 1.0


@njit(cache=True, error_model="numpy", inline="always")
def _fault(st: np.ndarray, code: int) -> float:
    st[S_FAULT] = 1.0
    st[S_FAULT_CODE] = code
    st[S_STARTED] = 0.0          # the derivative and pressure filters restart on good data
    st[S_LAST_U] = 0.0
    return 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _stale(st: np.ndarray, g: np.ndarray, d: np.ndarray, x: float, p1: float, p2: float) -> bool:
    """Stale-sensor watchdog: x [m], p1, p2 [Pa] all bit-identical to the previous sample
    while the previous command [V] opened the valve (beyond a design-model dead-zone
    breakpoint by ``STALE_OPEN_MARGIN``), for ``G_WATCHDOG`` such samples since a reading
    last changed. An open valve moves the rod or changes the pressures, so only a frozen
    sensor repeats then; a still rod with the valve closed never counts. The count holds
    while the valve is closed, so a tripped watchdog (which closes it) holds until a reading
    changes."""
    if x == st[S_LAST_X] and p1 == st[S_LAST_P1] and p2 == st[S_LAST_P2]:
        u = st[S_LAST_U]
        if u > d[DM_UVS] + STALE_OPEN_MARGIN or u < d[DM_UVR] - STALE_OPEN_MARGIN:
            st[S_STALE] += 1.0
    else:
        st[S_STALE] = 0.0
    st[S_LAST_X], st[S_LAST_P1], st[S_LAST_P2] = x, p1, p2
    return g[G_WATCHDOG] > 0.0 and st[S_STALE] >= g[G_WATCHDOG]


@njit(cache=True, error_model="numpy", inline="always")
def _tracking_lost(st: np.ndarray, g: np.ndarray, x: float, xr: float) -> bool:
    """Supervision of a stuck valve or a runaway: looking every ``TRACK_CHECK`` samples, the
    error stays above the limit while the rod does not approach the reference (it moved less
    than ``TRACK_MIN_STEP`` toward it), for at least ``G_TRACK_SAMPLES`` samples. A large
    error that is being worked off (a big step, a lagging sine) never trips it."""
    st[S_TRACK_PHASE] += 1.0
    if st[S_TRACK_PHASE] >= TRACK_CHECK:
        st[S_TRACK_PHASE] = 0.0
        e = x - xr
        sign = 1.0 if e > 0.0 else -1.0
        approach = (st[S_TRACK_REF] - x) * sign
        stuck = abs(e) > g[G_TRACK_LIMIT] and approach < TRACK_MIN_STEP
        st[S_TRACK_COUNT] = st[S_TRACK_COUNT] + TRACK_CHECK if stuck else 0.0
        st[S_TRACK_REF] = x
    return st[S_TRACK_COUNT] >= g[G_TRACK_SAMPLES]


@njit(cache=True, error_model="numpy", inline="always")
def guard(st: np.ndarray, g: np.ndarray, d: np.ndarray, x: float, p1: float, p2: float,
          xr: float, vr: float) -> int:
    """The safety guard's verdict on one sample (measured x [m], p1, p2 [Pa], reference xr
    [m], vr [m/s]): a fault code, ``FAULT_NONE`` if the law may run."""
    if not (math.isfinite(x) and math.isfinite(p1) and math.isfinite(p2)
            and math.isfinite(xr) and math.isfinite(vr)):
        return FAULT_NONFINITE
    margin, p_max, stroke = g[G_X_MARGIN], g[G_P_MAX], d[DM_L]
    if (x < -margin or x > stroke + margin or p1 < -0.01 * p_max or p1 > 1.01 * p_max
            or p2 < -0.01 * p_max or p2 > 1.01 * p_max):
        return FAULT_RANGE
    if xr < -margin or xr > stroke + margin or abs(vr) > MAX_REFERENCE_SPEED:
        return FAULT_REFERENCE
    if _stale(st, g, d, x, p1, p2):
        return FAULT_STALE
    if g[G_TRACK_LIMIT] > 0.0:
        if _tracking_lost(st, g, x, xr):
            return FAULT_TRACKING
    return FAULT_NONE


@njit(cache=True, error_model="numpy", inline="always")
def accept(st: np.ndarray, d: np.ndarray, u: float) -> float:
    """The guard's last word on a law's command ``u`` [V]: non-finite is a fault (0 V),
    anything else is saturated to the valve's input range."""
    if not math.isfinite(u):
        return _fault(st, FAULT_NONFINITE)
    st[S_FAULT] = 0.0
    st[S_FAULT_CODE] = FAULT_NONE
    lim = d[DM_ULIM]
    st[S_LAST_U] = min(max(u, -lim), lim)
    return st[S_LAST_U]


@njit(cache=True, error_model="numpy", inline="always")
def controller_step(kind: int, st: np.ndarray, g: np.ndarray, d: np.ndarray, x: float, p1: float,
                    p2: float, xr: float, vr: float, dt: float) -> float:
    """Measured x [m], p1, p2 [Pa]; reference xr [m], vr [m/s] -> saturated command [V].

    With a damping gain ``G_DAMP_GAIN`` [V/Pa] the law's command is joined by active damping
    (dynamic pressure feedback; Merritt, *Hydraulic Control Systems*, 1967, sec. 8.6):
    ``- k_d (pL - LP(pL))``, the load pressure ``pL = p1 - n p2`` high-passed with the time
    constant ``G_DAMP_FILTER`` [s] (:func:`filter_load_pressure`). The high pass keeps a held
    load out of it (no droop); at the load resonance it acts as a damper across the oil
    columns. It is added after the law's own saturation logic, before the guard's.
    """
    code = guard(st, g, d, x, p1, p2, xr, vr)
    if code != FAULT_NONE:
        return _fault(st, code)
    damping = 0.0
    if g[G_DAMP_GAIN] != 0.0:            # before the law, which marks itself started
        filter_load_pressure(st, d, p1, p2, g[G_DAMP_FILTER], dt)
        damping = g[G_DAMP_GAIN] * (p1 - d[DM_N] * p2 - st[S_PL_LOW])
    if kind == PID:
        u = pid_update(st, g, d, x, xr, vr, dt)
    elif kind == SMC:
        u = smc_update(st, g, d, x, p1, p2, xr, vr, dt)
    elif kind == ASMC:
        u = asmc_update(st, g, d, x, p1, p2, xr, vr, dt)
    elif kind == ADRC:
        u = adrc_update(st, g, d, x, p1, p2, xr, vr, dt)
    elif kind == ARC:
        u = arc_update(st, g, d, x, p1, p2, xr, vr, dt)
    else:
        u = math.nan
    return accept(st, d, u - damping)


@njit(cache=True, error_model="numpy")
def plugin_step(law, st: np.ndarray, law_state: np.ndarray, g: np.ndarray, law_gains: np.ndarray,
                d: np.ndarray, x: float, p1: float, p2: float, xr: float, vr: float,
                dt: float) -> float:
    """:func:`controller_step` of a compiled plugin: the same guard around
    ``law(law_state, law_gains, d, x, p1, p2, xr, vr, dt)`` (``dtaas.control.plugins``);
    ``st`` and ``g`` hold only the guard's entries (safety block). A fault zeroes
    ``law_state[0]``, the law's *started* flag by convention, as it restarts the built-in
    laws' filters on the next good sample."""
    code = guard(st, g, d, x, p1, p2, xr, vr)
    if code != FAULT_NONE:
        u = _fault(st, code)
    else:
        u = accept(st, d, law(law_state, law_gains, d, x, p1, p2, xr, vr, dt))
    if st[S_FAULT] != 0.0 and law_state.shape[0] > 0:
        law_state[0] = 0.0
    return u
