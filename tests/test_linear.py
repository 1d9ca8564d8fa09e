"""The linear analysis on the linearised truth model (dtaas.linear): the plant it sees, the
agreement of the fast margins with python-control's, and what the margins predict."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtaas import Params, load_scenario, simulate
from dtaas import linear as L
from dtaas.control.gains import load_gains
from dtaas.plant.analysis import platform_natural_frequencies
from dtaas.plant.layout import N_CYL_STATE, V

PAPER = load_gains("paper").values


@pytest.fixture(scope="module")
def ops():
    return L.operating_points(Params())


def test_operating_points_move_at_the_stated_speed_or_hold(ops):
    assert len(ops) == 8
    for op in ops:
        v = op.state[op.cylinder * N_CYL_STATE + V]
        if op.kind == "moving":
            assert v == pytest.approx(math.copysign(L.OPERATING_SPEED, op.speed), rel=1e-6)
            assert np.sign(op.opening) == np.sign(op.speed)
        else:
            assert v == 0.0 and abs(op.opening) == L.HOLD_OPENING
        assert (op.opening > 0) == (op.direction == "extend")


def test_the_linearised_plant_holds_the_load_resonance(ops):
    """At a hold (valve nearly closed) the lightly damped modes of the linearised plant are the
    oil-spring modes of the rods on the platform (plant.analysis, from areas and volumes)."""
    params = Params()
    mid = 0.5 * params.cylinder.stroke
    expected = platform_natural_frequencies(params, mid, mid)
    poles = L.plant_model(params, ops[0]).poles()
    light = sorted(abs(p) for p in poles if p.imag > 0 and -p.real / abs(p) < 0.3)
    assert len(light) == 2
    assert np.allclose(light, expected, rtol=0.05)


@pytest.mark.parametrize("controller", ["pid", "smc", "asmc"])
def test_fast_margins_agree_with_python_control(controller, ops):
    """The NumPy path the tuning uses and python-control's stability_margins and feedback on
    the interconnected state-space loop give the same margins (0.5 deg, 0.2 dB)."""
    params = Params()
    values = PAPER[controller]
    for op in ops[::3]:
        ref = L.loop_margins(L.loop_transfer(controller, values, params, op))
        fast = L.fast_margins(controller, values, params, op)
        assert fast.stable == ref.stable
        assert fast.max_pole_radius == pytest.approx(ref.max_pole_radius, abs=1e-6)
        assert fast.phase_margin_deg == pytest.approx(ref.phase_margin_deg, abs=0.5)
        assert fast.gain_margin_db == pytest.approx(ref.gain_margin_db, abs=0.2)
        assert fast.crossover_rad_s == pytest.approx(ref.crossover_rad_s, rel=0.01)


def test_composite_gain_of_the_dead_zone_inverse():
    """The smooth inverse followed by the dead zone is 0 inside its band, 1 beyond it, and
    peaks near the edges; the hard switch (width 0) is the identity."""
    params = Params()
    lo, hi = L.dead_zone_composite_gain_range(PAPER["asmc"], params)
    assert lo == pytest.approx(0.0, abs=1e-6) and 2.5 < hi < 3.0
    wider = {**PAPER["asmc"], "dead_zone_width": 1.0}
    assert L.dead_zone_composite_gain_range(wider, params)[1] < hi
    hard = {**PAPER["asmc"], "dead_zone_width": 0.0}
    assert L.dead_zone_composite_gain_range(hard, params) == pytest.approx((1.0, 1.0))
    assert L.dead_zone_composite_gain_range(PAPER["smc"], params) == (1.0, 1.0)


def test_gain_margin_is_the_gain_that_destabilises(ops):
    """Scaling the PID's gains by the gain margin puts the closed loop on the edge: 5 % less
    is stable, 5 % more is not (the margin is read at the load resonance, not at crossover)."""
    params = Params()
    op = ops[0]
    m = L.fast_margins("pid", PAPER["pid"], params, op)
    assert m.phase_crossover_rad_s > 50.0                  # the resonance, not the crossover
    factor = 10.0 ** (m.gain_margin_db / 20.0)
    for scale, stable in ((0.95, True), (1.05, False)):
        g = {**PAPER["pid"], **{k: PAPER["pid"][k] * factor * scale for k in ("kp", "ki", "kd")}}
        assert L.fast_margins("pid", g, params, op).stable is stable


def test_filtered_pressures_keep_the_valve_damping(ops):
    """Moving, the SMC's and ASMC's division by g(p) is a pressure feedback; on instantaneous
    pressures it cancels the valve's flow-pressure damping and costs gain margin at the load
    resonance, on pressures filtered at 0.2 s it does not."""
    params = Params()
    for controller in ("smc", "asmc"):
        raw = {**PAPER[controller], "pressure_filter": 0.0}
        filtered = {**PAPER[controller], "pressure_filter": 0.2}
        for op in (o for o in ops if o.kind == "moving"):
            m_raw = L.fast_margins(controller, raw, params, op)
            m_filt = L.fast_margins(controller, filtered, params, op)
            assert m_filt.gain_margin_db > m_raw.gain_margin_db + 1.0


def test_tuned_gains_meet_the_margins_on_the_truth_model():
    """What tuned.toml claims holds on the linearised truth model, and the claim means what it
    says: on a plant with twice the valve flow (inside the drawn rated-flow range) every tuned
    controller still holds `step` without a limit cycle."""
    from dtaas.tuning import GM_MIN_DB, PM_MIN_DEG, design_margins
    tuned = load_gains("tuned").values
    params = Params()
    big = params.replace(valve={"port_area": 2 * params.valve.port_area})
    sc = load_scenario("step", big)
    for controller in ("pid", "smc", "asmc"):
        worst, _ = design_margins(controller, tuned[controller])
        assert worst.meets(PM_MIN_DEG, GM_MIN_DB), (controller, worst)
        r = simulate(sc, controller, params=big, gains="tuned", design_params=params)
        hold = (r.t > 6.0) & np.all(r.v_ref == 0.0, axis=1)
        rms = np.sqrt(np.mean(r.v[hold] ** 2, axis=0))
        assert np.all(rms < 1e-3), (controller, rms)        # m/s


def test_the_compiled_inverse_grid_is_the_controllers_inverse():
    """The composite's gain range evaluates the dead-zone inverse over a grid in a compiled
    loop: the same numbers, bit for bit, as the controllers' own function."""
    from dtaas.control.common import dead_zone_inverse
    v = Params().valve
    xv = np.linspace(-0.2, 0.2, 4001)
    for width in (0.0, 0.1, 0.35, 0.6357, 1.5):
        grid = L._inverse_on_grid(xv, v.deadzone_lower, v.deadzone_upper, v.slope_lower,
                                  v.slope_upper, width)
        one = [dead_zone_inverse(x, v.deadzone_lower, v.deadzone_upper, v.slope_lower,
                                 v.slope_upper, width) for x in xv]
        assert np.array_equal(grid, one)
