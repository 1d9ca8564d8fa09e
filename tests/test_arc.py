"""The ARC baseline (dtaas.control.arc) and the numerical linearisation of a law behind its
margins (dtaas.linear_law)."""

from __future__ import annotations

import numpy as np
import pytest

from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.control.design import force_rate_damping, force_rate_gain, pack_design
from dtaas.control.gains import load_gains
from dtaas.control.layout import S_INTEG
from dtaas.linear import fast_margins, operating_points
from dtaas.linear_law import law_jacobians, numeric_margins
from dtaas.params import Params
from dtaas.plant.equilibrium import equilibrium_state
from dtaas.plant.layout import N_STATE, P1, P2, V, X, XV, pack
from dtaas.plant.model import rhs, zero_disturbance
from dtaas.scenario import load_scenario
from dtaas.simulate import simulate


@pytest.mark.parametrize("opening, speed", [(0.3, 0.02), (-0.3, -0.02), (0.05, 0.0)])
def test_the_load_pressure_model_gives_the_truth_models_force_rate(opening, speed):
    """dF/dt = G xv - H v of the design model against the plant's chamber pressure rates,
    F = A1 p1 - A2 p2, on the nominal plant at mid stroke."""
    p = Params()
    y = equilibrium_state(p, 0.3, 0.3)
    y[XV], y[V] = opening, speed
    dydt = np.zeros(N_STATE)
    rhs(y, np.zeros(2), zero_disturbance(), pack(p), dydt)
    a1, a2 = p.cylinder.area_cap, p.cylinder.area_rod
    truth = a1 * dydt[P1] - a2 * dydt[P2]
    d = pack_design(p)
    model = (force_rate_gain(y[X], y[P1], y[P2], opening >= 0.0, d) * opening
             - force_rate_damping(y[X], d) * speed)
    assert model == pytest.approx(truth, rel=0.1)


def test_the_numerical_linearisation_gives_the_analytic_pid_margins():
    """The method behind the ARC's margins, on a law whose linear model dtaas.linear derives
    by hand: the same margins at every operating point, also with the kernel's active
    damping (its high-passed pressure path in dtaas.linear)."""
    p = Params()
    for gains, damping in (("paper", 0.0), ("tuned", 0.0), ("paper", 0.1), ("tuned", 0.3)):
        values = dict(load_gains(gains).values["pid"], damping_gain=damping)
        for op in operating_points(p):
            a, b = fast_margins("pid", values, p, op), numeric_margins("pid", values, p, op)
            assert b.phase_margin_deg == pytest.approx(a.phase_margin_deg, abs=0.01)
            assert b.gain_margin_db == pytest.approx(a.gain_margin_db, abs=0.01)
            assert b.max_pole_radius == pytest.approx(a.max_pole_radius, abs=1e-6)


def test_the_arc_law_has_a_pressure_path_and_a_compact_state():
    p = Params()
    op = operating_points(p)[0]
    a, b, c, d = law_jacobians("arc", load_gains("paper").values["arc"], p, op, 0)
    assert 3 <= a.shape[0] <= 8                    # filters, estimates: not the whole vector
    assert abs(d[0, 1]) > 0 and abs(d[0, 2]) > 0   # both chamber pressures feed the opening
    assert d[0, 1] < 0 < d[0, 2]                   # more cap pressure: close, more rod: open


def test_the_load_estimate_starts_at_the_measured_force_and_follows_a_load_step():
    c = Controller("arc")
    p = Params()
    a1, a2 = p.cylinder.area_cap, p.cylinder.area_rod
    c.update(Measurement(0.3, 8.0e6, 6.0e6), Reference(0.3))
    assert c._state[S_INTEG] == pytest.approx(a1 * 8.0e6 - a2 * 6.0e6)
    run = simulate(load_scenario("step-disturbance"), "arc")
    assert not run.fault.any()
    assert np.mean(np.abs(run.error[run.t > 2.0])) < 5e-3


def test_arc_runs_every_builtin_scenario_without_fault_or_limit_cycle():
    from dtaas.limit_cycle import result_limit_cycle
    for name in ("step", "sine", "target"):
        run = simulate(load_scenario(name), "arc", gains="tuned")
        assert not run.fault.any(), name
        assert not result_limit_cycle(run).cycling.any(), name


def test_arc_gains_are_checked_in_one_line(tmp_path, capsys):
    from dtaas.cli import main
    (tmp_path / "g.toml").write_text("[arc]\nk3 = -1.0\n", encoding="utf-8")
    assert main(["run", "step", "--controller", "arc", "--gains", str(tmp_path / "g.toml"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "arc.k3 = -1.0 is not allowed" in err and "\n" not in err
