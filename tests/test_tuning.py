"""The tuning method (dtaas.tuning) and the shipped ``tuned`` gain set (docs/tuning.md).

The margin code is checked against loops whose margins are known in closed form; the shipped
gains are checked against every constraint they claim in their header: stability, phase and
gain margin on the linearised truth model, the chattering limit and the detuned-plant check.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from dtaas import linear as L
from dtaas import tuning as T
from dtaas.control.gains import load_gains
from dtaas.errors import InputError
from dtaas.linear_law import NUMERIC_LAWS, numeric_margins
from dtaas.params import Params
from dtaas.scenario import builtin_names, load_scenario


# ----------------------------------------------------------------- margins, hand-computed

def _margins(response_of_z):
    omega = L.frequency_grid(1e-3)
    return L.margins_from_response(response_of_z(np.exp(1j * omega * 1e-3)), omega)


@pytest.mark.parametrize("k", [0.2, 0.5, 1.0])
def test_margins_of_integrator_with_one_delay(k):
    """``L = k z^-1 / (1 - z^-1)``: ``L(e^jt) = k / (e^jt - 1)``, phase ``-90 - t/2`` deg.

    Phase crossover at Nyquist with ``|L| = k/2``: GM = 20 log10(2/k). Gain crossover at
    ``2 sin(t/2) = k``: PM = 90 - asin(k/2) deg. (k = 1: PM 60 deg, GM 6.02 dB.)
    """
    pm, gm, w_gc, _ = _margins(lambda z: k / (z - 1.0))
    assert gm == pytest.approx(20 * math.log10(2 / k), abs=1e-6)
    assert pm == pytest.approx(90 - math.degrees(math.asin(k / 2)), abs=1e-3)
    assert w_gc == pytest.approx(2 * math.asin(k / 2) / 1e-3, rel=1e-4)


@pytest.mark.parametrize("k", [0.2, 0.5])
def test_margins_of_integrator_with_two_delays(k):
    """``L = k z^-2 / (1 - z^-1)``, phase ``-90 - 3t/2`` deg: the phase crosses -180 at
    ``t = pi/3`` where ``|L| = k``, so GM = -20 log10 k; PM = 90 - 3 asin(k/2) deg."""
    pm, gm, _, w_pc = _margins(lambda z: k / (z * (z - 1.0)))
    assert gm == pytest.approx(-20 * math.log10(k), abs=1e-4)     # 2000-point grid
    assert pm == pytest.approx(90 - 3 * math.degrees(math.asin(k / 2)), abs=1e-3)
    assert w_pc == pytest.approx(math.pi / 3 / 1e-3, rel=1e-4)


def test_margins_of_a_resonance_read_the_gain_margin_at_the_peak():
    """An integrator with a lightly damped mode at 100 rad/s: the first crossover sets the
    phase margin, the peak's phase crossover the gain margin (a lower one: |L| > 1 there)."""
    ts, w0, zeta, k = 1e-3, 100.0, 0.02, 10.0
    p0 = np.exp(complex(-zeta * w0, w0 * math.sqrt(1 - zeta ** 2)) * ts)
    # resonance scaled to unit gain at DC
    res = lambda z: abs(1 - p0) ** 2 / ((z - p0) * (z - np.conj(p0)))       # noqa: E731
    pm, gm, w_gc, w_pc = _margins(lambda z: k * ts / (z - 1.0) * res(z))
    assert w_gc == pytest.approx(k, rel=0.05) and pm > 60.0
    peak = k / w0 / (2 * zeta)                        # |L| at the resonance: 2.5
    assert w_pc == pytest.approx(w0, rel=0.02)
    assert gm == pytest.approx(20 * math.log10(peak), abs=0.3)


def test_surface_slopes_of_the_smc_are_the_two_boundary_layer_slopes():
    """SMC: k2 + k3 + eps/phi inside the layer, k2 + k3 outside, nothing else."""
    vals = {"k1": 1.0, "k2": 2.0, "k3": 3.0, "eps": 10.0, "phi": 2.0}
    slopes = L.surface_slopes("smc", vals, 0.24)
    assert {round(k, 12) for _, k in slopes} == {10.0, 5.0}
    assert all(k == 10.0 for x, k in slopes if x <= 2.0)
    # the grid ends where the demanded speed reaches full opening: 5 s + 10 = 240 mm/s
    assert max(x for x, _ in slopes) == pytest.approx(46.0, rel=1e-6)


def test_surface_slopes_of_the_asmc_grow_with_the_power_rate_term():
    """ASMC: slope k3 at s = 0, then the power-rate term (1 + beta) k2 |s|^beta grows."""
    vals = {"k1": 1.0, "k2": 4.0, "k3": 3.0, "eps": 0.0, "phi": 1.0, "alpha": 0.6,
            "beta": 0.6}
    slopes = dict(L.surface_slopes("asmc", vals, 0.24))
    assert slopes[0.0] == 3.0
    assert slopes[1.0] == pytest.approx(3.0 + 1.6 * 4.0)
    xs = sorted(slopes)
    assert all(slopes[a] < slopes[b] for a, b in zip(xs[1:], xs[2:]))


def test_asmc_margins_are_the_worst_over_points_slopes_and_composite_gains():
    """design_margins reports the worst phase margin at composite gain 1 and the worst
    stability and gain margin over both ends of the composite's range."""
    vals = load_gains("paper").values["asmc"]
    worst, each = T.design_margins("asmc", vals)
    gains = {e.composite_gain for e in each}
    assert gains == {1.0, L.dead_zone_composite_gain_range(vals, Params())[1]}
    assert {e.op for e in each} == set(L.operating_points())
    assert worst.phase_margin_deg == min(e.margins.phase_margin_deg for e in each
                                         if e.composite_gain == 1.0)
    assert worst.gain_margin_db == min(e.margins.gain_margin_db for e in each)
    assert worst.stable == all(e.margins.stable for e in each)


@pytest.mark.parametrize("controller", T.CONTROLLERS)
def test_design_margins_are_the_loops_computed_one_by_one(controller):
    """design_margins computes a loop once per point, composite gain and slope (the SMC's
    grid has two slopes over many |s|): every entry is what its own fast_margins call gives,
    bit for bit."""
    vals = T.gain_values(controller, {})[controller]
    _, each = T.design_margins(controller, vals)
    if controller == "smc":
        assert len({e.surface_slope for e in each}) == 2 < len({e.surface_mm for e in each})
    hexed = lambda m: [float(v).hex() for v in dataclasses.astuple(m)]   # noqa: E731
    for e in each:
        alone = (numeric_margins(controller, vals, Params(), e.op, e.composite_gain)
                 if controller in NUMERIC_LAWS else
                 L.fast_margins(controller, vals, Params(), e.op, e.surface_slope,
                                e.composite_gain))
        assert hexed(e.margins) == hexed(alone)


# ------------------------------------------------------------------ the shipped gain set

@pytest.fixture(scope="module")
def tuned():
    return load_gains("tuned")


def test_tuned_file_states_method_command_date_and_constraints():
    text = resources.files("dtaas").joinpath("data", "gains", "tuned.toml").read_text("utf-8")
    header = "\n".join(line for line in text.splitlines() if line.startswith("#"))
    for needle in ("Method: differential evolution", "Regenerate: dtaas tune --budget",
                   "Date: 20", "Constraints met: stable, PM >= 45 deg and GM >= 6 dB on the "
                   "linearised truth model"):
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
def test_tuned_gains_meet_margins_on_the_truth_model(tuned, controller):
    worst, each = T.design_margins(controller, tuned.values[controller])
    if controller == "pid":                         # every operating point
        assert len(each) == 8
    elif controller in ("adrc", "arc"):             # ... at both ends of the composite
        assert len(each) == 16 and {e.composite_gain for e in each} - {1.0}
    else:                                           # and the |s| range up to saturation
        analytic = [e for e in each if e.surface_mm is not None]
        assert len(analytic) > 16 and min(e.surface_mm for e in analytic) == 0.0
    if tuned.values[controller].get("prediction_gain", 0.0) > 0.0:   # + the numeric law
        assert len(each) - len(analytic) == 16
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
    assert len(ev.drawn) == (T.ROBUST_PLANTS * len(T.ROBUST_DRAWS) * len(T.ROBUST_SCENARIOS)
                             + T.TAIL_PLANTS * len(T.TAIL_SCENARIOS))
    for run in ev.drawn:
        assert not run["fault"] and not any(run["limit_cycle"])
        assert max(run["chattering_v"]) <= T.ROBUST_CHATTER_MAX_V


# ------------------------------------------------------------ the checks can fail

def test_margin_constraint_rejects_a_high_gain_pid():
    """kp = 10 V/mm puts the crossover near the spool's 20 Hz: margins fail, no simulation."""
    ev = T.evaluate("pid", {"kp": 10.0, "ki": 1.0, "kd": 0.0, "velocity_feedforward": 0.0})
    assert not ev.feasible and not ev.simulated
    assert "gain margin" in ev.violations or "linear loop unstable" in ev.violations
    assert ev.cost >= T.INFEASIBLE_BASE


def test_margin_constraint_sees_the_load_resonance():
    """kd = 0.0049 V s/mm: on a design model without the hydraulic resonance this PID had
    92 deg and 25 dB; its derivative lifts the loop at the 20 Hz platform mode of the truth
    model, where the gain margin falls below 6 dB."""
    x = {"kp": 0.18, "ki": 0.028, "kd": 0.0049, "velocity_feedforward": 0.039}
    ev = T.evaluate("pid", x)
    assert not ev.simulated and "gain margin" in ev.violations
    assert ev.margins.phase_margin_deg > 80.0
    assert ev.margins.phase_crossover_rad_s > 100.0            # at the resonance


def test_chattering_limit_rejects_a_sharp_dead_zone_inverse(tuned):
    """A hard-switched dead-zone inverse (width 0.01 V) jumps across the 2.7 V band on the
    sensor noise (docs/paper-deviations.md): the chattering check must catch it."""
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
    x = {"kp": 0.18, "ki": 0.028, "kd": 0.001, "velocity_feedforward": 0.039}
    ev = T.evaluate("pid", x, scenarios=T.tuning_scenarios()[:1])
    assert ev.simulated and ev.margins.meets(T.PM_MIN_DEG, T.GM_MIN_DB)
    assert ev.violations and all("detuned not settled" in k for k in ev.violations), \
        ev.violations
    det = ev.detuned["tune-step"]
    assert max(det["last_second_max_mm"]) > T.SETTLE_BAND_M * 1e3


def test_drawn_plant_check_rejects_a_pid_the_load_resonance_destabilises():
    """The PID shipped before the drawn-plant check (kp 0.838 V/mm), without the active
    damping, meets every check on the tuned-for and the detuned plant, but on the softer,
    higher-gain drawn plants its loop pushes the load resonance unstable and buzzes through
    the sine at over 0.1 V/sample (and on the tail it cycles)."""
    x = {"kp": 0.838, "ki": 8.97, "kd": 2.64e-05, "velocity_feedforward": 0.0373}
    ev = T.evaluate("pid", x, overrides={"damping_gain": 0.0})
    assert ev.simulated and ev.margins.meets(T.PM_MIN_DEG, T.GM_MIN_DB)
    assert set(ev.violations) == {"drawn plants: chattering", "drawn plants: limit cycle"}
    loud = [r for r in ev.drawn if max(r["chattering_v"]) > T.ROBUST_CHATTER_MAX_V]
    assert 0 < len(loud) < len(ev.drawn)
    assert {r["plants"] for r in loud} == {"drawn", "tail"}


def test_the_tail_check_rejects_a_pid_that_cycles_only_on_the_tail():
    """With the active damping the margins admit a PID of kp 0.904 V/mm (tuned before the
    tail check): quiet on the tuned-for, the detuned and the 24 drawn plants, it holds 3 of
    the 8 tail plants in a limit cycle after the null shift and buzzes on the tail's sine."""
    x = {"kp": 0.904, "ki": 9.24, "kd": 0.00016, "velocity_feedforward": 0.0373}
    ev = T.evaluate("pid", x)
    assert ev.simulated and ev.margins.meets(T.PM_MIN_DEG, T.GM_MIN_DB)
    assert set(ev.violations) == {"drawn plants: limit cycle", "drawn plants: chattering"}
    bad = [r for r in ev.drawn
           if any(r["limit_cycle"]) or max(r["chattering_v"]) > T.ROBUST_CHATTER_MAX_V]
    assert bad and all(r["plants"] == "tail" for r in bad)
    assert sum(any(r["limit_cycle"]) for r in bad if r["scenario"] == "tune-disturbance") == 3
    # without the damping the same gains fail the gain margin: the damping is what admits them
    assert "gain margin" in T.evaluate("pid", x, overrides={"damping_gain": 0.0}).violations


def test_the_tail_is_the_pool_plants_with_the_most_flow_per_friction():
    from dtaas.robustness import draw_plants
    base = Params()
    pool = draw_plants(base, T.TAIL_POOL, T.DEFAULT_SEED, T.TAIL_DRAW)
    tail = T.tail_params(base, T.DEFAULT_SEED)
    index = sorted(T.flow_per_friction(p) for p in pool)
    assert [T.flow_per_friction(p) for p in tail] == index[::-1][:T.TAIL_PLANTS]
    p = tail[0]
    flow = (p.valve.discharge_coefficient * p.valve.port_area
            * (2.0 * p.supply.supply_pressure / p.fluid.density) ** 0.5)      # m^3/s
    assert T.flow_per_friction(p) == pytest.approx(flow / p.friction.coulomb, rel=1e-12)
    # the tail holds the draw's largest valves and lightest friction
    assert min(q.valve.port_area for q in tail) > np.median([q.valve.port_area for q in pool])
    assert max(q.friction.coulomb for q in tail) < np.median([q.friction.coulomb for q in pool])


def test_drawn_plants_come_from_the_tuning_seed_not_the_study_seed():
    """12 plants per draw, from the tuning seed: not the plants the robustness study in the
    docs judges the gains on (seed 0)."""
    from dtaas.robustness import draw_plants
    base = Params()
    tuning = T.robust_params(base, T.DEFAULT_SEED)
    assert len(tuning) == T.ROBUST_PLANTS * len(T.ROBUST_DRAWS)
    study = draw_plants(base, 100, 0, "model") + draw_plants(base, 100, 0, "heavy-soft")
    masses = {p.platform.mass for p in study}
    assert not masses & {p.platform.mass for p in tuning}
    heavy = tuning[T.ROBUST_PLANTS:]
    assert all(p.platform.mass >= base.platform.mass for p in heavy)
    assert all(p.fluid.bulk_modulus <= base.fluid.bulk_modulus for p in heavy)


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
    """A tiny population and budget: same seed, same gains, within the bounds, in one process
    or on the two-worker pool (one candidate per task)."""
    monkeypatch.setattr(T.setup, "POPULATION", 5)
    lines = []
    a = T.tune("smc", budget=10, seed=3, progress=lines.append)
    b = T.tune("smc", budget=10, seed=3, workers=2)
    assert a == b
    assert any("10 evaluations" in line for line in lines), lines
    for key, lo, hi, _ in T.SEARCH_SPACE["smc"]:
        assert lo * 0.999 <= a[key] <= hi * 1.001


@pytest.mark.slow
def test_the_regenerate_command_reproduces_the_shipped_gain_file(tmp_path):
    """The command in tuned.toml's header writes tuned.toml again, line for line but the
    date and the output path (about 21 minutes on two cores)."""
    import shlex
    from dtaas.cli import main
    text = resources.files("dtaas").joinpath("data", "gains", "tuned.toml").read_text("utf-8")
    command = next(line for line in text.splitlines() if line.startswith("# Regenerate: "))
    argv = shlex.split(command.removeprefix("# Regenerate: "))
    assert argv[:2] == ["dtaas", "tune"]
    out = tmp_path / "tuned.toml"
    shipped = argv[argv.index("--out") + 1]
    argv[argv.index("--out") + 1] = str(out)
    assert main(argv[1:]) == 0
    strip = lambda s: [ln for ln in s.splitlines() if not ln.startswith("# Date: ")]  # noqa: E731
    assert strip(out.read_text("utf-8").replace(str(out), shipped)) == strip(text)
