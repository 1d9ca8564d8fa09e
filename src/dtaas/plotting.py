"""Figures in the paper's layout (Figs. 5-7, 9, 10). A leaf: returns figures, never shows."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .control.layout import FAULT_NAMES  # noqa: E402
from .kinematics import lift, pitch_angle  # noqa: E402
from .metrics import (disturbance_speed_equivalents, holds_step, reference_before,  # noqa: E402
                      window_slice)
from .plant.layout import CYLINDERS, DISTURBANCE_CHANNELS  # noqa: E402

COLOURS = {"pid": "tab:blue", "smc": "tab:orange", "asmc": "tab:green"}
LABELS = {"pid": "PID", "smc": "SMC", "asmc": "ASMC"}
HATCHES = {"pid": "////", "smc": "\\\\\\\\", "asmc": "||"}   # fault spans, distinct if overlapping
# each disturbance channel as plotted: factor from its SI unit, axis label with the unit shown
CHANNEL_AXES = {
    "force": (1e-3, "force on the rod [kN], + extends"),
    "command_offset": (1.0, "valve command offset [V]"),
    "spool_offset": (100.0, "spool null shift [% of full opening]"),
    "leak": (6e4, "cap-side leak to tank [L/min]"),
    "sensor_offset": (1e3, "position sensor offset [mm]"),
    "sensor_noise": (1.0, "extra sensor noise [x nominal]"),
    "sensor_dropout": (1.0, "position dropout [non-zero: on]"),
    "sensor_stuck": (1.0, "sensors stuck [non-zero: on]"),
    "supply_drop": (100.0, "supply pressure drop [% of nominal]"),
    "spool_stuck": (1.0, "spool stuck [non-zero: on]"),
    "leak_scale": (1.0, "extra cross-piston leakage [x nominal]"),
}
# how metrics.disturbance_speed_equivalents converts a channel to a rod speed, line colour
SPEED_CONVERSIONS = {"spool_offset": ("null shift x full-opening speed g(p1, p2)", "k"),
                     "leak": ("-leak / cap-side area A1", "tab:purple")}


def disturbance_onsets(scenario, cylinders) -> list[float]:
    """Start times [s] of the scenario's disturbances on any of ``cylinders`` (a table: its
    first non-zero value), sorted, each once."""
    times = set()
    for d in scenario.disturbances:
        if d["cylinder"] in (*cylinders, "both"):
            times.add(d["start"] if "start" in d else
                      next((t for t, v in zip(d["times"], d["values"]) if v != 0), d["times"][0]))
    return sorted(times)


def ranked_errors(t, errors, x_ref, start: float, stop: float, band: float) -> list:
    """The part of each error [m] that sets an error axis: inside the window [start, stop)
    [s]; where the window holds a step (:func:`dtaas.metrics.holds_step`), from the
    controller's first sample inside the ``band`` [m] on, so the step's own transient is off
    the axis (all of the window if it never enters the band)."""
    m = window_slice(t, start, stop)
    ref = x_ref[m]
    step = holds_step(reference_before(t, x_ref, start, stop), float(ref[-1]),
                      float(ref.min()), float(ref.max()), band)
    out = []
    for e in errors:
        inside = np.flatnonzero(np.abs(e[m]) <= band) if step else []
        out.append(e[m][inside[0]:] if len(inside) else e[m])
    return out


def _annotate(ax, errors, ranked, unit: str, start: float, stop: float, window: str,
              band: float | None, onsets: list[float]) -> None:
    """Shade the metric window [start, stop) [s], set the y-range to the ``ranked`` errors
    (and the settling ``band``, all in the plotted ``unit``), say what of the ``errors`` is off
    that range, and mark the disturbance onsets."""
    lo = min(float(e.min()) for e in ranked)
    hi = max(float(e.max()) for e in ranked)
    if band is not None:
        lo, hi = min(lo, -band), max(hi, band)
        for sign in (1, -1):
            ax.axhline(sign * band, color="0.45", lw=0.7, ls="--",
                       label="settling band" if sign > 0 else None)
    pad = 0.08 * (hi - lo) or 1e-9
    ax.set_ylim(lo - pad, hi + pad)
    low, high = min(float(e.min()) for e in errors), max(float(e.max()) for e in errors)
    if low < lo - pad or high > hi + pad:
        ax.text(0.01, 0.02, f"off the axis: errors span {low:.3g} .. {high:.3g} {unit}",
                transform=ax.transAxes, fontsize=7, color="0.3",
                bbox={"facecolor": "white", "alpha": 0.8, "linewidth": 0})
    ax.axvspan(start, stop, color="0.9", zorder=0, label=f"metric window '{window}'")
    for j, t0 in enumerate(onsets):
        ax.axvline(t0, color="k", ls=":", lw=1.0, label="disturbance onset" if j == 0 else None)


def _shade_faults(ax, results: dict, columns) -> bool:
    """Hatch the samples in which a controller raised a fault on any of the cylinder
    ``columns``; returns whether any did."""
    raised = False
    for name, r in results.items():
        codes = r.fault[:, columns]
        mask = np.any(codes != 0, axis=1)
        if mask.any():
            raised = True
            names = ", ".join(FAULT_NAMES[int(c)] for c in np.unique(codes[codes != 0]))
            ax.fill_between(r.t, 0, 1, where=mask, transform=ax.get_xaxis_transform(),
                            facecolor="none", edgecolor=COLOURS.get(name, "k"),
                            hatch=HATCHES.get(name, "xx"),
                            lw=0.0, label=f"FAULT {LABELS.get(name, name)}: {names}")
    return raised


def _finish_row(ax_q, ax_e, results: dict, columns, labels: tuple[str, str],
                titles: tuple[str, str]) -> bool:
    """Fault hatching, axis labels, titles, grid and legend of one row of a 2 x 2 figure (a
    quantity and its error); returns whether a controller raised a fault on ``columns``."""
    faults = _shade_faults(ax_q, results, columns)
    _shade_faults(ax_e, results, columns)
    for ax, label, title in zip((ax_q, ax_e), labels, titles):
        ax.set_ylabel(label)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    return faults


def _title(scenario, what: str, inputs: str, faults: bool = False) -> str:
    figure = f" ({scenario.paper_figure})" if scenario.paper_figure else ""
    return (f"{scenario.name}{figure}{what}, {inputs}"
            + ("\nFAULTS RAISED: hatched spans" if faults else ""))


def tracking_figure(results: dict, inputs: str) -> Figure:
    """2 x 2: position and error of the front (a, b) and rear (c, d) cylinder, per controller.

    ``results`` maps controller name to :class:`~dtaas.simulate.Result` of one scenario;
    ``inputs`` (gain set, parameter file) ends the title. Each error axis spans the errors
    the table ranks (:func:`ranked_errors`: inside the paper's metric window, shaded, past
    the transient of a step the window starts with); dotted lines mark disturbance onsets,
    hatched spans the samples in which a controller raised a fault.
    """
    first = next(iter(results.values()))
    window = first.scenario.paper_window()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True, constrained_layout=True)
    faults = False
    for i, cyl in enumerate(CYLINDERS):
        ax_x, ax_e = axes[i, 0], axes[i, 1]
        ax_x.plot(first.t, first.x_ref[:, i] * 1e3, "k--", lw=1.2, label="reference")
        for name, r in results.items():
            ax_x.plot(r.t, r.x[:, i] * 1e3, color=COLOURS.get(name), lw=1.0,
                      label=LABELS.get(name, name))
            ax_e.plot(r.t, r.error[:, i] * 1e3, color=COLOURS.get(name), lw=0.9)
        ax_e.axhline(0.0, color="k", lw=0.5)
        errors = [r.error[:, i] for r in results.values()]
        ranked = ranked_errors(first.t, errors, first.x_ref[:, i], window.start[i],
                               window.stop, window.band[i])
        _annotate(ax_e, [e * 1e3 for e in errors], [e * 1e3 for e in ranked], "mm",
                  window.start[i], window.stop, window.name, window.band[i] * 1e3,
                  disturbance_onsets(first.scenario, (cyl,)))
        faults |= _finish_row(ax_x, ax_e, results, [i],
                              (f"{cyl} rod position [mm]", f"{cyl} tracking error [mm]"),
                              (f"({'ac'[i]}) {cyl} cylinder",
                               f"({'bd'[i]}) {cyl} cylinder error; y-axis: what the window "
                               f"ranks"))
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(_title(first.scenario, "", inputs, faults))
    return fig


def platform_figure(results: dict, inputs: str) -> Figure:
    """2 x 2: platform lift z = (x1 + x2) / 2 [mm] and its error (a, b), pitch theta (paper
    eq. 1) [deg] and its error (c, d), per controller, annotated as :func:`tracking_figure`
    over the window's earliest start (as the pitch metrics)."""
    first = next(iter(results.values()))
    sc, spacing = first.scenario, first.params.platform.spacing
    window = sc.paper_window()
    quantities = (("lift z", "mm", lambda x: lift(x[:, 0], x[:, 1]) * 1e3),
                  ("pitch theta", "deg", lambda x: np.degrees(pitch_angle(x[:, 0], x[:, 1],
                                                                          spacing))))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True, constrained_layout=True)
    faults = False
    for i, (what, unit, of) in enumerate(quantities):
        ax_q, ax_e = axes[i, 0], axes[i, 1]
        ax_q.plot(first.t, of(first.x_ref), "k--", lw=1.2, label="reference")
        errors = []
        for name, r in results.items():
            ax_q.plot(r.t, of(r.x), color=COLOURS.get(name), lw=1.0, label=LABELS.get(name, name))
            errors.append(of(r.x) - of(r.x_ref))
            ax_e.plot(r.t, errors[-1], color=COLOURS.get(name), lw=0.9)
        ax_e.axhline(0.0, color="k", lw=0.5)
        m = window_slice(first.t, min(window.start), window.stop)
        _annotate(ax_e, errors, [e[m] for e in errors], unit, min(window.start), window.stop,
                  window.name, None, disturbance_onsets(sc, CYLINDERS))
        faults |= _finish_row(ax_q, ax_e, results, [0, 1],
                              (f"platform {what} [{unit}]", f"{what} error [{unit}]"),
                              (f"({'ac'[i]}) platform {what}",
                               f"({'bd'[i]}) {what} error; y-axis: the window"))
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(_title(sc, ": platform", inputs, faults))
    return fig


def disturbance_figure(result, inputs: str) -> Figure:
    """What one run injected and what the ASMC observed (paper Figs. 7b,d, 10b,d).

    One row per injected channel, each in its own unit (:data:`CHANNEL_AXES`), front and
    rear in the columns; then the rod-speed equivalents of the channels that have one
    (:data:`SPEED_CONVERSIONS`, at this run's pressures) beside the ASMC's estimate of ``d``
    in ``dx/dt = f + g u + d`` [mm/s], if the run is the ASMC's.
    """
    sc = result.scenario
    channels = [c for c in DISTURBANCE_CHANNELS if any(d["channel"] == c
                                                       for d in sc.disturbances)]
    speeds = disturbance_speed_equivalents(result)
    observed = result.controller == "asmc"
    rows = len(channels) + (bool(speeds) or observed)
    fig, axes = plt.subplots(rows, 2, figsize=(11, 1.2 + 2.4 * rows), sharex=True,
                             sharey="row", squeeze=False, constrained_layout=True)
    for row, channel in enumerate(channels):
        factor, label = CHANNEL_AXES[channel]
        for i, cyl in enumerate(CYLINDERS):
            ax = axes[row, i]
            ax.plot(result.t, result.disturbance[:, i, DISTURBANCE_CHANNELS[channel][0]] * factor,
                    "k-", lw=1.1)
            ax.set_ylabel(label, fontsize=8)
            ax.set_title(f"{cyl} cylinder: {channel} injected", fontsize=10)
    if rows > len(channels):
        without = [c for c in channels if c not in SPEED_CONVERSIONS]
        for i, cyl in enumerate(CYLINDERS):
            ax = axes[-1, i]
            for channel, speed in speeds.items():
                conversion, colour = SPEED_CONVERSIONS[channel]
                ax.plot(result.t, speed[:, i] * 1e3, "--", color=colour, lw=1.2,
                        label=f"injected {channel}: {conversion}")
            if observed:
                ax.plot(result.t, result.disturbance_estimate[:, i] * 1e3, color=COLOURS["asmc"],
                        lw=1.0, label="ASMC estimate of d")
            if without:
                ax.plot([], [], " ", label=f"{', '.join(without)}: no speed equivalent")
            ax.set_ylabel("rod-speed equivalent [mm/s]", fontsize=8)
            ax.set_title(f"{cyl} cylinder: as a rod speed", fontsize=10)
        fig.legend(*axes[-1, 0].get_legend_handles_labels(), loc="outside lower center",
                   ncols=3, fontsize=8)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(_title(sc, f": injected disturbances, {LABELS.get(result.controller)} run",
                        inputs))
    return fig


def robustness_figure(study: dict, base: str = "nominal") -> Figure:
    """Distribution of the paper metric over the drawn plants, per controller and rod: boxes
    over the healthy runs (no limit cycle on either rod), the runs in a limit cycle as red
    crosses beside them and counted under the controller's name; ``base`` names the plant
    drawn around (the ``--params`` file or "nominal")."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8), constrained_layout=True)
    names = list(study["values"])
    cycling = {c: [any(study["limit_cycles"][c][k][i] for k in CYLINDERS)
                   for i in range(study["runs"])] for c in names}
    for ax, cyl in zip(axes, CYLINDERS):
        data = [[v for v, bad in zip(study["values"][c][cyl], cycling[c])
                 if v is not None and not bad] for c in names]
        box = ax.boxplot(data, patch_artist=True)
        for j, c in enumerate(names, start=1):
            bad = [v for v, b in zip(study["values"][c][cyl], cycling[c]) if b and v is not None]
            ax.plot([j + 0.3] * len(bad), bad, "x", color="tab:red", ms=6,
                    label="run in a limit cycle" if bad and j == 1 else None)
        ax.set_xticks(range(1, len(names) + 1),
                      [f"{LABELS.get(c, c)}\n({sum(cycling[c])} limit cycles)" for c in names])
        for patch, name in zip(box["boxes"], names):
            patch.set_facecolor(COLOURS.get(name, "0.8"))
            patch.set_alpha(0.6)
        ax.set_yscale("log")
        ax.set_title(f"{cyl} cylinder")
        ax.set_ylabel(study["metric"])
        ax.grid(True, alpha=0.3, which="both")
        if any(any(v) for v in cycling.values()):
            ax.legend(loc="best", fontsize=7)
    fig.suptitle(f"{study['scenario']}: {study['runs']} plants drawn around {base} (seed "
                 f"{study['seed']}), gains: {study['gains']}; boxes: healthy runs")
    return fig


def save(fig: Figure, path) -> None:
    """Write a figure as PNG and release it."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
