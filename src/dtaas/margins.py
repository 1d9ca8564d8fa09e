"""``dtaas margins``: each law's stability margins on the linearised truth model, per
operating point, as a table that explains its verdict, a JSON document and Bode and Nyquist
figures.

The loops and their margins are those the tuning constrains (:func:`dtaas.tuning.
design_margins`, :mod:`dtaas.linear`): per operating point the worst over the reaching
terms' slopes and the dead-zone composite's gains ``k`` (1, and the peak local gain of the
dead-zone inverse followed by the dead zone, for the laws that invert it). The figures draw,
per operating point and ``k``, the loop that decides the verdict there (:func:`drawn_loops`),
an unstable one included.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from typing import Any

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .experiment import text_table  # noqa: E402
from .linear import frequency_grid, loop_transfer  # noqa: E402
from .linear_law import is_numeric, numeric_loop_response  # noqa: E402
from .params import Params  # noqa: E402
from .tuning import GM_MIN_DB, PM_MIN_DEG, design_margins  # noqa: E402
from .tuning.objective import PointMargins  # noqa: E402

FIGURE_POINTS = 10000   # frequencies of the figures: the resonance loops drawn smooth
ON_CIRCLE = 1e-5        # open-loop poles this close to |z| = 1 (the integrators, numerically
                        # 1 +- 4e-7) lie on the Nyquist contour's indentation, not outside it
DB_SHOWN = (-60.0, 60.0)   # the Bode magnitude axis [dB]: the crossings, not the integrators
UNSTABLE_MARK = "(a)"
UNSTABLE_NOTE = ("(a) a closed-loop pole lies outside the unit circle at that k (the local gain "
                 "of the dead-zone inverse followed by the dead zone: 1 beyond the band, a peak "
                 "near its edges; docs/tuning.md sec. 2): unstable there, whatever PM and GM "
                 "the crossings give; nyquist-<controller>.png draws that loop")
CROSSINGS_NOTE = ("w_gc: the first gain crossover, where the PM is read (k = 1); w_pc: the phase "
                  "crossover where the GM is read (k: 'GM at k')")


def _k(gain: float) -> str:
    return f"{gain:.3g}"


def _short(what: str, value: float, limit: float, unit: str) -> str:
    """``what value < limit unit``, the value with a second decimal where one would show it
    equal to the limit."""
    text = f"{value:.1f}" if f"{value:.1f}" != f"{limit:.1f}" else f"{value:.2f}"
    return f"{what} {text} < {limit:g} {unit}"


def margin_rows(controller: str, values: dict[str, Any], plant: Params,
                design: Params | None = None) -> list[dict[str, Any]]:
    """One row per operating point: the worst phase margin [deg] (composite gain 1), gain
    margin [dB] and the composite gain where it is, first gain crossover [rad/s], phase
    crossover of the gain margin [rad/s], the composite gains judged and those at which a
    loop is unstable, the largest closed-loop pole radius, whether every loop there is
    stable, whether the point meets the tuning's constraints, and ``fails``: the constraints
    it misses, as the table words them."""
    _, each = design_margins(controller, values, plant, design)
    rows = []
    for op in dict.fromkeys(e.op for e in each):
        here = [e for e in each if e.op == op]
        pm = min((e.margins for e in here if e.composite_gain == 1.0),
                 key=lambda m: m.phase_margin_deg)
        gm = min(here, key=lambda e: e.margins.gain_margin_db)
        unstable = sorted({e.composite_gain for e in here if not e.margins.stable})
        fails = ([f"unstable at k = {', '.join(_k(k) for k in unstable)}"] if unstable else [])
        if not pm.phase_margin_deg >= PM_MIN_DEG:
            fails.append(_short("PM", pm.phase_margin_deg, PM_MIN_DEG, "deg"))
        if not gm.margins.gain_margin_db >= GM_MIN_DB:
            fails.append(_short("GM", gm.margins.gain_margin_db, GM_MIN_DB, "dB"))
        rows.append({"operating_point": op.name, "phase_margin_deg": pm.phase_margin_deg,
                     "gain_margin_db": gm.margins.gain_margin_db,
                     "crossover_rad_s": pm.crossover_rad_s,
                     "phase_crossover_rad_s": gm.margins.phase_crossover_rad_s,
                     "gain_margin_at_composite_gain": gm.composite_gain,
                     "composite_gains": sorted({e.composite_gain for e in here}),
                     "unstable_at_composite_gains": unstable,
                     "max_pole_radius": max(e.margins.max_pole_radius for e in here),
                     "stable": not unstable, "meets": not fails, "fails": fails})
    return rows


def margins_table(rows: list[dict[str, Any]]) -> str:
    """The console table of :func:`margin_rows`: a line saying at which composite gains the
    verdict is judged, a row per operating point whose "meets" cell names what fails, and
    the notes."""
    gains = rows[0]["composite_gains"]
    judged = (f"judged at composite gain k = 1 (PM, stability, GM) and k = {_k(gains[-1])}, the "
              f"dead-zone inverse's peak gain (stability, GM)" if len(gains) > 1 else
              "judged at composite gain k = 1 only (no dead-zone inverse whose peak gain is "
              "known)")
    fmt = lambda v: f"{v:.1f}"  # noqa: E731

    def meets(r):
        marked = [f"{f} {UNSTABLE_MARK}" if f.startswith("unstable") else f for f in r["fails"]]
        return "yes" if r["meets"] else "NO: " + "; ".join(marked)

    table = text_table(
        ["operating point", "PM [deg]", "w_gc [rad/s]", "GM [dB]", "GM at k", "w_pc [rad/s]",
         "stable", "meets"],
        [[r["operating_point"], fmt(r["phase_margin_deg"]), fmt(r["crossover_rad_s"]),
          fmt(r["gain_margin_db"]), _k(r["gain_margin_at_composite_gain"]),
          fmt(r["phase_crossover_rad_s"]),
          "yes" if r["stable"] else "NO at k = " + ", ".join(
              _k(k) for k in r["unstable_at_composite_gains"]), meets(r)] for r in rows])
    notes = [CROSSINGS_NOTE] + ([UNSTABLE_NOTE] if not all(r["stable"] for r in rows) else [])
    return "\n".join([textwrap.fill(judged, 100), "", table, ""]
                     + [textwrap.fill(n, 100, subsequent_indent="    ") for n in notes])


@dataclass(frozen=True)
class Loop:
    """A loop drawn: its margins entry, frequencies [rad/s] and response ``L`` there, and
    ``outside``: the open-loop poles outside the unit circle (None: not known, a numerically
    linearised law)."""
    entry: PointMargins
    omega: np.ndarray
    response: np.ndarray
    outside: int | None

    @property
    def label(self) -> str:
        """The operating point, with the ``|s|`` of a sliding law's loop."""
        e = self.entry
        return e.op.name + ("" if e.surface_mm is None else f", |s| = {e.surface_mm:.3g} mm")


def _deciding(entries: list[PointMargins]) -> PointMargins:
    """The loop that decides the verdict among ``entries`` (one point, one composite gain):
    the most unstable (largest closed-loop pole radius), else at gain 1 the one with the
    smallest PM if that misses its bound, else the one with the smallest GM."""
    unstable = [e for e in entries if not e.margins.stable]
    if unstable:
        return max(unstable, key=lambda e: e.margins.max_pole_radius)
    pm = min(entries, key=lambda e: e.margins.phase_margin_deg)
    if entries[0].composite_gain == 1.0 and not pm.margins.phase_margin_deg >= PM_MIN_DEG:
        return pm
    return min(entries, key=lambda e: e.margins.gain_margin_db)


def drawn_loops(controller: str, values: dict[str, Any], plant: Params,
                design: Params | None = None) -> list[Loop]:
    """Per operating point and composite gain, the loop that decides the verdict there
    (:func:`_deciding`) with its frequency response: python-control's of the state-space
    loop (:func:`dtaas.linear.loop_transfer`) on :data:`FIGURE_POINTS` frequencies, or a
    numerically linearised law's (a numeric law's, or the ASMC's with composite adaptation,
    whose entries have no slope; :mod:`dtaas.linear_law`)."""
    _, each = design_margins(controller, values, plant, design)
    omega = frequency_grid(plant.simulation.sample_time, FIGURE_POINTS)
    loops = []
    for op in dict.fromkeys(e.op for e in each):
        for k in sorted({e.composite_gain for e in each if e.op == op}):
            e = _deciding([x for x in each if x.op == op and x.composite_gain == k])
            if is_numeric(controller) or (controller == "asmc" and e.surface_slope is None):
                w, h = numeric_loop_response(controller, values, plant, e.op, k, design)
                loops.append(Loop(e, w, h, None))
                continue
            sys = loop_transfer(controller, values, plant, e.op, e.surface_slope, k, design)
            loops.append(Loop(e, omega, control.frd(sys, omega).complex.ravel(),
                              int(np.sum(np.abs(sys.poles()) > 1.0 + ON_CIRCLE))))
    return loops


def _low_phase(omega: np.ndarray, h: np.ndarray) -> float:
    """The phase [rad] of ``L`` at the grid's lowest frequency on the branch its integrators
    give: near ``-n pi / 2`` for ``|L|`` falling ``n`` decades per decade there."""
    k = int(np.searchsorted(omega, 10.0 * omega[0]))
    n = round(-math.log10(abs(h[k]) / abs(h[0])) / math.log10(omega[k] / omega[0]))
    a = float(np.angle(h[0]))
    return a + 2.0 * math.pi * round((-n * math.pi / 2.0 - a) / (2.0 * math.pi))


def contour(omega: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The image of the whole Nyquist contour of a discrete loop ``L(exp(j w Ts))`` given on
    ``0 < w <= pi/Ts``: the mirror image (``w`` from ``-pi/Ts``), the arc of the indentation
    around the poles at ``z = 1`` (at ``|L(w_min)|``, clockwise by ``n pi`` for ``n``
    integrators), then ``L``; and the arc alone."""
    theta = _low_phase(omega, h)
    arc = abs(h[0]) * np.exp(1j * np.linspace(-theta, theta, 400))
    return np.concatenate([np.conj(h[::-1]), arc, h]), arc


def encirclements(omega: np.ndarray, h: np.ndarray) -> int:
    """Clockwise encirclements ``N`` of -1 by the whole contour (:func:`contour`): the
    closed loop has ``Z = N + P`` poles outside the unit circle, ``P`` those of ``L``."""
    w = contour(omega, h)[0] + 1.0
    w = np.append(w, w[0])
    return -round(float(np.sum(np.angle(w[1:] / w[:-1]))) / (2.0 * math.pi))


def _gains(loops: list[Loop]) -> list[float]:
    return sorted({lp.entry.composite_gain for lp in loops})


def _gain_name(k: float) -> str:
    return "k = 1" if k == 1.0 else f"k = {_k(k)} (the dead-zone inverse's peak gain)"


def _verdict(controller: str, loops: list[Loop], title: str, width: int) -> str:
    """The figure title: the law, where its closed loop is unstable (or that it is stable at
    every point and composite gain judged), and ``title``, wrapped to ``width`` characters."""
    points = len({lp.entry.op for lp in loops})
    bad = [(k, sum(not lp.entry.margins.stable for lp in loops if lp.entry.composite_gain == k))
           for k in _gains(loops)]
    verdict = ("; ".join(f"NOT STABLE at {_gain_name(k)}, at {n} of {points} points (dashed)"
                         for k, n in bad if n) or
               "stable at every point and composite gain judged "
               f"(k = {', '.join(_k(k) for k in _gains(loops))})")
    return textwrap.fill(f"{controller.upper()} loop L at each operating point: {verdict}"
                         f"{title}", width)


def _look(loops: list[Loop], lp: Loop) -> dict:
    """An operating point's colour (the same in every panel), dashed if its loop is
    unstable."""
    ops = list(dict.fromkeys(x.entry.op for x in loops))
    return {"color": plt.get_cmap("tab10")(ops.index(lp.entry.op) % 10),
            "linestyle": "-" if lp.entry.margins.stable else "--"}


def _phase_deg(lp: Loop) -> np.ndarray:
    """The phase of ``L`` [deg], unwrapped from the branch of :func:`_low_phase`."""
    a = np.unwrap(np.angle(lp.response))
    return np.degrees(a + (_low_phase(lp.omega, lp.response) - a[0]))


def bode_figure(controller: str, loops: list[Loop], title: str = "") -> Figure:
    """Bode plot, magnitude in dB (the axis :data:`DB_SHOWN`), of the loops of
    :func:`drawn_loops`: one column per composite gain judged, 0 dB and the +-6 dB of the
    gain margin marked, and the phase's odd multiples of 180 deg; unstable loops dashed."""
    gains = _gains(loops)
    fig, axes = plt.subplots(2, len(gains), figsize=(6.5 * len(gains) + 1, 7.5), sharex=True,
                             sharey="row", squeeze=False, layout="constrained")
    for col, k in enumerate(gains):
        mag, ph = axes[0, col], axes[1, col]
        for lp in (x for x in loops if x.entry.composite_gain == k):
            look = _look(loops, lp)
            mag.semilogx(lp.omega, 20.0 * np.log10(np.abs(lp.response)), lw=1.0, **look,
                         label=lp.label + ("" if lp.entry.margins.stable else ": unstable"))
            ph.semilogx(lp.omega, _phase_deg(lp), lw=1.0, **look)
        mag.axhline(0.0, color="k", lw=0.6)
        for sign in (1, -1):
            mag.axhline(sign * GM_MIN_DB, color="0.4", lw=0.7, ls=":",
                        label=f"+-{GM_MIN_DB:g} dB (GM bound)" if sign > 0 else None)
        mag.set_title(f"({'ab'[col]}) {_gain_name(k)}", fontsize=10)
        mag.legend(loc="lower left", fontsize=7)
        ph.set_xlabel("frequency [rad/s]")
        for ax in (mag, ph):
            ax.grid(True, which="both", alpha=0.3)
    for ax in axes[1]:
        lo, hi = ax.get_ylim()
        for m in range(math.ceil((lo - 180.0) / 360.0), math.floor((hi - 180.0) / 360.0) + 1):
            ax.axhline(180.0 + 360.0 * m, color="0.4", lw=0.7, ls=":")
    axes[0, 0].set_ylim(*DB_SHOWN)
    axes[0, 0].set_ylabel(f"|L| [dB] (shown: {DB_SHOWN[0]:g} .. {DB_SHOWN[1]:g} dB)")
    axes[1, 0].set_ylabel("phase of L [deg] (dotted: odd multiples of 180)")
    fig.suptitle(_verdict(controller, loops, title, int(fig.get_figwidth() * 10)))
    return fig


def _compress(h: np.ndarray) -> np.ndarray:
    """``L`` as drawn on the whole contour: true inside ``|L| = 1``, beyond it the radius
    ``1 + 3 l / (1 + l)`` with ``l = log10 |L|``, so that every magnitude lies inside 4."""
    r = np.abs(h)
    lg = np.log10(np.maximum(r, 1.0))
    return np.where(r <= 1.0, r, 1.0 + 3.0 * lg / (1.0 + lg)) * np.exp(1j * np.angle(h))


def nyquist_figure(controller: str, loops: list[Loop], title: str = "") -> Figure:
    """Nyquist plots of the loops of :func:`drawn_loops`, one row per composite gain judged:
    near -1 (left: the unit circle, -1, and -1/2 and -2, the 6 dB either way), and the whole
    contour with its radius compressed beyond ``|L| = 1`` (right, :func:`_compress`: the
    mirror image and the indentation's arc too, so that the encirclements of -1 can be
    counted; the legend gives them, ``N``, and ``P``, the poles of ``L`` outside the unit
    circle). Unstable loops dashed; the title says where the closed loop is unstable."""
    gains = _gains(loops)
    fig = plt.figure(figsize=(15, 6 * len(gains) + 0.8), layout="constrained")
    t = np.linspace(0.0, 2.0 * math.pi, 241)
    for row, (k, sub) in enumerate(zip(gains, np.atleast_1d(fig.subfigures(len(gains), 1)))):
        near, whole = sub.subplots(1, 2)
        for lp in (x for x in loops if x.entry.composite_gain == k):
            look = _look(loops, lp)
            near.plot(lp.response.real, lp.response.imag, lw=1.0, **look)
            full, arc = (_compress(c) for c in contour(lp.omega, lp.response))
            n, count = len(lp.response), encirclements(lp.omega, lp.response)
            stable = lp.entry.margins.stable
            whole.plot(full[-n:].real, full[-n:].imag, lw=1.0, **look,
                       label=f"{lp.label}: N = {count}, " + (
                           f"Z {'= 0' if stable else '>= 1'} (P not known)"
                           if lp.outside is None else
                           f"P = {lp.outside}, Z = {count + lp.outside}")
                       + ("" if stable else ": unstable"))
            whole.plot(full[:n].real, full[:n].imag, lw=0.6, alpha=0.5, **look)
            whole.plot(arc.real, arc.imag, lw=0.6, color=look["color"], linestyle=":")
            i = int(np.argmax(np.abs(lp.response) < 3.0))
            whole.annotate("", xy=(full[-n + i + 1].real, full[-n + i + 1].imag),
                           xytext=(full[-n + i].real, full[-n + i].imag),
                           arrowprops={"arrowstyle": "->", "color": look["color"]})
        for m in (1, 2, 3):
            rho = abs(complex(_compress(np.array([10.0 ** m]))[0]))
            whole.plot(rho * np.cos(t), rho * np.sin(t), color="0.85", lw=0.6)
            whole.text(rho * 0.7071, rho * 0.7071, f"1e{m}", fontsize=7, color="0.45")
        for ax, labels in ((near, True), (whole, False)):
            ax.plot(np.cos(t), np.sin(t), "k:", lw=0.8, label="|L| = 1" if labels else None)
            ax.plot([-1.0], [0.0], "r+", ms=14, mew=2, label="-1" if labels else None)
            ax.plot(_compress(np.array([-0.5, -2.0])).real if ax is whole else [-0.5, -2.0],
                    [0.0, 0.0], "kx", ms=8,
                    label=f"-1/2 and -2 ({GM_MIN_DB:g} dB either way)" if labels else None)
            ax.set_aspect("equal")
            ax.grid(True, alpha=0.3)
        near.set_xlim(-3, 1.5)
        near.set_ylim(-2.25, 2.25)
        near.set_xlabel("Re L [-]")
        near.set_ylabel("Im L [-]")
        near.legend(loc="lower right", fontsize=7)
        near.set_title(f"({'ac'[row]}) {_gain_name(k)}: near -1", fontsize=10)
        whole.set_xlim(-4.2, 4.2)
        whole.set_ylim(-4.2, 4.2)
        whole.set_xlabel("Re L [-], radius compressed beyond |L| = 1 (grey rings: |L| = 10, "
                         "100, 1000)", fontsize=9)
        whole.set_ylabel("Im L [-], radius compressed", fontsize=9)
        sub.legend(*whole.get_legend_handles_labels(), loc="outside right center", fontsize=7,
                   title="N: clockwise encirclements of -1\nP: poles of L outside |z| = 1\n"
                         "Z = N + P: closed-loop poles outside (a numerically linearised\n"
                         "law: Z from its closed-loop poles)\nfaint: w < 0; dotted: around "
                         "z = 1", title_fontsize=7, alignment="left")
        whole.set_title(f"({'bd'[row]}) {_gain_name(k)}: whole contour", fontsize=10)
    fig.suptitle(_verdict(controller, loops, title, int(fig.get_figwidth() * 10)))
    return fig
