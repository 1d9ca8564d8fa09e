"""Tracking metrics of docs/scenarios.md: pure functions over arrays, and a registry.

Errors ``e = x - x_ref`` are in m inside; :func:`window_metrics` reports mm, s, % and V, the
units of the paper's tables, under keys that name their unit. :func:`faults_raised` lists the
controller's fault codes of a run.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .control.design import full_opening_speed, pack_design
from .control.layout import FAULT_NAMES
from .plant.layout import CYLINDERS, D_LEAK, D_SPOOL_OFFSET
from .scenario import Window


def window_slice(t: np.ndarray, start: float, stop: float) -> slice:
    """The samples ``start <= t < stop`` of the sorted sample times (1e-12 s tolerance)."""
    m = slice(int(np.searchsorted(t, start - 1e-12, side="left")),
              int(np.searchsorted(t, stop - 1e-12, side="left")))
    if m.stop <= m.start:
        raise ValueError(f"the window {start:g} .. {stop:g} s holds no sample time")
    return m


@njit(cache=True, error_model="numpy")
def _cylinder_sums(t, x, x_ref, u, lo, hi, band, final, direction, lo_last):
    """One pass over the samples ``lo <= k < hi`` of ``e = x - x_ref``: sum |e|, max |e|,
    sum e^2, sum (t - t_lo) |e|, the last sample outside the band (-1: none), the largest
    ``direction (x - final)``, sum e from ``lo_last`` on, sum u^2, sum |u[k] - u[k-1]|, the
    lowest and highest reference."""
    sum_abs = max_abs = sum_sq = sum_tau_abs = sum_e_last = sum_u2 = sum_du = 0.0
    beyond = ref_hi = -math.inf
    ref_lo = math.inf
    last_out = -1
    for k in range(lo, hi):
        e = x[k] - x_ref[k]
        a = abs(e)
        sum_abs += a
        max_abs = max(max_abs, a)
        sum_sq += e * e
        sum_tau_abs += (t[k] - t[lo]) * a
        if a > band:
            last_out = k
        if k >= lo_last:
            sum_e_last += e
        beyond = max(beyond, direction * (x[k] - final))
        ref_lo = min(ref_lo, x_ref[k])
        ref_hi = max(ref_hi, x_ref[k])
        sum_u2 += u[k] * u[k]
        if k > lo:
            sum_du += abs(u[k] - u[k - 1])
    return (sum_abs, max_abs, sum_sq, sum_tau_abs, last_out, beyond, sum_e_last, sum_u2,
            sum_du, ref_lo, ref_hi)


def holds_step(before: float, final: float, ref_lo: float, ref_hi: float, band: float) -> bool:
    """A window holds a step: its reference [m] goes from ``before`` (the sample before the
    window) to ``final`` (its last) by more than the ``band``, its lowest and highest values
    ``ref_lo``, ``ref_hi`` staying within the band of the range between the two."""
    return (abs(final - before) > band and ref_lo >= min(before, final) - band
            and ref_hi <= max(before, final) + band)


def reference_before(t: np.ndarray, x_ref: np.ndarray, start: float, stop: float) -> float:
    """The reference [m] of the sample before the window's first (the first's at t = 0)."""
    return float(x_ref[max(window_slice(t, start, stop).start - 1, 0)])


def cylinder_metrics(t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, u: np.ndarray,
                     start: float, stop: float, band: float, x_ref_before: float) -> dict:
    """All metrics of one cylinder over ``start <= t < stop``; mm, s, %, V.

    Settling time [s]: from the window start until |e| enters the band [m] and stays (None if
    it is still outside at the window's last sample; 0 with ``settled_from_start`` if it
    never leaves the band). Overshoot [%]: the largest excursion beyond the final reference
    in % of the step ``final - x_ref_before`` [m], only where the window holds a step: larger
    than the band, with the reference inside the window staying within the band of the
    range from ``x_ref_before`` to the final value (else None). Steady-state error: the mean
    error over the window's last second; chattering: mean |u[k] - u[k-1]| per sample.
    """
    m = window_slice(t, start, stop)
    n = m.stop - m.start
    final = float(x_ref[m.stop - 1])
    step = final - x_ref_before
    lo_last = max(int(np.searchsorted(t, t[m.stop - 1] - 1.0 + 1e-12, side="left")), m.start)
    (sum_abs, max_abs, sum_sq, sum_tau_abs, last_out, beyond, sum_e_last, sum_u2,
     sum_du, ref_lo, ref_hi) = _cylinder_sums(t, x, x_ref, u, m.start, m.stop, band, final,
                                              1.0 if step >= 0.0 else -1.0, lo_last)
    has_step = holds_step(x_ref_before, final, ref_lo, ref_hi, band)
    dt = float(t[1] - t[0])
    if last_out < 0:
        settling = 0.0
    elif last_out == m.stop - 1:
        settling = None
    else:
        settling = float(t[last_out + 1] - t[m.start])
    return {
        "mean_abs_error_mm": sum_abs / n * 1e3,
        "max_abs_error_mm": max_abs * 1e3,
        "rms_error_mm": math.sqrt(sum_sq / n) * 1e3,
        "iae_mm_s": sum_abs * dt * 1e3,                   # integral of |e|
        "itae_mm_s2": sum_tau_abs * dt * 1e3,             # of (t - t_start) |e|
        "settling_time_s": settling,
        "settled": settling is not None,
        "settled_from_start": last_out < 0,
        "settling_band_mm": band * 1e3,
        "overshoot_percent": max(beyond, 0.0) / abs(step) * 100.0 if has_step else None,
        "steady_state_error_mm": sum_e_last / (m.stop - lo_last) * 1e3,
        "control_effort_v": math.sqrt(sum_u2 / n),
        "chattering_v": sum_du / (n - 1) if n > 1 else 0.0,
    }


@njit(cache=True, error_model="numpy")
def _pitch_error_extremes(x, x_ref, spacing, lo, hi):
    """Mean and max of |theta - theta_ref| [rad] (paper eq. 1) over ``lo <= k < hi``.

    ``arctan a - arctan b = arctan((a - b) / (1 + a b))`` for ``a b > -1``, that is whenever
    the two angles differ by less than 90 degrees: one ``atan`` per sample, and no
    cancellation when the two angles are close.
    """
    total = largest = 0.0
    for k in range(lo, hi):
        a = (x[k, 0] - x[k, 1]) / spacing
        b = (x_ref[k, 0] - x_ref[k, 1]) / spacing
        if a * b > -1.0:
            err = abs(math.atan((a - b) / (1.0 + a * b)))
        else:
            err = abs(math.atan(a) - math.atan(b))
        total += err
        largest = max(largest, err)
    return total / (hi - lo), largest


def platform_metrics(t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, spacing: float,
                     start: float, stop: float) -> dict:
    """Pitch-angle error ``theta - theta_ref`` (paper eq. 1) [deg] over the window."""
    m = window_slice(t, start, stop)
    mean, largest = _pitch_error_extremes(x, x_ref, spacing, m.start, m.stop)
    return {"mean_abs_pitch_error_deg": math.degrees(mean),
            "max_abs_pitch_error_deg": math.degrees(largest)}


def window_metrics(result, window: Window) -> dict:
    """Metrics of both cylinders and the platform over one window of a result."""
    out = {}
    t = result.t
    for i, cyl in enumerate(CYLINDERS):
        start = window.start[i]
        x_ref_before = reference_before(t, result.x_ref[:, i], start, window.stop)
        out[cyl] = cylinder_metrics(t, result.x[:, i], result.x_ref[:, i], result.u[:, i],
                                    start, window.stop, window.band[i], x_ref_before)
    out["platform"] = platform_metrics(t, result.x, result.x_ref, result.params.platform.spacing,
                                       min(window.start), window.stop)
    return out


def result_metrics(result) -> dict:
    """The paper's window at the top level; every other window under ``windows``."""
    paper = result.scenario.paper_window()
    out = window_metrics(result, paper)
    out["window"] = paper.name
    out["primary"] = paper.primary
    out["windows"] = {w.name: window_metrics(result, w) for w in result.scenario.windows
                      if not w.paper}
    return out


PRIMARY_KEYS: dict[str, str] = {
    "mean_abs_error": "mean_abs_error_mm", "max_abs_error": "max_abs_error_mm",
    "rms_error": "rms_error_mm", "iae": "iae_mm_s", "settling_time": "settling_time_s",
}


def disturbance_speed_equivalents(result) -> dict[str, np.ndarray]:
    """The injected channels that have a rod-speed equivalent [m/s] (N, 2), comparable with
    the ASMC's estimate of ``d`` in ``dx/dt = f + g u + d``; only channels the run injects.

    A spool null shift ``delta`` acts as ``delta * g(p1, p2)`` (full-opening speed at the
    run's pressures), a cap-side leak ``Q`` as ``-Q / A1``. Other channels (a force, a
    command offset, sensor faults) act through the pressures, the dead zone or the
    measurement, not as a speed, and have none.
    """
    out = {}
    shift = result.disturbance[:, :, D_SPOOL_OFFSET]
    if np.any(shift):
        d = pack_design(result.params)
        speed = np.zeros_like(result.x)
        for k, i in zip(*np.nonzero(shift)):
            speed[k, i] = shift[k, i] * full_opening_speed(result.p1[k, i], result.p2[k, i],
                                                           bool(shift[k, i] > 0.0), d)
        out["spool_offset"] = speed
    leak = result.disturbance[:, :, D_LEAK]
    if np.any(leak):
        out["leak"] = -leak / result.params.cylinder.area_cap
    return out


def faults_raised(result) -> dict[str, list[dict]]:
    """The fault codes the controller raised, per cylinder: ``code``, ``name``, the first and
    last sample with it ``first_s``, ``last_s`` [s] and its ``share`` of the run's samples
    [-], in code order; an empty list for a cylinder that raised none."""
    out = {}
    for i, cyl in enumerate(CYLINDERS):
        codes = result.fault[:, i]
        out[cyl] = []
        for code in np.unique(codes[codes != 0]):
            k = np.flatnonzero(codes == code)
            out[cyl].append({"code": int(code), "name": FAULT_NAMES[int(code)],
                             "first_s": float(result.t[k[0]]), "last_s": float(result.t[k[-1]]),
                             "share": k.size / codes.size})
    return out
