"""Sustained limit cycles: a rod that keeps oscillating while its reference holds still.

A loop that has lost its damping can settle into a bang-bang oscillation near the hydraulic
natural frequency (10-25 Hz here) whose position amplitude is only a few millimetres, so the
tracking metrics report it as an ordinary error of a few mm. :func:`limit_cycle` finds it
from the run's arrays by the rod speed, which such an oscillation makes large.

Per cylinder, a sample is *judged* when the reference has held still (``|v_ref| <=``
:data:`HOLD_SPEED` and ``x_ref`` not moving faster than that) for at least
:data:`SETTLE_TIME`, and the rod has come within :data:`ARRIVAL_BAND` of the reference since
the reference stopped (so a slow plant still on its way is not judged, while an oscillation
that later leaves the band is). The samples are cut into blocks of :data:`BLOCK_TIME`; the
standard deviation of the rod speed within a block removes any steady drift. The
*oscillation speed* is the largest value that the block deviation exceeds over
:data:`SUSTAIN_TIME` of consecutive judged blocks, and a cylinder is in a limit cycle when it
is above :data:`LIMIT_SPEED`.

Why these values (speeds in mm/s, per cylinder run; 1 kHz, sensor noise on). Healthy holds
on the nominal plant, every built-in and fault scenario, all controllers, paper and tuned
gains, 3 noise seeds (468 judged runs): median 0.02, p99 4.4, max 4.9 (the 20 mm sensor
spikes of ``fault-sensor-spikes``; 1.1 without a fault). On the 100 plants of the
``step-disturbance`` and ``target`` studies, both gain sets (2400 runs), with the SMC/ASMC
laws of 2026-12 (pressure-filtered design gain): 2233 below 10, 12 at 10-20, 54 at 20-100
(44 of them the other rod of a plant whose first rod cycles, shaken through the platform;
10 an oscillation of the tuned PID or SMC through the valve null shift), 101 at 100-560 (a
bang-bang at 10-20 Hz, commands up to +/-10 V, pressures swinging from 0 to 15-22 MPa).
With the laws before that damping fix: 2077 below 10, 17 at 10-20, 84 at 20-100, 221 at
100-600. :data:`LIMIT_SPEED` (20 mm/s) is four times the worst healthy hold and a fifth of
the bang-bang runs; the few runs at 10-20 count as healthy. The 1 s allowance and the 1 s
duration keep the ringing after a load step (0.2 s at up to 240 mm/s) out; the block
deviation keeps a stuck valve's steady drift out. Cost: about 0.4 ms for a 25 s run (one
compiled pass), against 30 ms for the run itself.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

HOLD_SPEED = 1.0e-4      # m/s: a reference slower than this holds still
SETTLE_TIME = 1.0        # s: allowance after the reference stops before a sample is judged
ARRIVAL_BAND = 0.010     # m: the rod must have come this close to the reference
BLOCK_TIME = 0.25        # s: blocks over which the rod-speed deviation is taken
SUSTAIN_TIME = 1.0       # s: the deviation must last this long (consecutive blocks)
LIMIT_SPEED = 0.020      # m/s: sustained rod-speed deviation above this is a limit cycle
RULE = (f"limit cycle: a rod whose speed deviates by more than {LIMIT_SPEED * 1e3:g} mm/s RMS "
        f"for {SUSTAIN_TIME:g} s while its reference holds (dtaas.limit_cycle)")


class LimitCycle(NamedTuple):
    """Per cylinder [front, rear]: the sustained oscillation speed [m/s] (NaN: no judged hold
    of :data:`SUSTAIN_TIME`) and whether it is a limit cycle (above :data:`LIMIT_SPEED`)."""
    speed: np.ndarray
    cycling: np.ndarray


@njit(cache=True, error_model="numpy")
def _oscillation_speed(t, x, x_ref, v, v_ref, ts, per_block, need, out):
    """One pass per cylinder: ``out[i]`` = the largest rod-speed deviation [m/s] that lasts
    ``need`` consecutive judged blocks of ``per_block`` samples (NaN: none, or a NaN speed)."""
    n, cyls = v.shape
    blocks = n // per_block
    dev = np.empty(blocks)
    for i in range(cyls):
        stopped, near = 0, -1          # last sample the reference moved / the rod was near it
        for b in range(blocks):
            lo = b * per_block
            judged = True
            total = 0.0
            for k in range(lo, lo + per_block):
                if k == 0 or abs(v_ref[k, i]) > HOLD_SPEED \
                        or abs(x_ref[k, i] - x_ref[k - 1, i]) > HOLD_SPEED * ts:
                    stopped = k
                if abs(x[k, i] - x_ref[k, i]) <= ARRIVAL_BAND:
                    near = k
                judged &= t[k] - t[stopped] >= SETTLE_TIME - 1e-9 and near > stopped
                total += v[k, i]
            mean = total / per_block
            square = 0.0
            for k in range(lo, lo + per_block):
                square += (v[k, i] - mean) ** 2
            dev[b] = math.sqrt(square / per_block) if judged else -math.inf
        best = -math.inf
        for b in range(blocks - need + 1):
            lasting = math.inf
            for j in range(b, b + need):
                lasting = min(lasting, dev[j])
            best = max(best, lasting)
        out[i] = best if math.isfinite(best) and not np.isnan(dev).any() else math.nan


def limit_cycle(t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, v: np.ndarray,
                v_ref: np.ndarray) -> LimitCycle:
    """Judge a run from its sample times ``t`` (N,) [s], rod positions ``x`` and references
    ``x_ref`` (N, 2) [m], rod speeds ``v`` and reference speeds ``v_ref`` (N, 2) [m/s]."""
    t = np.ascontiguousarray(t, dtype=float)
    x, x_ref, v, v_ref = (np.ascontiguousarray(a, dtype=float).reshape(len(t), -1)
                          for a in (x, x_ref, v, v_ref))
    speed = np.full(v.shape[1], np.nan)
    if len(t) >= 2:
        ts = float(t[1] - t[0])
        _oscillation_speed(t, x, x_ref, v, v_ref, ts, max(int(round(BLOCK_TIME / ts)), 2),
                           max(int(round(SUSTAIN_TIME / BLOCK_TIME)), 1), speed)
    with np.errstate(invalid="ignore"):
        return LimitCycle(speed, speed > LIMIT_SPEED)


def result_limit_cycle(result) -> LimitCycle:
    """:func:`limit_cycle` of a :class:`dtaas.simulate.Result`."""
    return limit_cycle(result.t, result.x, result.x_ref, result.v, result.v_ref)
