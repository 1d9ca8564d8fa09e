"""The figures a control engineer reads: one look per controller, error axes that show every
controller, the valve commands, Bode in dB, Nyquist plots whose titles fit and that draw the
unstable loops, and tables that explain their verdict and fit a console."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest

from dtaas import Params, load_gains, load_scenario
from dtaas import linear as L
from dtaas.cli import main
from dtaas.experiment import comparison_table, run_controllers
from dtaas.margins import (UNSTABLE_NOTE, bode_figure, drawn_loops, encirclements, margin_rows,
                           margins_table, nyquist_figure)
from dtaas.plant.layout import CYLINDERS
from dtaas.plotting import (BUILTIN_STYLES, command_figure, label, scale_groups, styles,
                            tracking_figure)

PAPER = load_gains("paper")
FIVE = ("pid", "smc", "asmc", "adrc", "arc")


@pytest.fixture(scope="module")
def step_five():
    """The five built-in controllers on `step`, run by the library."""
    return run_controllers(load_scenario("step"), FIVE, params=Params(), gains=PAPER)


def test_ten_controllers_get_ten_distinct_looks():
    names = [*FIVE, "a.py:LAW", "b.py:LAW", "mod:other", "plugin4", "plugin5"]
    looks = styles(names)
    assert len({(s.colour, str(s.linestyle)) for s in looks.values()}) == 10
    assert len({s.colour for s in looks.values()}) == 10       # colour alone tells them apart
    assert len({s.hatch for s in looks.values()}) == 10


def test_the_builtins_always_look_the_same():
    """A built-in's look does not depend on what else runs or in which order; plugins take
    the next looks in the order given. PID and ADRC no longer share a blue."""
    alone = styles(FIVE)
    mixed = styles(["x.py:LAW", "arc", "adrc", "y.py:LAW", "asmc", "smc", "pid"])
    for name in FIVE:
        assert alone[name] == mixed[name] == BUILTIN_STYLES[name]
    assert (BUILTIN_STYLES["pid"].colour, BUILTIN_STYLES["pid"].linestyle) == ("tab:blue", "-")
    assert BUILTIN_STYLES["adrc"].colour != BUILTIN_STYLES["pid"].colour
    assert mixed["x.py:LAW"] != mixed["y.py:LAW"]
    assert not set(BUILTIN_STYLES.values()) & {mixed["x.py:LAW"], mixed["y.py:LAW"]}


def test_the_tracking_figure_draws_each_controller_in_its_own_look(step_five):
    fig = tracking_figure(step_five, "gains 'paper'")
    ax = fig.axes[0]
    for name, s in styles(step_five).items():
        (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label(name)]
        assert line.get_color() == s.colour and line.get_linestyle() == s.linestyle


def test_errors_ten_times_apart_get_their_own_axes():
    """On `sine` the PID's error (about 20 mm) is more than ten times the ASMC's (about
    1 mm): two error axes per cylinder, each spanning its own controller's ranked errors."""
    assert scale_groups({"pid": 20.0, "smc": 5.0, "asmc": 0.5, "adrc": 0.4}) == [
        ["pid", "smc"], ["asmc", "adrc"]]
    assert scale_groups({"pid": 9.9, "asmc": 1.0}) == [["pid", "asmc"]]
    sc = load_scenario("sine")
    results = run_controllers(sc, ("pid", "asmc"), params=Params(), gains=PAPER)
    fig = tracking_figure(results, "gains 'paper'")
    window = sc.paper_window()
    t = results["pid"].t
    for i, cyl in enumerate(CYLINDERS):
        axes = [a for a in fig.axes if a.get_ylabel() == f"{cyl} tracking error [mm]"]
        assert len(axes) == 2
        inside = (t >= window.start[i]) & (t < window.stop)
        for ax, name in zip(axes, ("pid", "asmc")):
            assert [ln.get_label() for ln in ax.get_lines() if ln.get_label() in
                    ("PID", "ASMC")] == [label(name)]
            e = results[name].error[inside, i] * 1e3
            lo, hi = ax.get_ylim()
            assert lo <= e.min() and e.max() <= hi
        span = [np.diff(ax.get_ylim())[0] for ax in axes]
        assert span[1] < span[0] / 5


def test_compare_writes_the_valve_command_figure_and_a_table_that_fits(tmp_path, capsys,
                                                                       step_five):
    """Five controllers: command.png is written, the table fits in 120 columns; the figure
    holds each controller's command [V] per cylinder, over the run and in the window, with
    the dead-zone band shaded and the amplifier's limits."""
    out = tmp_path / "five"
    assert main(["compare", "step", "--controllers", ",".join(FIVE), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert (out / "command.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = comparison_table(json.loads((out / "metrics.json").read_text()))
    assert table in printed
    assert max(len(line) for line in table.splitlines()) <= 120
    assert "vs ADRC [%]" in table and "vs ARC [%]" in table

    fig = command_figure(step_five, "gains 'paper'")
    valve = Params().valve
    window = load_scenario("step").paper_window()
    assert len(fig.axes) == 4
    for i, cyl in enumerate(CYLINDERS):
        run, win = fig.axes[2 * i], fig.axes[2 * i + 1]
        for ax in (run, win):
            assert ax.get_ylabel() == f"{cyl} valve command [V]"
            assert ax.get_xlabel() == "time [s]"
            for name, r in step_five.items():
                (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label(name)]
                np.testing.assert_array_equal(line.get_ydata(), r.u[:, i])
                assert line.get_color() == styles(step_five)[name].colour
            (band,) = [p for p in ax.patches if p.get_label().startswith("valve dead zone")]
            y = band.get_path().transformed(band.get_patch_transform()).vertices[:, 1]
            assert (y.min(), y.max()) == pytest.approx((valve.deadzone_lower,
                                                        valve.deadzone_upper))
        levels = {ln.get_ydata()[0] for ln in run.get_lines() if len(ln.get_ydata()) == 2}
        assert {valve.command_limit, -valve.command_limit} <= levels     # the amplifier's
        assert win.get_xlim() == pytest.approx((window.start[i], window.stop), abs=2e-3)
    assert [t.get_text() for t in fig.legends[0].get_texts()][:5] == [label(c) for c in FIVE]


@pytest.fixture(scope="module")
def asmc_paper():
    """The paper ASMC's loops: unstable at the dead-zone inverse's peak gain everywhere."""
    return drawn_loops("asmc", PAPER.values["asmc"], Params())


def test_bode_magnitude_is_in_db(asmc_paper):
    fig = bode_figure("asmc", asmc_paper)
    magnitude = [ax for ax in fig.axes if ax.get_ylabel().startswith("|L| [dB]")]
    assert len(magnitude) == 1
    for lp in asmc_paper:
        col = 0 if lp.entry.composite_gain == 1.0 else 1
        (line,) = [ln for ln in fig.axes[col].get_lines()
                   if ln.get_label().startswith(lp.label)]
        np.testing.assert_allclose(line.get_ydata(), 20.0 * np.log10(np.abs(lp.response)))
    lp = asmc_paper[0]                                      # the response is the loop's own
    loop = L.loop_transfer("asmc", PAPER.values["asmc"], Params(), lp.entry.op,
                           lp.entry.surface_slope, lp.entry.composite_gain)
    z = np.exp(1j * lp.omega[::500] * Params().simulation.sample_time)
    np.testing.assert_allclose(lp.response[::500], np.array([loop(zz) for zz in z]).ravel(),
                               rtol=1e-9)


def test_nyquist_titles_fit_and_the_unstable_loops_are_drawn(asmc_paper):
    """Every title and legend lies inside the figure after drawing, with a long title; the
    loops at the peak gain, unstable at every point, are drawn dashed and the title says so."""
    title = (" (gains 'paper', plant /a/rather/long/path/to/the/rig/params-identified-2026.toml,"
             " design model /another/long/path/to/the/design-model.toml)")
    fig = nyquist_figure("asmc", asmc_paper, title)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    texts = [fig._suptitle] + [ax.title for ax in fig.axes]
    texts += [leg for sub in fig.subfigs for leg in sub.legends]
    for t in texts:
        ext = t.get_window_extent(renderer)
        assert box.x0 <= ext.x0 and ext.x1 <= box.x1 and box.y0 <= ext.y0 and ext.y1 <= box.y1
    suptitle = " ".join(fig._suptitle.get_text().split())
    assert "NOT STABLE at k = 2.72 (the dead-zone inverse's peak gain), at 8 of 8 points" in \
        suptitle and "design-model.toml" in suptitle
    peak = [lp for lp in asmc_paper if lp.entry.composite_gain > 1.0]
    assert len(peak) == 8 and not any(lp.entry.margins.stable for lp in peak)
    near = fig.axes[2]                                      # (c): the peak gain near -1
    dashed = [ln for ln in near.get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == 8


def test_the_encirclements_count_the_closed_loop_poles(asmc_paper):
    """Nyquist: Z = N + P, with Z and P counted from python-control's poles."""
    values = PAPER.values["asmc"]
    for lp in asmc_paper:
        loop = L.loop_transfer("asmc", values, Params(), lp.entry.op, lp.entry.surface_slope,
                               lp.entry.composite_gain)
        z = int(np.sum(np.abs(control.feedback(loop, 1).poles()) > 1.0 + 1e-6))
        assert encirclements(lp.omega, lp.response) + lp.outside == z, lp.label
        assert (z == 0) is lp.entry.margins.stable


def test_the_margins_table_explains_a_no():
    """The paper ARC at rear extend (moving): PM 84 deg and GM 13 dB, yet not stable, because
    the closed loop is unstable at the dead-zone inverse's peak gain; the table says so in
    the row and under it, and says at which gains the verdict is judged."""
    rows = margin_rows("arc", PAPER.values["arc"], Params())
    table = margins_table(rows)
    row = next(r for r in rows if r["operating_point"] == "rear extend (moving)")
    assert row["phase_margin_deg"] > 45 and row["gain_margin_db"] > 6 and not row["stable"]
    assert row["fails"] == ["unstable at k = 2.72"]
    line = next(ln for ln in table.splitlines() if ln.startswith("rear extend (moving)"))
    assert "NO at k = 2.72" in line
    assert line.rstrip().endswith("NO: unstable at k = 2.72 (a)")
    flat = " ".join(table.split())
    assert " ".join(UNSTABLE_NOTE.split()) in flat
    assert flat.startswith("judged at composite gain k = 1 (PM, stability, GM) and k = 2.72")
    ok = next(ln for ln in table.splitlines() if ln.startswith("front extend (moving)"))
    assert ok.rstrip().endswith("yes")
