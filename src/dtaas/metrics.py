"""Tracking metrics of scenarios.md: pure functions over arrays, and a registry.

Errors ``e = x - x_ref`` are in m inside; :func:`window_metrics` reports mm, s, % and V, the
units of the paper's tables, under keys that name their unit.
"""

from __future__ import annotations

import math
import numpy as np

from .control.design import full_opening_speed, pack_design
from .kinematics import pitch_angle
from .plant.layout import CYLINDERS, D_LEAK, D_SPOOL_OFFSET
from .scenario import Window


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e * e)))


def settling_time(e: np.ndarray, tau: np.ndarray, band: float) -> float:
    """Time from the window start until |e| enters the band and stays; inf if it never does."""
    outside = np.nonzero(np.abs(e) > band)[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == len(e) - 1:
        return math.inf
    return float(tau[last + 1])


def overshoot_percent(x: np.ndarray, x_final: float, step: float) -> float:
    """Largest excursion beyond the final reference, in % of the step size (0 if none)."""
    if step == 0.0:
        return math.nan
    beyond = np.max(np.sign(step) * (x - x_final))
    return float(max(beyond, 0.0) / abs(step) * 100.0)


def chattering(u: np.ndarray) -> float:
    """Mean |u[k] - u[k-1]| per sample [V]."""
    return float(np.mean(np.abs(np.diff(u)))) if len(u) > 1 else 0.0


def window_slice(t: np.ndarray, start: float, stop: float) -> slice:
    """The samples ``start <= t < stop`` of the sorted sample times (1e-12 s tolerance)."""
    return slice(int(np.searchsorted(t, start - 1e-12, side="left")),
                 int(np.searchsorted(t, stop - 1e-12, side="left")))


def cylinder_metrics(t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, u: np.ndarray,
                     start: float, stop: float, band: float, x_ref_before: float) -> dict:
    """All metrics of one cylinder over ``start <= t < stop``; mm, s, %, V."""
    m = window_slice(t, start, stop)
    tw, xw, uw = t[m], x[m], u[m]
    e = xw - x_ref[m]
    abs_e = np.abs(e)
    dt = float(t[1] - t[0])
    tau = tw - tw[0]
    last_second = tw >= tw[-1] - 1.0 + 1e-12
    final = float(x_ref[m][-1])
    step = final - x_ref_before
    ts = settling_time(e, tau, band)
    return {
        "mean_abs_error_mm": float(np.mean(abs_e)) * 1e3,
        "max_abs_error_mm": float(np.max(abs_e)) * 1e3,
        "rms_error_mm": rms(e) * 1e3,
        "iae_mm_s": float(np.sum(abs_e)) * dt * 1e3,            # integral of |e|
        "itae_mm_s2": float(np.sum(tau * abs_e)) * dt * 1e3,    # of (t - t_start) |e|
        "settling_time_s": None if math.isinf(ts) else ts,
        "settled": not math.isinf(ts),
        "settling_band_mm": band * 1e3,
        "overshoot_percent": (None if abs(step) < 1e-9
                              else overshoot_percent(xw, final, step)),
        "steady_state_error_mm": float(np.mean(e[last_second])) * 1e3,
        "control_effort_v": rms(uw),
        "chattering_v": chattering(uw),
    }


def platform_metrics(t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, spacing: float,
                     start: float, stop: float) -> dict:
    """Pitch-angle error ``theta - theta_ref`` (paper eq. 1) [deg] over the window."""
    m = window_slice(t, start, stop)
    err = np.degrees(pitch_angle(x[m, 0], x[m, 1], spacing)
                     - pitch_angle(x_ref[m, 0], x_ref[m, 1], spacing))
    abs_err = np.abs(err)
    return {"mean_abs_pitch_error_deg": float(np.mean(abs_err)),
            "max_abs_pitch_error_deg": float(np.max(abs_err))}


def window_metrics(result, window: Window) -> dict:
    """Metrics of both cylinders and the platform over one window of a result."""
    out = {}
    t = result.t
    for i, cyl in enumerate(CYLINDERS):
        start = window.start[i]
        before = np.nonzero(t < start - 1e-12)[0]
        x_ref_before = float(result.x_ref[before[-1], i] if before.size else result.x_ref[0, i])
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


def matched_disturbance_speed(result) -> np.ndarray:
    """Injected disturbance as a rod-speed equivalent [m/s] (N, 2), comparable with the ASMC's
    estimate of ``d`` in ``dx/dt = f + g u + d``.

    A spool null shift ``delta`` acts as ``delta * g(p1, p2)`` (full-opening speed at the
    actual pressures); a cap-side leak ``Q`` as ``-Q / A1``. Forces and command offsets act
    through the pressures and the dead zone, not as a speed, and count as zero here.
    """
    d = pack_design(result.params)
    out = np.zeros_like(result.x)
    for i in range(2):
        shift = result.disturbance[:, i, D_SPOOL_OFFSET]
        for k in np.nonzero(shift)[0]:
            out[k, i] = shift[k] * full_opening_speed(result.p1[k, i], result.p2[k, i],
                                                       bool(shift[k] > 0.0), d)
        out[:, i] -= result.disturbance[:, i, D_LEAK] / result.params.cylinder.area_cap
    return out
