"""Figures in the paper's layout (Figs. 5-7, 9, 10). A leaf: returns figures, never shows."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .metrics import matched_disturbance_speed  # noqa: E402
from .plant.layout import CYLINDERS  # noqa: E402

COLOURS = {"pid": "tab:blue", "smc": "tab:orange", "asmc": "tab:green"}
LABELS = {"pid": "PID", "smc": "SMC", "asmc": "ASMC"}


def tracking_figure(results: dict) -> Figure:
    """2 x 2: position and error of the front (a, b) and rear (c, d) cylinder, per controller.

    ``results`` maps controller name to :class:`~dtaas.simulate.Result` of one scenario.
    """
    first = next(iter(results.values()))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True, constrained_layout=True)
    for i, cyl in enumerate(CYLINDERS):
        ax_x, ax_e = axes[i, 0], axes[i, 1]
        ax_x.plot(first.t, first.x_ref[:, i] * 1e3, "k--", lw=1.2, label="reference")
        for name, r in results.items():
            ax_x.plot(r.t, r.x[:, i] * 1e3, color=COLOURS.get(name), lw=1.0,
                      label=LABELS.get(name, name))
            ax_e.plot(r.t, r.error[:, i] * 1e3, color=COLOURS.get(name), lw=0.9,
                      label=LABELS.get(name, name))
        ax_x.set_ylabel(f"{cyl} rod position [mm]")
        ax_e.set_ylabel(f"{cyl} tracking error [mm]")
        ax_e.axhline(0.0, color="k", lw=0.5)
        ax_x.set_title(f"({'ac'[i]}) {cyl} cylinder")
        ax_e.set_title(f"({'bd'[i]}) {cyl} cylinder error")
        for ax in (ax_x, ax_e):
            ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"{first.scenario.name} ({first.scenario.paper_figure}), "
                 f"gains: {first.gains}")
    return fig


def disturbance_figure(result) -> Figure:
    """The ASMC's observed disturbance against the injected one (paper Figs. 7b,d, 10b,d).

    Both as rod-speed equivalents [mm/s]: the observer estimates ``d`` in
    ``dx/dt = f + g u + d``; the injected spool offset or leak is converted with the design
    model at the measured pressures.
    """
    injected = matched_disturbance_speed(result)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    for i, (cyl, ax) in enumerate(zip(CYLINDERS, axes)):
        ax.plot(result.t, injected[:, i] * 1e3, "k--", lw=1.2, label="injected")
        ax.plot(result.t, result.disturbance_estimate[:, i] * 1e3, color=COLOURS["asmc"],
                lw=1.0, label="observed (ASMC)")
        ax.set_ylabel(f"{cyl} disturbance [mm/s]")
        ax.set_title(f"({'bd'[i]}) {cyl} cylinder")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{result.scenario.name}: observed disturbance")
    return fig


def robustness_figure(study: dict) -> Figure:
    """Distribution of the paper metric over the perturbed plants, per controller and rod."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5), constrained_layout=True)
    for ax, cyl in zip(axes, CYLINDERS):
        names = list(study["values"])
        data = [[v for v in study["values"][c][cyl] if v is not None] for c in names]
        box = ax.boxplot(data, patch_artist=True)
        ax.set_xticks(range(1, len(names) + 1), [LABELS.get(c, c) for c in names])
        for patch, name in zip(box["boxes"], names):
            patch.set_facecolor(COLOURS.get(name, "0.8"))
            patch.set_alpha(0.6)
        ax.set_yscale("log")
        ax.set_title(f"{cyl} cylinder")
        ax.set_ylabel(study["metric"])
        ax.grid(True, alpha=0.3, which="both")
    fig.suptitle(f"{study['scenario']}: {study['runs']} perturbed plants (seed {study['seed']}), "
                 f"gains: {study['gains']}")
    return fig


def save(fig: Figure, path) -> None:
    """Write a figure as PNG and release it."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
