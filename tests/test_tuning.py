"""The tuning method (dtaas.tuning) and the shipped ``tuned`` gain set (docs/tuning.md).

The margin code is checked against loops whose margins are known in closed form; the shipped
gains are checked against every constraint they claim in their header: phase and gain margin
on the design model, the chattering limit and the detuned-plant check.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from dtaas import tuning as T
from dtaas.control.gains import load_gains
from dtaas.errors import InputError
from dtaas.params import Params
from dtaas.scenario import builtin_names, load_scenario


# ----------------------------------------------------------------- margins, hand-computed

@pytest.mark.parametrize("k", [0.2, 0.5, 1.0])
def test_margins_of_integrator_with_one_delay(k):
    """``L = k z^-1 / (1 - z^-1)``: ``L(e^jt) = k / (e^jt - 1)``, phase ``-90 - t/2`` deg.

    Phase crossover at Nyquist with ``|L| = k/2``: GM = 20 log10(2/k). Gain crossover at
    ``2 sin(t/2) = k``: PM = 90 - asin(k/2) deg. (k = 1: PM 60 deg, GM 6.02 dB.)
    """
    m = T.loop_margins(np.array([0.0, k]), np.array([1.0, -1.0]), 1e-3)
    assert m.stable
    assert m.gain_margin_db == pytest.approx(20 * math.log10(2 / k), abs=1e-6)
    assert m.phase_margin_deg == pytest.approx(90 - math.degrees(math.asin(k / 2)), abs=1e-3)
    assert m.crossover_rad_s == pytest.approx(2 * math.asin(k / 2) / 1e-3, rel=1e-4)


@pytest.mark.parametrize("k", [0.2, 0.5])
def test_margins_of_integrator_with_two_delays(k):
    """``L = k z^-2 / (1 - z^-1)``, phase ``-90 - 3t/2`` deg: the phase crosses -180 at
    ``t = pi/3`` where ``|L| = k``, so GM = -20 log10 k; PM = 90 - 3 asin(k/2) deg."""
    m = T.loop_margins(np.array([0.0, 0.0, k]), np.array([1.0, -1.0]), 1e-3)
    assert m.stable
    assert m.gain_margin_db == pytest.approx(-20 * math.log10(k), abs=1e-5)
    assert m.phase_margin_deg == pytest.approx(90 - 3 * math.degrees(math.asin(k / 2)),
                                               abs=1e-3)


def test_margins_flag_an_unstable_loop():
    """k = 1.5 in the two-delay loop: |L| > 1 at the phase crossover, poles outside."""
    m = T.loop_margins(np.array([0.0, 0.0, 1.5]), np.array([1.0, -1.0]), 1e-3)
    assert not m.stable and m.max_pole_radius > 1.0
    assert not m.meets()


def test_pid_design_loop_without_spool_is_the_hand_case():
    """P-only PID on ``g/s`` with ZOH and the computation delay: ``L = kp g Ts z^-2/(1-z^-1)``."""
    op = T.operating_points()[0]
    kp = 2.0                                        # V/mm
    vals = {"kp": kp, "ki": 0.0, "kd": 0.0, "derivative_filter": 0.01}
    num, den = T.design_loop("pid", vals, op, spool=False)
    k = kp * 1e3 * op.flow_gain * 1e-3
    m = T.loop_margins(num, den, 1e-3)
    assert m.gain_margin_db == pytest.approx(-20 * math.log10(k), abs=1e-4)
    # the spool lag only removes phase
    m_spool = T.loop_margins(*T.design_loop("pid", vals, op), 1e-3)
    assert m_spool.phase_margin_deg < m.phase_margin_deg
    assert m_spool.gain_margin_db < m.gain_margin_db


def test_smc_design_loop_does_not_depend_on_the_flow_gain():
    """The SMC divides by its own g, which cancels the plant's at the operating point."""
    vals = load_gains("paper").values["smc"]
    ms = [T.loop_margins(*T.design_loop("smc", vals, op), 1e-3) for op in T.operating_points()]
    assert max(m.phase_margin_deg for m in ms) - min(m.phase_margin_deg for m in ms) < 1e-9


def test_surface_slopes_of_the_smc_are_the_two_boundary_layer_slopes():
    """SMC: k2 + k3 + eps/phi inside the layer, k2 + k3 outside, nothing else."""
    vals = {"k1": 1.0, "k2": 2.0, "k3": 3.0, "eps": 10.0, "phi": 2.0}
    slopes = T.surface_slopes("smc", vals, 0.24)
    assert {round(k, 12) for _, k in slopes} == {10.0, 5.0}
    assert all(k == 10.0 for x, k in slopes if x <= 2.0)
    # the grid ends where the demanded speed reaches full opening: 5 s + 10 = 240 mm/s
    assert max(x for x, _ in slopes) == pytest.approx(46.0, rel=1e-6)


def test_surface_slopes_of_the_asmc_grow_with_the_power_rate_term():
    """ASMC: slope k3 at s = 0, then the power-rate term (1 + beta) k2 |s|^beta grows."""
    vals = {"k1": 1.0, "k2": 4.0, "k3": 3.0, "eps": 0.0, "phi": 1.0, "alpha": 0.6,
            "beta": 0.6}
    slopes = dict(T.surface_slopes("asmc", vals, 0.24))
    assert slopes[0.0] == 3.0
    assert slopes[1.0] == pytest.approx(3.0 + 1.6 * 4.0)
    xs = sorted(slopes)
    assert all(slopes[a] < slopes[b] for a, b in zip(xs[1:], xs[2:]))


def test_asmc_margins_are_the_worst_over_the_sliding_variable():
    """The worst point of the |s| range is what design_margins reports."""
    vals = load_gains("paper").values["asmc"]
    worst, each = T.design_margins("asmc", vals)
    assert worst.phase_margin_deg == min(e.margins.phase_margin_deg for e in each)
    at_phi = T.loop_margins(*T.design_loop("asmc", vals, T.operating_points()[0]), 1e-3)
    assert worst.phase_margin_deg <= at_phi.phase_margin_deg


def test_operating_points_match_the_derived_full_speed():
    """model.md sec. 4: full-open extension speed about 0.24 m/s; g = k_vs v_full."""
    for op in T.operating_points():
        assert 0.2 < op.full_speed < 0.27
        assert op.flow_gain == pytest.approx(op.slope * op.full_speed)


# ------------------------------------------------------------------ the shipped gain set

@pytest.fixture(scope="module")
def tuned():
    return load_gains("tuned")


def test_tuned_file_states_method_command_date_and_constraints():
    text = resources.files("dtaas").joinpath("data", "gains", "tuned.toml").read_text("utf-8")
    header = "\n".join(line for line in text.splitlines() if line.startswith("#"))
    for needle in ("Method: differential evolution", "Regenerate: python -m dtaas.tuning",
                   "Date: 20", "Constraints met: PM >= 45 deg and GM >= 6 dB"):
        assert needle in header, needle
    assert "VIOLATED" not in header
    assert tomllib.loads(text)["description"].startswith("tuned gains")


def test_tuned_gains_are_not_the_paper_gains(tuned):
    paper = load_gains("paper")
    for c in T.CONTROLLERS:
        assert any(tuned.values[c][k] != paper.values[c][k] for k in T.file_keys(c)), c


def test_smc_k2_and_k3_are_tied(tuned):
    """Only k2 + k3 enters the SMC law: the sum is tuned and shipped as two equal halves."""
    assert tuned.values["smc"]["k2"] == tuned.values["smc"]["k3"]
    v = T.gain_values("smc", {"k2+k3": 9.0})["smc"]
    assert v["k2"] == v["k3"] == 4.5
    assert T.free_values("smc", v)["k2+k3"] == 9.0


@pytest.mark.parametrize("controller", T.CONTROLLERS)
def test_tuned_gains_meet_margins_on_the_design_model(tuned, controller):
    worst, each = T.design_margins(controller, tuned.values[controller])
    if controller == "pid":                         # both cylinders, extend and retract
        assert len(each) == 4
    else:                                           # the |s| range up to valve saturation
        assert len(each) > 10 and min(e.surface_mm for e in each) == 0.0
    assert worst.stable
    assert worst.phase_margin_deg >= T.PM_MIN_DEG
    assert worst.gain_margin_db >= T.GM_MIN_DB


@pytest.mark.parametrize("controller", T.CONTROLLERS)
def test_tuned_gains_pass_chattering_and_detuned_plant_checks(tuned, controller):
    ev = T.evaluate(controller, None, base=tuned, full=True)
    assert ev.simulated
    assert ev.violations == {}, ev.violations
    for name, pair in ev.chattering_v.items():
        assert max(pair) <= T.CHATTER_MAX_V, name
    for name, det in ev.detuned.items():
        assert det["finite"] and not det["fault"], name
        assert max(det["chattering_v"]) <= T.CHATTER_MAX_V, name


# ------------------------------------------------------------ the checks can fail

def test_margin_constraint_rejects_a_high_gain_pid():
    """kp = 10 V/mm puts the crossover near the spool's 20 Hz: margins fail, no simulation."""
    ev = T.evaluate("pid", {"kp": 10.0, "ki": 1.0, "kd": 0.0, "velocity_feedforward": 0.0})
    assert not ev.feasible and not ev.simulated
    assert "gain margin" in ev.violations or "linear loop unstable" in ev.violations
    assert ev.cost >= T.INFEASIBLE_BASE


def test_chattering_limit_rejects_a_sharp_dead_zone_inverse(tuned):
    """A hard-switched dead-zone inverse (width 0.01 V) jumps across the 2.7 V band on the
    sensor noise (paper-errata.md): the chattering check must catch it."""
    values = {s: dict(v) for s, v in tuned.values.items()}
    values["asmc"]["dead_zone_width"] = 0.01
    gs = type(tuned)("sharp", values)
    sc = T.tuning_scenarios()[3:]                  # the hold with disturbances
    ev = T.evaluate("asmc", None, base=gs, full=True, scenarios=sc)
    assert any("chattering" in k for k in ev.violations), ev.violations
    assert not ev.feasible


def test_detuned_check_rejects_a_loop_that_relies_on_the_nominal_plant():
    """A PID with little integral action meets the margins and settles on the nominal plant,
    but stalls outside the 2 mm band in the 30 % wider dead zone (and doubled friction) of
    the detuned plant: only the detuned check catches it."""
    x = {"kp": 0.18, "ki": 0.028, "kd": 0.0049, "velocity_feedforward": 0.039}
    ev = T.evaluate("pid", x, scenarios=T.tuning_scenarios()[:1])
    assert ev.simulated and ev.margins.meets()
    assert ev.violations and all("detuned not settled" in k for k in ev.violations), \
        ev.violations
    det = ev.detuned["tune-step"]
    assert max(det["last_second_max_mm"]) > T.SETTLE_BAND_M * 1e3


# ------------------------------------------------------------ scenarios, file writing

def test_tuning_scenarios_are_not_the_builtin_ones():
    params = Params()
    t = np.arange(0, 4000) * 1e-3
    builtin = {n: load_scenario(n).references(t, params.platform.spacing)[0]
               for n in builtin_names()}
    for sc in T.tuning_scenarios():
        assert sc.name not in builtin_names()
        ref = sc.references(t, params.platform.spacing)[0]
        for name, other in builtin.items():
            assert not np.allclose(ref, other), (sc.name, name)


def test_detuned_plant_is_the_stated_one():
    p = T.detuned_params()
    assert p.fluid.bulk_modulus == 0.7e9 and p.supply.supply_pressure == 12e6
    assert p.valve.deadzone_upper == pytest.approx(1.3 * Params().valve.deadzone_upper)
    assert p.friction.coulomb == 2 * Params().friction.coulomb
    assert p.platform.mass == 1.5 * Params().platform.mass


def test_write_gain_file_refuses_to_overwrite(tmp_path, tuned):
    path = tmp_path / "g.toml"
    T.write_gain_file(path, tuned.values, ["test header"], description="tuned gains test")
    back = load_gains(path)
    for c in T.CONTROLLERS:
        for k in T.file_keys(c):
            assert back.values[c][k] == pytest.approx(tuned.values[c][k], rel=1e-5)
    with pytest.raises(InputError, match="exists"):
        T.write_gain_file(path, tuned.values, ["again"])
    T.write_gain_file(path, tuned.values, ["again"], overwrite=True)
    assert path.read_text().startswith("# again")


def test_write_gain_file_rejects_an_invalid_table(tmp_path, tuned):
    values = {s: dict(v) for s, v in tuned.values.items()}
    values["pid"]["kp"] = -1.0
    with pytest.raises(InputError, match="pid.kp"):
        T.write_gain_file(tmp_path / "bad.toml", values, ["bad"])
    assert not (tmp_path / "bad.toml").exists()


def test_tune_runs_its_budget_and_is_deterministic(monkeypatch):
    """A tiny population and budget: same seed, same gains, within the bounds."""
    monkeypatch.setattr(T, "POPULATION", 5)
    lines = []
    a = T.tune("smc", budget=10, seed=3, progress=lines.append)
    b = T.tune("smc", budget=10, seed=3)
    assert a == b
    assert any("10 evaluations" in line for line in lines), lines
    for key, lo, hi, _ in T.SEARCH_SPACE["smc"]:
        assert lo * 0.999 <= a[key] <= hi * 1.001
