"""Multiple shooting of the truth model on a log's commands (docs/identification.md sec. 2).

The log is cut into windows; each window starts from the state measured at its first sample
(position and velocity from a straight-line fit of the measured positions over the samples up
to it, pressures from their mean there, the spool at rest at the reference of the command
just before; windows start where the commands were steady, if they can, so that these
samples describe a steady state) and is
integrated open loop with the logged commands, held over each sample (zero-order hold), by
the plant's own derivative and integrator (:func:`dtaas.plant.integrate.advance`). The
simulated rod positions and chamber pressures are returned at the log's samples.

The fit integrates with fixed RK4 steps (:data:`SUBSTEPS` per sample): unlike an adaptive
step, the simulated signals are then smooth functions of the parameters, which the
finite-difference Jacobian of the fit needs.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..errors import SimulationError
from ..params import Params
from ..plant.integrate import N_STATS, N_WORK, RK4, advance
from ..plant.layout import N_CYL_STATE, N_DIST, N_STATE, P1, P2, V, X, XV, XVD, pack
from ..plant.model import spool_reference

SUBSTEPS = 4                 # RK4 steps per sample (0.25 ms at 1 kHz)
LOCAL_SAMPLES = 31           # samples up to a window's start (after it at the log's start)
                             # that its initial state is fitted to
STEADY_SAMPLES = 80          # a window starts where both commands were steady this long ...
STEADY_COMMAND = 0.02        # V ... within this (the spool then is at rest at its reference)
QUIET_SPREAD = 1.5           # noise levels: spread of the signals in a steady state
CHANNELS = ("x", "p1", "p2")  # per cylinder, in this order in the (N, 2, 3) outputs


class Windows(NamedTuple):
    """Shooting windows ``[start, stop)`` (sample indices) and their initial states (W, 12)
    without the spool entries, which depend on the parameters (set in :func:`shoot`)."""
    start: np.ndarray
    stop: np.ndarray
    y0: np.ndarray


@njit(cache=True, nogil=True, error_model="numpy")
def shoot(k, u, starts, stops, y0, ts, substeps, out):
    """Integrate every window from its initial state with the held commands ``u`` (N, 2);
    fill ``out`` (N, 2, 3) with the simulated position [m] and pressures [Pa] at each sample
    of a window (other samples untouched). Returns False if a window could not be integrated.
    """
    dist = np.zeros((2, N_DIST))
    work = np.empty((N_WORK, N_STATE))
    stats = np.zeros(N_STATS, dtype=np.int64)
    step = np.array([ts])
    atol = np.ones(N_STATE)
    y = np.empty(N_STATE)
    for w in range(starts.shape[0]):
        a = starts[w]
        y[:] = y0[w]
        prev = a - 1 if a > 0 else a
        for i in range(2):
            y[i * N_CYL_STATE + XV] = spool_reference(u[prev, i], dist, i, k)
            y[i * N_CYL_STATE + XVD] = 0.0
        for kk in range(a, stops[w]):
            for i in range(2):
                o = i * N_CYL_STATE
                out[kk, i, 0], out[kk, i, 1], out[kk, i, 2] = y[o + X], y[o + P1], y[o + P2]
            if not advance(RK4, y, u[kk], dist, k, ts, substeps, 1e-7, atol, step, work,
                           stats, False):
                return False
    return True


def quiet_samples(log, sigma_x: float, sigma_p: float) -> np.ndarray:
    """(N,) bool: the sample ends :data:`LOCAL_SAMPLES` of steady state on both cylinders:
    commands within :data:`STEADY_COMMAND` over the last :data:`STEADY_SAMPLES`, positions
    on a straight line and pressures constant within :data:`QUIET_SPREAD` times the noise
    levels ``sigma_x`` [m], ``sigma_p`` [Pa] (no hydraulic ringing a mean would miss)."""
    from numpy.lib.stride_tricks import sliding_window_view as slide
    n, m = len(log.t), LOCAL_SAMPLES
    quiet = np.zeros(n, dtype=bool)
    if n < max(m, STEADY_SAMPLES) + 1:
        return quiet
    u = slide(log.u, STEADY_SAMPLES, axis=0)                  # (N-S+1, 2, S)
    steady = np.all(u.max(axis=2) - u.min(axis=2) <= STEADY_COMMAND, axis=1)
    tau = np.arange(m) - (m - 1) / 2.0
    x = slide(log.x, m, axis=0)                               # (N-m+1, 2, m)
    slope = (x * tau).sum(axis=2, keepdims=True) / (tau @ tau)
    line = x - x.mean(axis=2, keepdims=True) - slope * tau
    ok = np.all(line.std(axis=2) <= QUIET_SPREAD * sigma_x, axis=1)
    for p in (log.p1, log.p2):
        ok &= np.all(slide(p, m, axis=0).std(axis=2) <= QUIET_SPREAD * sigma_p, axis=1)
    quiet[m - 1:] = ok
    quiet[STEADY_SAMPLES:] &= steady[:-1]
    quiet[:STEADY_SAMPLES] = False
    return quiet


def windows(log, length: float, longest: float, sigma_x: float, sigma_p: float) -> Windows:
    """Cut ``log`` into windows of at least ``length`` [s]: each ends at the first quiet
    sample (:func:`quiet_samples`) after that, or after ``longest`` [s] if none comes; its
    initial state is fitted to the measurements up to its first sample."""
    n = len(log.t)
    ts = log.sample_time
    per = max(int(round(length / ts)), LOCAL_SAMPLES)
    most = max(int(round(longest / ts)), per)
    quiet = np.flatnonzero(quiet_samples(log, sigma_x, sigma_p))
    starts = [0]
    while starts[-1] + per < n - LOCAL_SAMPLES:
        i = np.searchsorted(quiet, starts[-1] + per)
        nxt = quiet[i] if i < len(quiet) and quiet[i] <= starts[-1] + most else \
            starts[-1] + most
        if nxt >= n - LOCAL_SAMPLES:
            break
        starts.append(int(nxt))
    stops = starts[1:] + [n]
    y0 = np.zeros((len(starts), N_STATE))
    for w, a in enumerate(starts):
        lo, hi = (a - LOCAL_SAMPLES + 1, a + 1) if a >= LOCAL_SAMPLES else (a, a + LOCAL_SAMPLES)
        tau = log.t[lo:hi] - log.t[a]
        for i in range(2):
            slope, value = np.polyfit(tau, log.x[lo:hi, i], 1)
            o = i * N_CYL_STATE
            y0[w, o + X], y0[w, o + V] = value, slope
            y0[w, o + P1] = log.p1[lo:hi, i].mean()
            y0[w, o + P2] = log.p2[lo:hi, i].mean()
    return Windows(np.array(starts, dtype=np.int64), np.array(stops, dtype=np.int64), y0)


def simulate_windows(log, params: Params, win: Windows) -> np.ndarray:
    """The simulated (N, 2, 3) position [m] and pressures [Pa] of ``log`` on the plant
    ``params``, each window from its measured initial state; SimulationError if the plant
    cannot be integrated."""
    out = np.full((len(log.t), 2, 3), np.nan)
    ok = shoot(pack(params), np.ascontiguousarray(log.u, dtype=np.float64), win.start, win.stop,
               win.y0, log.sample_time, SUBSTEPS, out)
    if not ok:
        raise SimulationError("the model could not be integrated on the log's commands "
                              "with these parameters (a non-finite state)")
    return out


def measured(log) -> np.ndarray:
    """The log's measured (N, 2, 3) position [m] and pressures [Pa], as :func:`shoot`'s."""
    return np.stack([log.x, log.p1, log.p2], axis=2)

