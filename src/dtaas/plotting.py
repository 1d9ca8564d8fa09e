"""Figures in the paper's layout (Figs. 5-7, 9, 10) and of the valve commands. A leaf: returns
figures, never shows."""

from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class Style:
    """How one controller is drawn: its line's colour and style, the hatch of its fault spans."""
    colour: str
    linestyle: str | tuple
    hatch: str

    @property
    def line(self) -> dict:
        """The keyword arguments of ``Axes.plot``."""
        return {"color": self.colour, "linestyle": self.linestyle}


# the built-in controllers always look the same; plugins take PLUGIN_STYLES in the order they
# come: ten looks in all (an eleventh controller repeats the first plugin's)
BUILTIN_STYLES = {"pid": Style("tab:blue", "-", "////"),
                  "smc": Style("tab:orange", "--", "\\\\\\\\"),
                  "asmc": Style("tab:green", "-", "||"),
                  "adrc": Style("tab:red", "-.", "--"),
                  "arc": Style("tab:purple", ":", "++")}
PLUGIN_STYLES = (Style("tab:brown", "-", "xx"), Style("tab:pink", "--", "oo"),
                 Style("tab:gray", "-.", ".."), Style("tab:olive", ":", "**"),
                 Style("tab:cyan", (0, (5, 1, 1, 1, 1, 1)), "OO"))
SCALE_RATIO = 10.0   # errors this many times apart in size go on separate axes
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


def styles(names) -> dict[str, Style]:
    """The look of each controller in ``names``: a built-in's own, a plugin's the next of
    :data:`PLUGIN_STYLES` in the order of ``names``."""
    plugins = [n for n in names if n not in BUILTIN_STYLES]
    return {n: BUILTIN_STYLES[n] if n in BUILTIN_STYLES
            else PLUGIN_STYLES[plugins.index(n) % len(PLUGIN_STYLES)] for n in names}


def label(name: str) -> str:
    """A controller's name in legends: a built-in's in capitals, a plugin's as given."""
    return name.upper() if name in BUILTIN_STYLES else name


def scale_groups(scales: dict[str, float]) -> list[list[str]]:
    """Controllers grouped by the size of their errors ``scales`` (> 0), largest first: a
    group holds those less than :data:`SCALE_RATIO` times smaller than its first."""
    groups: list[list[str]] = []
    for name in sorted(scales, key=scales.get, reverse=True):
        if groups and scales[groups[-1][0]] < SCALE_RATIO * scales[name]:
            groups[-1].append(name)
        else:
            groups.append([name])
    return groups


def disturbance_onsets(scenario, cylinders) -> list[float]:
    """Start times [s] of the scenario's disturbances on any of ``cylinders`` (a table: its
    first non-zero value), sorted, each once."""
    times = set()
    for d in scenario.disturbances:
        if d["cylinder"] in (*cylinders, "both"):
            times.add(d["start"] if "start" in d else
                      next((t for t, v in zip(d["times"], d["values"]) if v != 0), d["times"][0]))
    return sorted(times)


def ranked_spans(t, errors, x_ref, start: float, stop: float, band: float) -> list[slice]:
    """The samples of each error [m] that set an axis: inside the window [start, stop) [s];
    where the window holds a step (:func:`dtaas.metrics.holds_step`), from the controller's
    first sample inside the ``band`` [m] on, so the step's own transient is off the axis (all
    of the window if it never enters the band)."""
    m = window_slice(t, start, stop)
    ref = x_ref[m]
    step = holds_step(reference_before(t, x_ref, start, stop), float(ref[-1]),
                      float(ref.min()), float(ref.max()), band)
    out = []
    for e in errors:
        inside = np.flatnonzero(np.abs(e[m]) <= band) if step else []
        out.append(slice(m.start + int(inside[0]), m.stop) if len(inside) else m)
    return out


def _set_range(ax, everything, shown, unit: str, what: str, include=()) -> None:
    """Set the y-range to the ``shown`` arrays and the values ``include`` (all in the plotted
    ``unit``); say what of ``everything`` is off that range."""
    lo = min([float(np.nanmin(e)) for e in shown] + list(include))
    hi = max([float(np.nanmax(e)) for e in shown] + list(include))
    pad = 0.08 * (hi - lo) or 1e-9
    ax.set_ylim(lo - pad, hi + pad)
    low = min(float(np.nanmin(e)) for e in everything)
    high = max(float(np.nanmax(e)) for e in everything)
    if low < lo - pad or high > hi + pad:
        ax.text(0.01, 0.02, f"off the axis: {what} span {low:.3g} .. {high:.3g} {unit}",
                transform=ax.transAxes, fontsize=7, color="0.3",
                bbox={"facecolor": "white", "alpha": 0.8, "linewidth": 0})


def _mark_window(ax, start: float, stop: float, window: str, onsets: list[float]) -> None:
    """Shade the metric window [start, stop) [s] and mark the disturbance onsets [s]."""
    ax.axvspan(start, stop, color="0.9", zorder=0, label=f"metric window '{window}'")
    for j, t0 in enumerate(onsets):
        ax.axvline(t0, color="k", ls=":", lw=1.0, label="disturbance onset" if j == 0 else None)


@dataclass(frozen=True)
class _Row:
    """One row of a quantity-and-error figure, in plotted units: the reference and each
    controller's value, error and the part of it that sets the error axis
    (:func:`ranked_spans`), the settling band (None: none drawn), the arguments of
    :func:`_mark_window`, the cylinder columns whose faults are hatched, the axis labels
    (quantity, error) and titles."""
    reference: np.ndarray
    values: dict
    errors: dict
    ranked: dict
    unit: str
    band: float | None
    marks: tuple
    columns: list
    labels: tuple
    titles: tuple


def _size(errors) -> float:
    """The largest absolute error of an array (a floor of 1e-12 for an all-zero one)."""
    return max(float(np.nanmax(np.abs(errors))), 1e-12)


def _groups(ranked: dict) -> list[list[str]]:
    """:func:`scale_groups` of the controllers by their largest ``ranked`` error."""
    return scale_groups({c: _size(e) for c, e in ranked.items()})


def _error_panels(fig, cell, ax_t, results: dict, row: _Row, groups: list[list[str]]) -> list:
    """The errors of ``row`` in ``cell`` of the figure's grid: one axes per group of
    controllers (:func:`_groups`), stacked, sharing ``ax_t``'s time axis, each on the range
    of its ranked errors (with the settling band when the group's errors are within
    :data:`SCALE_RATIO` of it) and, when there are several, a legend naming its
    controllers. Returns the axes."""
    errors, ranked, unit, band = row.errors, row.ranked, row.unit, row.band
    grid = cell.subgridspec(len(groups), 1)
    look = styles(results)
    axes = []
    for g, names in enumerate(groups):
        ax = fig.add_subplot(grid[g], sharex=ax_t)
        for c in names:
            ax.plot(results[c].t, errors[c], lw=0.9, label=label(c) if len(groups) > 1 else None,
                    **look[c].line)
        ax.axhline(0.0, color="k", lw=0.5)
        shown = [ranked[c] for c in names]
        on = band is not None and band < SCALE_RATIO * max(_size(e) for e in shown)
        if on:
            for sign in (1, -1):
                ax.axhline(sign * band, color="0.45", lw=0.7, ls="--",
                           label="settling band" if sign > 0 else None)
        elif band is not None:
            ax.text(0.99, 0.02, f"settling band +-{band:.3g} {unit}: off the axis",
                    transform=ax.transAxes, ha="right", fontsize=7, color="0.3")
        _set_range(ax, [errors[c] for c in names], shown, unit, "errors",
                   (-band, band) if on else ())
        _mark_window(ax, *row.marks)
        axes.append(ax)
    return axes


def _shade_faults(ax, results: dict, columns) -> bool:
    """Hatch the samples in which a controller raised a fault on any of the cylinder
    ``columns``; returns whether any did."""
    raised = False
    look = styles(results)
    for name, r in results.items():
        codes = r.fault[:, columns]
        mask = np.any(codes != 0, axis=1)
        if mask.any():
            raised = True
            names = ", ".join(FAULT_NAMES[int(c)] for c in np.unique(codes[codes != 0]))
            ax.fill_between(r.t, 0, 1, where=mask, transform=ax.get_xaxis_transform(),
                            facecolor="none", edgecolor=look[name].colour,
                            hatch=look[name].hatch, lw=0.0,
                            label=f"FAULT {label(name)}: {names}")
    return raised


def _finish_row(ax_q, detail: list, results: dict, columns, labels: tuple[str, str],
                titles: tuple[str, str], legends: bool = True) -> bool:
    """Fault hatching, axis labels, titles (the detail's on its top axes), grid and (with
    ``legends``) a legend per axes of one row of a figure: a quantity on ``ax_q`` and its
    ``detail`` axes (its error, say); returns whether a controller raised a fault on
    ``columns``."""
    faults = _shade_faults(ax_q, results, columns)
    for ax in detail:
        _shade_faults(ax, results, columns)
    for ax, text, title in [(ax_q, labels[0], titles[0])] + [
            (ax, labels[1], titles[1] if ax is detail[0] else None) for ax in detail]:
        ax.set_ylabel(text, fontsize=10 if ax is ax_q or len(detail) == 1 else 8)
        if title:
            ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if legends:
            ax.legend(loc="best", fontsize=7, ncols=1 if ax is ax_q or len(detail) == 1 else 2)
    return faults


def _title(scenario, what: str, inputs: str, faults: bool = False) -> str:
    figure = f" ({scenario.paper_figure})" if scenario.paper_figure else ""
    return (f"{scenario.name}{figure}{what}, {inputs}"
            + ("\nFAULTS RAISED: hatched spans" if faults else ""))


def _two_rows(results: dict, rows: list[_Row], title) -> Figure:
    """Two rows (:class:`_Row`): the quantity against its reference (left) and its errors
    (right, :func:`_error_panels`); ``title(faults)`` gives the figure's title."""
    groups = [_groups(row.ranked) for row in rows]
    fig = plt.figure(figsize=(11, 7 + 1.2 * sum(len(g) - 1 for g in groups)),
                     layout="constrained")
    grid = fig.add_gridspec(2, 2)
    look = styles(results)
    first = next(iter(results.values()))
    faults, ax_t, bottom = False, None, []
    for i, (row, names) in enumerate(zip(rows, groups)):
        ax_q = fig.add_subplot(grid[i, 0], sharex=ax_t)
        ax_t = ax_t or ax_q
        ax_q.plot(first.t, row.reference, "k--", lw=1.2, label="reference")
        for name, r in results.items():
            ax_q.plot(r.t, row.values[name], lw=1.0, label=label(name), **look[name].line)
        ax_e = _error_panels(fig, grid[i, 1], ax_t, results, row, names)
        faults |= _finish_row(ax_q, ax_e, results, row.columns, row.labels, row.titles)
        bottom = [ax_q, ax_e[-1]]
    for ax in fig.axes:
        if ax in bottom:
            ax.set_xlabel("time [s]")
        else:
            ax.tick_params(labelbottom=False)
    fig.suptitle(title(faults))
    return fig


def tracking_figure(results: dict, inputs: str) -> Figure:
    """2 x 2: position and error of the front (a, b) and rear (c, d) cylinder, per controller.

    ``results`` maps controller name to :class:`~dtaas.simulate.Result` of one scenario;
    ``inputs`` (gain set, parameter file) ends the title. Each error axis spans the errors
    the table ranks (:func:`ranked_spans`: inside the paper's metric window, shaded, past
    the transient of a step the window starts with); errors :data:`SCALE_RATIO` times apart
    in size go on separate axes (:func:`scale_groups`); dotted lines mark disturbance
    onsets, hatched spans the samples in which a controller raised a fault.
    """
    first = next(iter(results.values()))
    window = first.scenario.paper_window()
    rows = []
    for i, cyl in enumerate(CYLINDERS):
        spans = ranked_spans(first.t, [r.error[:, i] for r in results.values()],
                             first.x_ref[:, i], window.start[i], window.stop, window.band[i])
        errors = {c: r.error[:, i] * 1e3 for c, r in results.items()}
        rows.append(_Row(first.x_ref[:, i] * 1e3, {c: r.x[:, i] * 1e3 for c, r in results.items()},
                         errors, {c: errors[c][s] for c, s in zip(errors, spans)}, "mm",
                         window.band[i] * 1e3,
                         (window.start[i], window.stop, window.name,
                          disturbance_onsets(first.scenario, (cyl,))), [i],
                         (f"{cyl} rod position [mm]", f"{cyl} tracking error [mm]"),
                         (f"({'ac'[i]}) {cyl} cylinder",
                          f"({'bd'[i]}) {cyl} cylinder error; y-axis: what the window ranks")))
    return _two_rows(results, rows, lambda faults: _title(first.scenario, "", inputs, faults))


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
    m = window_slice(first.t, min(window.start), window.stop)
    rows = []
    for i, (what, unit, of) in enumerate(quantities):
        values = {c: of(r.x) for c, r in results.items()}
        errors = {c: values[c] - of(r.x_ref) for c, r in results.items()}
        rows.append(_Row(of(first.x_ref), values, errors, {c: e[m] for c, e in errors.items()},
                         unit, None, (min(window.start), window.stop, window.name,
                                      disturbance_onsets(sc, CYLINDERS)), [0, 1],
                         (f"platform {what} [{unit}]", f"{what} error [{unit}]"),
                         (f"({'ac'[i]}) platform {what}",
                          f"({'bd'[i]}) {what} error; y-axis: the window")))
    return _two_rows(results, rows, lambda faults: _title(sc, ": platform", inputs, faults))


def command_figure(results: dict, inputs: str) -> Figure:
    """2 x 2: the valve command [V] of the front (a, b) and rear (c, d) cylinder, per
    controller: over the whole run with the amplifier's limits and the paper's metric window
    shaded (a, c), and inside that window (b, d) on the range of the commands that set the
    error axes of :func:`tracking_figure` (past a step's transient); the valve's dead-zone
    band shaded, disturbance onsets dotted, fault spans hatched; one legend under the
    figure."""
    first = next(iter(results.values()))
    window = first.scenario.paper_window()
    valve = first.params.valve
    look = styles(results)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), layout="constrained")
    axes[1, 0].sharex(axes[0, 0])
    faults, handles = False, {}
    for i, cyl in enumerate(CYLINDERS):
        ax_run, ax_win = axes[i]
        spans = ranked_spans(first.t, [r.error[:, i] for r in results.values()],
                             first.x_ref[:, i], window.start[i], window.stop, window.band[i])
        onsets = disturbance_onsets(first.scenario, (cyl,))
        for ax in (ax_run, ax_win):
            for name, r in results.items():
                ax.plot(r.t, r.u[:, i], lw=0.8, label=label(name), **look[name].line)
            ax.axhspan(valve.deadzone_lower, valve.deadzone_upper, color="tab:red", alpha=0.12,
                       lw=0, zorder=0.5, label=f"valve dead zone {valve.deadzone_lower:g} .. "
                                               f"{valve.deadzone_upper:g} V")
        _mark_window(ax_run, window.start[i], window.stop, window.name, onsets)
        for t0 in onsets:
            ax_win.axvline(t0, color="k", ls=":", lw=1.0)
        for sign in (1, -1):
            ax_run.axhline(sign * valve.command_limit, color="0.3", lw=0.7, ls="--",
                           label="amplifier limit" if sign > 0 else None)
        m = window_slice(first.t, window.start[i], window.stop)
        ax_win.set_xlim(first.t[m.start], first.t[m.stop - 1])
        _set_range(ax_win, [r.u[m, i] for r in results.values()],
                   [r.u[s, i] for r, s in zip(results.values(), spans)], "V", "commands",
                   (valve.deadzone_lower, valve.deadzone_upper))
        faults |= _finish_row(ax_run, [ax_win], results, [i],
                              (f"{cyl} valve command [V]", f"{cyl} valve command [V]"),
                              (f"({'ac'[i]}) {cyl} cylinder: valve command",
                               f"({'bd'[i]}) {cyl} cylinder inside window '{window.name}'"),
                              legends=False)
        shown, names = ax_run.get_legend_handles_labels()
        handles.update(zip(names, shown))          # each label once, the front's first
    for ax in axes.flat:
        ax.set_xlabel("time [s]")
    fig.legend(handles.values(), handles.keys(), loc="outside lower center", ncols=5,
               fontsize=8)
    fig.suptitle(_title(first.scenario, ": valve commands", inputs, faults))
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
        factor, axis = CHANNEL_AXES[channel]
        for i, cyl in enumerate(CYLINDERS):
            ax = axes[row, i]
            ax.plot(result.t, result.disturbance[:, i, DISTURBANCE_CHANNELS[channel][0]] * factor,
                    "k-", lw=1.1)
            ax.set_ylabel(axis, fontsize=8)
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
                ax.plot(result.t, result.disturbance_estimate[:, i] * 1e3,
                        color=BUILTIN_STYLES["asmc"].colour,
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
    fig.suptitle(_title(sc, f": injected disturbances, {label(result.controller)} run",
                        inputs))
    return fig


def robustness_figure(study: dict, base: str = "nominal") -> Figure:
    """Distribution of the paper metric over the drawn plants, per controller and rod: boxes
    over the healthy runs (no limit cycle on either rod), the runs in a limit cycle as red
    crosses beside them and counted under the controller's name; ``base`` names the plant
    drawn around (the ``--params`` file or "nominal")."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8), constrained_layout=True)
    names = list(study["values"])
    look = styles(names)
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
                      [f"{label(c)}\n({sum(cycling[c])} limit cycles)" for c in names])
        for patch, name in zip(box["boxes"], names):
            patch.set_facecolor(look[name].colour)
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
