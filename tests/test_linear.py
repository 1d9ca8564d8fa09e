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


@pytest.mark.parametrize("damping", [0.0, 0.2])
@pytest.mark.parametrize("controller", ["pid", "smc", "asmc"])
def test_fast_margins_agree_with_python_control(controller, damping, ops):
    """The NumPy path the tuning uses and python-control's stability_margins and feedback on
    the interconnected state-space loop give the same margins (0.5 deg, 0.2 dB), with and
    without active damping [V/MPa]."""
    params = Params()
    values = dict(PAPER[controller], damping_gain=damping)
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


def _bits(a) -> np.ndarray:
    """The bit patterns of a float or complex array (signed zeros and NaNs included)."""
    a = np.ascontiguousarray(a)
    return a.view(np.int64) if a.dtype == np.float64 else a.view(np.float64).view(np.int64)


def _candidates():
    """Each law at the paper gains and at gains far from them, with and without active
    damping, at two slopes and two composite gains: loops stable and unstable, with and
    without crossings."""
    rng = np.random.default_rng(7)
    for controller in ("pid", "smc", "asmc"):
        for scale, damping in ((1.0, 0.0), (1.0, 0.1),
                               *zip(10.0 ** rng.uniform(-1.5, 1.5, 2), (0.0, 0.4))):
            values = dict(PAPER[controller], damping_gain=damping)
            for key in ("kp", "ki", "k1", "k3", "gamma"):
                if key in values:
                    values[key] *= scale
            for slope in ((None,) if controller == "pid" else (3.0 * scale, 40.0)):
                for kg in (1.0, 2.4):
                    yield controller, values, slope, kg


def test_the_compiled_loops_are_the_array_expressions_bit_for_bit(ops):
    """fast_margins' compiled loop response and closed-loop matrix equal, bit for bit, the
    NumPy array expressions of the same formulas (the code they replaced), on every operating
    point."""
    params = Params()
    ts = params.simulation.sample_time
    for controller, values, slope, kg in _candidates():
        (s_ss, f_ss), (s_z, f_z) = L._law_data(controller, L._key(values), ts, slope)
        h_ss, h_z = L._damping_data(values["damping_filter"], ts)
        for op in ops:
            (ap, bp, cp, _), _, _, pz = L._plant_data(params, op)
            coef = np.array([L.law_coefficients(controller, values, params, op, c, kg)
                             for c in (0, 1)])
            damp = np.array([L.damping_coefficients(values, params, op)] * 2)
            damped = values["damping_gain"] != 0.0
            i, j = op.cylinder, 1 - op.cylinder
            if damped:
                ki, kj = (np.stack([coef[c][0] * s_z, coef[c][1] * f_z + damp[c][1] * h_z,
                                    coef[c][2] * f_z + damp[c][2] * h_z], axis=1)
                          for c in (i, j))
            else:
                ki, kj = (np.stack([coef[c][0] * s_z, coef[c][1] * f_z, coef[c][2] * f_z],
                                   axis=1) for c in (i, j))
            ri, rj = slice(3 * i, 3 * i + 3), slice(3 * j, 3 * j + 3)
            a, c = pz[:, rj, j], pz[:, rj, i]
            y_j = c + a * (np.sum(kj * c, axis=1) / (1.0 - np.sum(kj * a, axis=1)))[:, None]
            y_i = pz[:, ri, i] + pz[:, ri, j] * np.sum(kj * y_j, axis=1)[:, None]
            expected = -np.sum(ki * y_i, axis=1)
            got = L._loop_response(pz, i, coef, s_z, f_z, damp, h_z)
            assert np.array_equal(_bits(got), _bits(expected)), (controller, op.name)
            n = ap.shape[0]
            blocks = [s_ss, f_ss, f_ss] + ([h_ss, h_ss] if damped else [])
            rows = [0, 1, 2, 1, 2][:len(blocks)]
            m = sum(b[0].shape[0] for b in blocks)
            a_cl = np.zeros((n + 2 * m, n + 2 * m))
            a_cl[:n, :n] = ap
            o = n
            for cyl in (0, 1):
                sel, bcol = cp[3 * cyl:3 * cyl + 3], bp[:, [cyl]]
                scales = [*coef[cyl], *damp[cyl][1:]][:len(blocks)]
                for r, (ak, bk, ck, dk), scale in zip(rows, blocks, scales):
                    q = ak.shape[0]
                    a_cl[:n, :n] += scale * dk[0, 0] * bcol @ sel[[r]]
                    a_cl[o:o + q, o:o + q] = ak
                    a_cl[o:o + q, :n] = bk @ sel[[r]]
                    a_cl[:n, o:o + q] = scale * bcol @ ck
                    o += q
            got = L._closed_loop_matrix(ap, bp, cp, *s_ss, *f_ss, coef, *h_ss, damp)
            assert np.array_equal(_bits(got), _bits(a_cl)), (controller, op.name)


def _margins_by_numpy(response, omega):
    """margins_from_response written with np.unwrap and array expressions (the code the
    compiled crossing search replaced)."""
    lm = np.log(np.abs(response))
    ph = np.degrees(np.unwrap(np.angle(response)))
    pm, w_gc = math.inf, math.nan
    crossings = np.nonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))[0]
    if crossings.size:
        i = crossings[0]
        f = lm[i] / (lm[i] - lm[i + 1])
        pm = float(L._wrap180(ph[i] + f * (ph[i + 1] - ph[i]) + 180.0))
        w_gc = float(omega[i] * (omega[i + 1] / omega[i]) ** f)
    q = (ph + 180.0) / 360.0
    gm, w_pc = math.inf, math.nan
    for i in np.nonzero(np.floor(q[:-1]) != np.floor(q[1:]))[0]:
        k = max(np.floor(q[i]), np.floor(q[i + 1]))
        f = (k - q[i]) / (q[i + 1] - q[i])
        db = abs(float(lm[i] + f * (lm[i + 1] - lm[i]))) * 20.0 / math.log(10.0)
        if db < gm:
            gm, w_pc = db, float(omega[i] * (omega[i + 1] / omega[i]) ** f)
    last = response[-1]
    if abs(last.imag) <= 1e-9 * abs(last) and last.real < 0.0:
        db = abs(20.0 * math.log10(-last.real))
        if db < gm:
            gm, w_pc = db, float(omega[-1])
    return pm, gm, w_gc, w_pc


def test_the_compiled_crossing_search_is_the_numpy_one_bit_for_bit(ops):
    """margins_from_response equals its np.unwrap version bit for bit: on the tuning's loops
    and on random loops with many crossings and real negative responses (phase on the
    -180 deg boundary)."""
    params = Params()
    ts = params.simulation.sample_time
    omega, z = L._frequency_points(ts)
    responses = []
    for controller, values, slope, kg in _candidates():
        law = L._law_data(controller, L._key(values), ts, slope)[1]
        for op in ops[::3]:
            coef = np.array([L.law_coefficients(controller, values, params, op, c, kg)
                             for c in (0, 1)])
            damp = np.array([L.damping_coefficients(values, params, op)] * 2)
            h_z = L._damping_data(values["damping_filter"], ts)[1]
            responses.append(L._loop_response(L._plant_data(params, op)[3], op.cylinder,
                                              coef, *law, damp, h_z))
    rng = np.random.default_rng(0)
    for n in range(300):
        poles = rng.uniform(0.3, 0.999, 4) * np.exp(1j * rng.uniform(0.0, 3.1, 4))
        zeros = rng.uniform(0.1, 1.2, 3) * np.exp(1j * rng.uniform(0.0, 3.1, 3))
        r = (10.0 ** rng.uniform(-3, 2) * np.prod([z - q for q in zeros], axis=0)
             / np.prod([(z - p) * (z - np.conj(p)) for p in poles], axis=0)
             * z ** -float(rng.integers(0, 6)))
        responses.append(-np.abs(r) + 0j if n % 7 == 0 else r)
    for r in responses:
        got, expected = L.margins_from_response(r, omega), _margins_by_numpy(r, omega)
        assert [float(v).hex() for v in got] == [float(v).hex() for v in expected]


def test_cached_law_responses_are_keyed_by_content():
    """The law's responses come back equal after every cache is emptied, a new table with
    the same content finds the same entry, and a changed pressure filter changes F alone."""
    ts = Params().simulation.sample_time
    values = dict(PAPER["asmc"])
    (s_ss, f_ss), (s_z, f_z) = L._law_data("asmc", L._key(values), ts, 5.0)
    assert L._law_data("asmc", L._key(dict(values)), ts, 5.0)[1][0] is s_z
    for cache in (L._law_data, L._filter_data, L._law_parts, L._slope_free_parts,
                  L._frequency_points):
        cache.cache_clear()
    (s_ss2, f_ss2), (s_z2, f_z2) = L._law_data("asmc", L._key(values), ts, 5.0)
    assert np.array_equal(_bits(s_z2), _bits(s_z)) and np.array_equal(_bits(f_z2), _bits(f_z))
    assert all(np.array_equal(a, b) for a, b in zip(s_ss + f_ss, s_ss2 + f_ss2))
    slower = L._law_data("asmc", L._key({**values, "pressure_filter": 0.4}), ts, 5.0)[1]
    assert np.array_equal(slower[0], s_z) and not np.allclose(slower[1], f_z)
