"""``dtaas margins``: each law's stability margins on the linearised truth model, per
operating point, as a table, a JSON document and Bode and Nyquist figures.

The loops and their margins are those the tuning constrains (:func:`dtaas.tuning.
design_margins`, :mod:`dtaas.linear`): per operating point the worst over the reaching
terms' slopes and the dead-zone composite's gains. The figures show python-control's Bode and
Nyquist plots of the loop at each operating point, at composite gain 1 and the reaching
terms' slope at ``|s| = phi``.
"""

from __future__ import annotations

import math
from typing import Any

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .linear import frequency_grid, loop_transfer, operating_points  # noqa: E402
from .linear_law import is_numeric, numeric_loop_response  # noqa: E402
from .params import Params  # noqa: E402
from .tuning import GM_MIN_DB, PM_MIN_DEG, design_margins  # noqa: E402

FIGURE_POINTS = 10000   # frequencies of the figures: the resonance loops drawn smooth


def margin_rows(controller: str, values: dict[str, Any], plant: Params,
                design: Params | None = None) -> list[dict[str, Any]]:
    """One row per operating point: the worst phase margin [deg] (composite gain 1), gain
    margin [dB], first gain crossover [rad/s], phase crossover of the gain margin [rad/s],
    whether every loop there is stable, and whether the point meets the tuning's
    constraints."""
    _, each = design_margins(controller, values, plant, design)
    rows = []
    for op in dict.fromkeys(e.op for e in each):
        here = [e for e in each if e.op == op]
        at_one = [e.margins for e in here if e.composite_gain == 1.0]
        pm = min(at_one, key=lambda m: m.phase_margin_deg)
        gm = min(here, key=lambda e: e.margins.gain_margin_db)
        stable = all(e.margins.stable for e in here)
        rows.append({"operating_point": op.name, "phase_margin_deg": pm.phase_margin_deg,
                     "gain_margin_db": gm.margins.gain_margin_db,
                     "crossover_rad_s": pm.crossover_rad_s,
                     "phase_crossover_rad_s": gm.margins.phase_crossover_rad_s,
                     "gain_margin_at_composite_gain": gm.composite_gain,
                     "stable": stable,
                     "meets": stable and pm.phase_margin_deg >= PM_MIN_DEG
                     and gm.margins.gain_margin_db >= GM_MIN_DB})
    return rows


def _responses(controller: str, values: dict[str, Any], plant: Params,
               design: Params | None) -> list[tuple[str, control.FrequencyResponseData]]:
    omega = frequency_grid(plant.simulation.sample_time, FIGURE_POINTS)
    if is_numeric(controller):
        return [(op.name, control.frd(*reversed(numeric_loop_response(
            controller, values, plant, op, design=design))))
            for op in operating_points(plant)]
    return [(op.name, control.frd(loop_transfer(controller, values, plant, op, design=design),
                                  omega, name=op.name)) for op in operating_points(plant)]


def bode_figure(controller: str, values: dict[str, Any], plant: Params,
                design: Params | None = None, title: str = "") -> Figure:
    """python-control's Bode plot of the loop ``L`` at every operating point."""
    fig = plt.figure(figsize=(10, 7))
    responses = _responses(controller, values, plant, design)
    control.bode_plot([r for _, r in responses], label=[n for n, _ in responses],
                      title=f"{controller.upper()} loop at each operating point{title}")
    fig.axes[0].axhline(1.0, color="k", lw=0.5)
    return fig


def nyquist_figure(controller: str, values: dict[str, Any], plant: Params,
                   design: Params | None = None, title: str = "") -> Figure:
    """Nyquist plot of the loop at every operating point near the critical point -1, with
    the unit circle and the 6 dB gain-margin point -0.5."""
    fig, ax = plt.subplots(figsize=(7, 7), constrained_layout=True)
    for name, r in _responses(controller, values, plant, design):
        h = r.complex.ravel()
        ax.plot(h.real, h.imag, lw=1.0, label=name)
    t = [2 * math.pi * k / 200 for k in range(201)]
    ax.plot([math.cos(a) for a in t], [math.sin(a) for a in t], "k:", lw=0.8,
            label="|L| = 1")
    ax.plot([-1.0], [0.0], "r+", ms=14, mew=2, label="-1")
    ax.plot([-0.5], [0.0], "kx", ms=8, label=f"-1/2 ({GM_MIN_DB:g} dB)")
    ax.set_xlim(-3, 1.5)
    ax.set_ylim(-2.25, 2.25)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=7)
    ax.set_title(f"{controller.upper()} loop near -1, 0 to Nyquist{title}")
    return fig
