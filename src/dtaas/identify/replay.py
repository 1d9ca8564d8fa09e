"""Replay: the model driven by a log's commands, against what was measured
(docs/identification.md sec. 4).

An open-loop hydraulic cylinder integrates its flow, so a free run of a whole log drifts by
any small error of flow or dead zone. The replay therefore re-initialises the model from the
measured state at the first steady state after every ``interval`` seconds (or after twice
that if none comes; :func:`dtaas.identify.shooting.windows`), and says so in its output.

NRMSE of a channel is ``RMSE(simulated - measured) / (max - min of the measured signal)``
over the log: the range, not the standard deviation, because a log is mostly holds with
short moves, whose standard deviation says more about the share of holds than about the
size of the signal.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..params import Params
from ..plant.layout import CYLINDERS
from .fit import noise_levels
from .shooting import CHANNELS, Windows, measured, simulate_windows, windows

REPLAY_INTERVAL = 2.0   # s between re-initialisations of the replay (at least)
CHANNEL_TEXT = {"x": ("position", 1e3, "mm"), "p1": ("cap-side pressure", 1e-6, "MPa"),
                "p2": ("rod-side pressure", 1e-6, "MPa")}


class Replay(NamedTuple):
    """Simulated and measured (N, 2, 3) signals, the windows and the NRMSE per
    ``{cylinder: {channel: value}}`` [-]."""
    simulated: np.ndarray
    measured: np.ndarray
    windows: Windows
    nrmse: dict[str, dict[str, float]]
    interval: float


def nrmse(simulated: np.ndarray, meas: np.ndarray) -> dict[str, dict[str, float]]:
    """NRMSE per cylinder and channel of (N, 2, 3) arrays (module docstring), over the
    samples where both are finite; NaN for a channel that does not vary."""
    out: dict[str, dict[str, float]] = {}
    for i, cyl in enumerate(CYLINDERS):
        out[cyl] = {}
        for c, ch in enumerate(CHANNELS):
            s, m = simulated[:, i, c], meas[:, i, c]
            ok = np.isfinite(s) & np.isfinite(m)
            span = float(np.ptp(m[ok])) if ok.any() else 0.0
            rmse = float(np.sqrt(np.mean((s[ok] - m[ok]) ** 2))) if ok.any() else np.nan
            out[cyl][ch] = rmse / span if span > 0 else float("nan")
    return out


def replay(log, params: Params, interval: float = REPLAY_INTERVAL) -> Replay:
    """Drive ``params`` with the commands of ``log`` (see the module docstring)."""
    win = windows(log, interval, 2.0 * interval, *noise_levels(params))
    sim = simulate_windows(log, params, win)
    meas = measured(log)
    return Replay(sim, meas, win, nrmse(sim, meas), interval)


def comparison_figure(t: np.ndarray, simulated: np.ndarray, meas: np.ndarray,
                      starts: np.ndarray, title: str):
    """Measured against simulated position and pressures of both cylinders, the model's
    re-initialisations marked (thin grey lines)."""
    from ..plotting import plt
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    for i, cyl in enumerate(CYLINDERS):
        for c, ch in enumerate(CHANNELS):
            what, scale, unit = CHANNEL_TEXT[ch]
            ax = axes[c, i]
            ax.plot(t, meas[:, i, c] * scale, color="0.55", lw=0.6, label="measured")
            ax.plot(t, simulated[:, i, c] * scale, color="tab:red", lw=0.8, label="model")
            for s in starts[1:]:
                ax.axvline(t[s], color="0.85", lw=0.5, zorder=0)
            ax.set_ylabel(f"{cyl} {what} [{unit}]")
            ax.grid(alpha=0.3)
        axes[-1, i].set_xlabel("t [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def nrmse_rows(values: dict[str, dict[str, float]]) -> list[list[str]]:
    """Table rows (cylinder, then the NRMSE of x, p1, p2 in %)."""
    return [[cyl] + [f"{100 * v[ch]:.2f} %" for ch in CHANNELS] for cyl, v in values.items()]
