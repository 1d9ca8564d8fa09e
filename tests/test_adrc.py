"""The ADRC baseline (docs/baselines.md): its observer, its law, its gains."""

import dataclasses

import numpy as np
import pytest

from dtaas import Params, load_scenario, simulate
from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.control.gains import GainSet, load_gains
from dtaas.errors import InputError
from dtaas.metrics import disturbance_speed_equivalents, result_metrics

P = Params()


def _gains(**adrc):
    paper = load_gains("paper")
    values = {**paper.values, "adrc": {**paper.values["adrc"], **adrc}}
    return GainSet("test", values)


@pytest.fixture(scope="module")
def disturbed():
    return simulate(load_scenario("step-disturbance"), "adrc")


def test_the_observer_estimates_the_injected_null_shift(disturbed):
    r = disturbed
    injected = disturbance_speed_equivalents(r)["spool_offset"]
    late = (r.t >= 9.0) & (r.t < 10.0)             # the last second of the null shift
    for i in range(2):
        err = np.mean(np.abs(r.disturbance_estimate[late, i] - injected[late, i]))
        assert err < 0.2 * np.mean(np.abs(injected[late, i]))      # as the ASMC's observer


def test_it_rejects_the_null_shift_and_holds_quietly(disturbed):
    m = result_metrics(disturbed)
    for cyl in ("front", "rear"):
        assert m[cyl]["max_abs_error_mm"] < 5.0
        assert m[cyl]["chattering_v"] < 0.05


def test_first_sample_matches_the_law_on_paper():
    """At the first sample the observer starts at the measurement with no disturbance, so the
    command is the dead-zone inverse of omega_c (xr - x) + vr over the full-opening speed."""
    from dtaas.control.common import dead_zone_inverse
    from dtaas.control.design import full_opening_speed, pack_design
    c = Controller("adrc")
    x, p1, p2, xr = 0.30, 6.0e6, 8.0e6, 0.31
    u = c.update(Measurement(x, p1, p2), Reference(xr))
    d = pack_design(P)
    g = load_gains("paper").values["adrc"]
    v = P.valve
    # the observer's first step moves z1 by dt times the drift (xv_prev = 0) and no error
    drift = -P.cylinder.internal_leakage * (p1 - p2) / P.cylinder.area_cap
    z1 = x + P.simulation.sample_time * drift
    xv = (g["omega_c"] * (xr - z1) - drift) / full_opening_speed(p1, p2, True, d)
    expected = dead_zone_inverse(xv, v.deadzone_lower, v.deadzone_upper, v.slope_lower,
                                 v.slope_upper, g["dead_zone_width"])
    assert u == pytest.approx(expected, rel=1e-12)


def test_without_the_dead_zone_inverse_the_observer_takes_the_dead_zone():
    sc = load_scenario("step")
    plain = result_metrics(simulate(sc, "adrc", gains=_gains(dead_zone_compensation=False)))
    for cyl in ("front", "rear"):
        assert plain[cyl]["mean_abs_error_mm"] < 5.0       # it still settles the 50 mm step


def test_a_faster_observer_rejects_the_null_shift_sooner_until_the_resonance_answers():
    sc = load_scenario("step-disturbance")
    runs = {w: result_metrics(simulate(sc, "adrc", gains=_gains(omega_o=w)))["front"]
            for w in (20.0, 50.0, 150.0)}
    assert runs[50.0]["max_abs_error_mm"] < 0.8 * runs[20.0]["max_abs_error_mm"]
    # at 150 rad/s the observer's loop, with the sample of delay, excites the load resonance
    assert runs[150.0]["chattering_v"] > 10 * runs[50.0]["chattering_v"]


def test_an_observer_beyond_the_sample_rate_is_refused():
    with pytest.raises(InputError, match=r"adrc.omega_o = 2500 rad/s .* expected < 2000"):
        _gains(omega_o=2500.0).vector("adrc", P)
    slower = dataclasses.replace(P, simulation=dataclasses.replace(P.simulation,
                                                                  sample_time=0.002))
    with pytest.raises(InputError, match="expected < 1000"):
        _gains(omega_o=1200.0).vector("adrc", slower)


def test_a_gain_file_may_set_the_adrc_alone(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text("[adrc]\nomega_c = 6.0\n")
    gains = load_gains(path)
    assert gains.values["adrc"]["omega_c"] == 6.0
    assert gains.values["adrc"]["omega_o"] == load_gains("paper").values["adrc"]["omega_o"]
    path.write_text("[adrc]\nomega_c = -1.0\n")
    with pytest.raises(InputError, match=r"adrc.omega_c = -1.0 is not allowed.*rad/s"):
        load_gains(path)


# --- on the bench: --controllers and --draw ----------------------------------------------

def test_compare_takes_the_adrc_beside_the_paper_controllers(tmp_path, capsys):
    import json

    from dtaas.cli import main
    out = tmp_path / "cmp"
    assert main(["compare", "step", "--controllers", "asmc,adrc", "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["asmc", "adrc"]
    assert "ADRC" in capsys.readouterr().out


@pytest.mark.parametrize("argv, words", [
    (["compare", "step", "--controllers", "pid,lqr", "--out", "{tmp}/o"],
     "unknown controller 'lqr'"),
    (["compare", "step", "--controllers", "pid,pid", "--out", "{tmp}/o"],
     "a controller named twice"),
    (["report", "--controllers", "asmc,adrc", "--out", "{tmp}/o"],
     "needs pid, smc, asmc; pid is missing"),
    (["tune", "--controllers", "adrc,mpc", "--out", "{tmp}/x.toml"], "unknown controller 'mpc'"),
])
def test_bad_controller_lists_end_in_one_line(argv, words, tmp_path, capsys):
    from dtaas.cli import main
    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err
    assert not (tmp_path / "o").exists() and not (tmp_path / "x.toml").exists()


def test_robustness_runs_the_named_controllers_on_the_heavy_soft_draw(tmp_path):
    import json

    from dtaas.cli import main
    out = tmp_path / "rob"
    assert main(["robustness", "step", "--runs", "2", "--workers", "1", "--draw", "heavy-soft",
                 "--controllers", "asmc,adrc", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["draw"] == "heavy-soft" and list(summary["summary"]) == ["asmc", "adrc"]
    mass = next(r for r in summary["ranges"] if r["parameter"] == "platform.mass")
    assert (mass["from"], mass["to"]) == pytest.approx((2000.0, 3500.0))
    header = (out / "runs.csv").read_text().splitlines()[0].split(",")
    assert "adrc_front_mean_abs_error_mm" in header and not any(h.startswith("pid_")
                                                               for h in header)


def test_the_linear_model_of_the_tuning_is_the_law_sample_for_sample():
    """The margins' linear ADRC (dtaas.linear.adrc_speed_law) against the compiled law: a
    1 um position step at constant pressures (retracting throughout, so one design gain),
    without the dead-zone inverse, so the opening is the command times the valve's slope."""
    import control

    from dtaas.control.design import full_opening_speed, pack_design
    from dtaas.linear import adrc_speed_law
    plant = P.replace(cylinder={"internal_leakage": 0.0})   # no drift: rest is an equilibrium
    gains = _gains(dead_zone_compensation=False)
    law = Controller("adrc", gains, plant)
    x0, step, p1, p2, n = 0.4, 1.0e-6, 5.0e6, 9.0e6, 300
    opening = np.array([law.update(Measurement(x0 + (step if k else 0.0), p1, p2),
                                   Reference(x0)) for k in range(n)]) * plant.valve.slope_lower
    ts = plant.simulation.sample_time
    speed_law = adrc_speed_law(gains.values["adrc"], ts)
    x = np.full(n, step)
    x[0] = 0.0
    _, v = control.forced_response(-speed_law, np.arange(n) * ts, x)
    g = full_opening_speed(p1, p2, False, pack_design(plant))
    assert np.all(opening[1:] < 0.0)                          # retracting throughout
    np.testing.assert_allclose(opening, v / g, rtol=1e-9, atol=1e-15)
