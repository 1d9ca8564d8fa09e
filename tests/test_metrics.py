"""The metric definitions of docs/scenarios.md on an error signal whose metrics are known."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from dtaas.metrics import cylinder_metrics, platform_metrics, window_slice

TS = 1.0e-3
T = np.arange(3000) * TS                       # 0 .. 2.999 s
STEP_AT, STEP = 1.0, 0.010                     # a 10 mm step of the reference at 1 s
X_REF = np.where(T >= STEP_AT, STEP, 0.0)
TAU = 0.1                                      # s: the error decays as 2 mm exp(-t/TAU)
ERROR = np.where(T >= STEP_AT, 0.002 * np.exp(-(T - STEP_AT) / TAU), 0.0)
U = np.where(np.arange(len(T)) % 2 == 0, 1.0, -1.0)   # +-1 V, alternating every sample


def _metrics(band: float = 0.0005) -> dict:
    return cylinder_metrics(T, X_REF + ERROR, X_REF, U, STEP_AT, 3.0, band, 0.0)


def test_window_is_start_inclusive_stop_exclusive():
    m = window_slice(T, 1.0, 2.5)
    assert (m.start, m.stop) == (1000, 2500)
    assert window_slice(T, 0.0, 99.0) == slice(0, 3000)


def test_error_integrals_and_extremes():
    """Over the 2 s window of the exponentially decaying 2 mm error: the maximum is its start,
    the mean, IAE and ITAE follow the geometric sums of the sampled exponential."""
    m = _metrics()
    q = math.exp(-TS / TAU)
    n = 2000
    geometric = (1 - q ** n) / (1 - q)                            # sum of q^k, k < n
    weighted = q * (1 - (n + 1) * q ** n + n * q ** (n + 1)) / (1 - q) ** 2   # sum k q^k
    assert m["max_abs_error_mm"] == pytest.approx(2.0, rel=1e-12)
    assert m["mean_abs_error_mm"] == pytest.approx(2.0 * geometric / n, rel=1e-9)
    assert m["iae_mm_s"] == pytest.approx(2.0 * geometric * TS, rel=1e-9)
    assert m["itae_mm_s2"] == pytest.approx(2.0 * weighted * TS * TS, rel=1e-9)
    sum_sq = (1 - q ** (2 * n)) / (1 - q * q)
    assert m["rms_error_mm"] == pytest.approx(2.0 * math.sqrt(sum_sq / n), rel=1e-9)


def test_settling_overshoot_and_steady_state():
    """The error leaves the 0.5 mm band for good after TAU ln 4 = 0.139 s; the rod is 2 mm
    beyond a 10 mm step (20 % overshoot); a 1e-12 m band is never reached in the window (the
    error ends at 2 mm exp(-19.99) = 4.2e-12 m)."""
    m = _metrics()
    assert m["settled"] and m["settling_time_s"] == pytest.approx(0.139, abs=1e-12)
    assert m["overshoot_percent"] == pytest.approx(20.0, rel=1e-12)
    assert m["steady_state_error_mm"] == pytest.approx(
        float(np.mean(ERROR[2000:])) * 1e3, rel=1e-12)
    assert m["steady_state_error_mm"] < 1e-4
    unsettled = _metrics(band=1e-12)
    assert not unsettled["settled"] and unsettled["settling_time_s"] is None


def test_control_effort_and_chattering():
    m = _metrics()
    assert m["control_effort_v"] == pytest.approx(1.0, rel=1e-12)
    assert m["chattering_v"] == pytest.approx(2.0, rel=1e-12)


def _settling_metrics(error: np.ndarray) -> dict:
    t = np.arange(len(error)) * TS
    zero = np.zeros(len(error))
    return cylinder_metrics(t, error, zero, zero, 0.0, 1.0, 0.1, 0.0)


def test_settling_time_edge_cases():
    """Inside the band from the start: 0, flagged settled_from_start; outside at the last
    sample: never settled; else the time of the first sample of the final stay inside."""
    start = _settling_metrics(np.zeros(5))
    assert start["settling_time_s"] == 0.0 and start["settled"] and start["settled_from_start"]
    never = _settling_metrics(np.array([1.0, 0, 0, 0, 1.0]))
    assert never["settling_time_s"] is None and not never["settled"]
    assert not never["settled_from_start"]
    late = _settling_metrics(np.array([1.0, 1.0, 0, 0, 0]))
    assert late["settling_time_s"] == 2 * TS and not late["settled_from_start"]
    # leaving the band later and coming back is a settling time, not a start inside it
    back = _settling_metrics(np.array([0, 0, 1.0, 0, 0]))
    assert back["settling_time_s"] == 3 * TS and not back["settled_from_start"]


def _overshoot(x_ref: np.ndarray, before: float, band: float = 0.001) -> float | None:
    """Overshoot of a rod that runs 1 mm beyond the window's final reference."""
    t = np.arange(len(x_ref)) * TS
    x = x_ref.copy()
    x[len(x) // 2] = x_ref[-1] + 0.001 * np.sign(x_ref[-1] - before or 1.0)
    return cylinder_metrics(t, x, x_ref, np.zeros(len(t)), 0.0, 1.0, band,
                            before)["overshoot_percent"]


def test_overshoot_needs_a_step_larger_than_the_band():
    """A 10 mm step across the window: 1 mm beyond it is 10 %; a reference change across the
    window no larger than the band (a window inside a sine, a hold) has no overshoot, nor one
    whose reference goes beyond its final value (several moves)."""
    assert _overshoot(np.full(100, 0.010), 0.0) == pytest.approx(10.0, rel=1e-12)
    assert _overshoot(np.full(100, -0.010), 0.0) == pytest.approx(10.0, rel=1e-12)
    assert _overshoot(np.full(100, 0.0009), 0.0) is None          # step within the band
    assert _overshoot(np.full(100, 0.4), 0.4) is None              # no step at all
    ramp = np.linspace(0.0, 0.010, 100)                            # a ramp to the final value
    assert _overshoot(ramp, 0.0) == pytest.approx(10.0, rel=1e-9)
    beyond = np.concatenate([np.full(50, 0.020), np.full(50, 0.010)])   # 0 -> 20 -> 10 mm
    assert _overshoot(beyond, 0.0) is None


def test_a_window_without_samples_is_an_error():
    with pytest.raises(ValueError, match="holds no sample time"):
        window_slice(T, 1.0001, 1.0005)


def test_pitch_error_of_a_rear_offset():
    """A 1.6 mm rear-rod error on a 1.6 m spacing pitches the platform by atan(1e-3)."""
    x_ref = np.full((len(T), 2), 0.4)
    x = x_ref.copy()
    x[:, 1] += 0.0016
    m = platform_metrics(T, x, x_ref, 1.6, 0.0, 3.0)
    assert m["max_abs_pitch_error_deg"] == pytest.approx(math.degrees(math.atan(1e-3)),
                                                         rel=1e-9)
    assert m["mean_abs_pitch_error_deg"] == pytest.approx(m["max_abs_pitch_error_deg"])


def _numpy_metrics(t, x, x_ref, u, start, stop, band, x_ref_before):
    """The metric definitions of docs/scenarios.md on numpy arrays, written plainly (masks)."""
    inside = (t >= start - 1e-12) & (t < stop - 1e-12)
    tw, e, uw = t[inside], (x - x_ref)[inside], u[inside]
    tau = tw - tw[0]
    outside = np.nonzero(np.abs(e) > band)[0]
    settling = (0.0 if outside.size == 0 else None if outside[-1] == len(e) - 1
                else tau[outside[-1] + 1])
    ref = x_ref[inside]
    final = ref[-1]
    step = final - x_ref_before
    holds_step = (abs(step) > band and ref.min() >= min(x_ref_before, final) - band
                  and ref.max() <= max(x_ref_before, final) + band)
    return {"mean_abs_error_mm": np.mean(np.abs(e)) * 1e3,
            "max_abs_error_mm": np.max(np.abs(e)) * 1e3,
            "rms_error_mm": np.sqrt(np.mean(e ** 2)) * 1e3,
            "iae_mm_s": np.sum(np.abs(e)) * TS * 1e3,
            "itae_mm_s2": np.sum(tau * np.abs(e)) * TS * 1e3,
            "settling_time_s": settling,
            "settled_from_start": outside.size == 0,
            "overshoot_percent": (max(np.max(np.sign(step) * (x[inside] - final)), 0.0)
                                  / abs(step) * 100 if holds_step else None),
            "steady_state_error_mm": np.mean(e[tw >= tw[-1] - 1.0 + 1e-12]) * 1e3,
            "control_effort_v": np.sqrt(np.mean(uw ** 2)),
            "chattering_v": np.mean(np.abs(np.diff(uw))) if len(uw) > 1 else 0.0}


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 3000), seed=st.integers(0, 2 ** 32 - 1),
       start=st.floats(0.0, 2.0), length=st.floats(0.001, 3.0),
       band=st.floats(1e-5, 5e-3), before=st.floats(-0.1, 0.1))
def test_one_pass_metrics_equal_the_plain_numpy_definitions(n, seed, start, length, band,
                                                            before):
    """On random signals and windows (1 sample to the whole signal) the compiled one-pass
    metrics agree with the definitions computed plainly with numpy."""
    t = np.arange(n) * TS
    stop = start + length
    if not np.any((t >= start - 1e-12) & (t < stop - 1e-12)):
        return                                        # no sample: refused (tested above)
    rng = np.random.default_rng(seed)
    x_ref = np.repeat(rng.uniform(0.0, 0.5, 1 + n // 500), 500)[:n]
    x = x_ref + rng.normal(0.0, 2e-3, n)
    u = rng.normal(0.0, 1.0, n)
    got = cylinder_metrics(t, x, x_ref, u, start, stop, band, before)
    want = _numpy_metrics(t, x, x_ref, u, start, stop, band, before)
    for key, value in want.items():
        if value is None:
            assert got[key] is None, key
        else:
            assert got[key] == pytest.approx(float(value), rel=1e-9, abs=1e-12), key
