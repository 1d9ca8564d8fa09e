"""Numerical health of the plant integration: both integrators against SciPy Radau, on the
nominal and on a stiff plant, RK4's convergence order and dopri5's tolerance proportionality,
integration failure, the finite-difference Jacobian helper, and bit-for-bit determinism."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

import dtaas
from dtaas.control.design import pack_design
from dtaas.control.gains import load_gains
from dtaas.control.layout import KINDS
from dtaas.params import Params
from dtaas.plant.analysis import finite_difference_jacobian
from dtaas.plant.equilibrium import equilibrium_state
from dtaas.plant.layout import (K_L, K_PRELIEF, K_RELIEF_W, K_VST, K_WV, K_ZV, N_CYL_STATE,
                                N_STATE, P1, P2, V, X, XV, XVD, pack)
from dtaas.errors import SimulationError
from dtaas.plant.integrate import N_WORK, absolute_tolerances, dopri5_sample, rk4_steps
from dtaas.plant.model import zero_disturbance
from dtaas.reference import solve_ivp_loop
from dtaas.simulate import prepare, run_prepared

# --- 5. the integrators against Radau ---------------------------------------------------------

# every built-in scenario over its first 1.6 s (the steps and moves start at 1 s); in the
# disturbance scenarios the disturbances are moved to 1.1-1.5 s (radau_scenario)
RADAU_CASES = [(name, "asmc") for name in dtaas.builtin_names()] + [("step", "pid")]
RADAU_DURATION = 1.6    # s
# tolerances: 1.6-2.9 x the largest error measured over RADAU_CASES on 2026-12-24 (dopri5
# 6.2e-9 m, 20.8 Pa; RK4 5.7e-9 m, 38 Pa), the 1e-8 m the README states for dopri5
RADAU_TOLERANCE = {"dopri5": (1.0e-8, 60.0), "rk4": (1.0e-8, 100.0)}   # m, Pa
INTEGRATORS = ("dopri5", "rk4")
QUIET = {"noise": False, "quantisation": False}
# the stiff corner of the Monte Carlo ranges of docs/model.md sec. 13, all at once
STIFF = {"fluid": {"bulk_modulus": 1.7e9},
         "cylinder": {"dead_volume_cap": 1.0e-4, "dead_volume_rod": 1.0e-4},
         "platform": {"mass": 1500.0}, "valve": {"spool_frequency": 60.0},
         "supply": {"supply_pressure": 21.0e6, "relief_pressure": 23.0e6}}


def _stiff_params() -> Params:
    p = Params()
    return p.replace(sensors=QUIET, valve={**STIFF["valve"], "port_area": 2 * p.valve.port_area},
                     **{g: v for g, v in STIFF.items() if g != "valve"})


def radau_scenario(name: str):
    """The built-in scenario ``name``; its disturbances, if any, moved to start at 1.1 s (and
    the pulses to last 0.3 s) so that a short run crosses each of their edges."""
    sc = dtaas.load_scenario(name)
    moved = tuple({**d, "start": 1.1 + 0.05 * j,
                   **({"stop": 1.4 + 0.05 * j} if "stop" in d else {})}
                  for j, d in enumerate(sc.disturbances))
    return dataclasses.replace(sc, disturbances=moved)


@functools.lru_cache(maxsize=None)
def _radau(scenario: str, controller: str, duration: float, stiff: bool = False,
           moved: bool = True) -> dict:
    """Radau's run of the built-in ``scenario`` (``moved``: :func:`radau_scenario`)."""
    params = _stiff_params() if stiff else Params().replace(sensors=QUIET)
    sc = radau_scenario(scenario) if moved else dtaas.load_scenario(scenario)
    return solve_ivp_loop(sc, controller, params=params, duration=duration)


def _max_errors(res, ref) -> tuple[float, float]:
    """Largest position [m] and pressure [Pa] differences over the reference's samples."""
    n, ry = len(ref["t"]), ref["y"]
    np.testing.assert_array_equal(res.t[:n], ref["t"])
    dx = np.abs(res.x[:n] - ry[:, [X, N_CYL_STATE + X]]).max()
    dp = max(np.abs(res.p1[:n] - ry[:, [P1, N_CYL_STATE + P1]]).max(),
             np.abs(res.p2[:n] - ry[:, [P2, N_CYL_STATE + P2]]).max())
    return float(dx), float(dp)


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("scenario,controller", RADAU_CASES)
def test_integrators_match_radau(clean_params, scenario, controller, integrator):
    """Closed loop, first 1.6 s of every built-in scenario (disturbances moved into it), noise
    and quantisation off: both integrators at their defaults (dopri5 rtol 1e-7; RK4 5
    substeps) stay within 1e-8 m and 60 / 100 Pa of ``solve_ivp`` Radau at rtol 1e-9
    (README, docs/performance.md). Same controller, sensors and held commands in both."""
    params = clean_params.replace(simulation={"integrator": integrator})
    ref = _radau(scenario, controller, RADAU_DURATION)
    res = dtaas.simulate(radau_scenario(scenario), controller, params=params)
    assert len(ref["t"]) == round(RADAU_DURATION / params.simulation.sample_time)
    dx, dp = _max_errors(res, ref)
    tol_x, tol_p = RADAU_TOLERANCE[integrator]
    assert dx <= tol_x and dp <= tol_p, (dx, dp)
    assert np.abs(res.x[:len(ref["t"])] - res.x[0]).max() > 1e-3   # the rods did move


@pytest.mark.slow
@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("scenario,duration", [("step-disturbance", 10.5),
                                               ("target-disturbance", 15.6)])
def test_integrators_match_radau_through_disturbances(clean_params, scenario, duration,
                                                      integrator):
    """As above, through the disturbance windows (valve null shift at 8-10 s; cap-side leak at
    14-15.5 s), 10-16 s of closed loop."""
    params = clean_params.replace(simulation={"integrator": integrator})
    res = dtaas.simulate(dtaas.load_scenario(scenario), "asmc", params=params)
    dx, dp = _max_errors(res, _radau(scenario, "asmc", duration, moved=False))
    assert dx <= 1e-7
    assert dp <= 1e-5 * clean_params.supply.supply_pressure


def test_dopri5_adapts_to_a_stiff_plant():
    """At the stiff corner of the Monte Carlo ranges (1.7 GPa oil, 0.1 L dead volumes, 1500 kg,
    60 Hz spool, double rated flow, 21 MPa) the default dopri5 stays within 1e-7 m of Radau
    on the first 1.5 s of ``step`` by taking more steps than on the nominal plant; there the
    fixed 5 RK4 substeps fall outside that bound (4e-7 m)."""
    sc = dtaas.load_scenario("step")
    ref = _radau("step", "asmc", 1.5, stiff=True)
    stiff = _stiff_params()
    adaptive = dtaas.simulate(sc, "asmc", params=stiff)
    fixed = dtaas.simulate(sc, "asmc", params=stiff.replace(simulation={"integrator": "rk4"}))
    nominal = dtaas.simulate(sc, "asmc", params=Params().replace(sensors=QUIET))
    assert _max_errors(adaptive, ref)[0] <= 1e-7
    assert _max_errors(fixed, ref)[0] > 2e-7
    per_sample = lambda r: r.integration.evaluations / len(r.t)   # noqa: E731
    assert per_sample(adaptive) > per_sample(nominal)
    assert adaptive.integration.accepted > nominal.integration.accepted
    assert adaptive.integration.rejected > nominal.integration.rejected
    assert per_sample(nominal) < 7.0         # about one 6-evaluation step per sample


def test_dopri5_tolerance_proportionality(open_loop_window):
    """Open loop over one 40 ms interval (a sample far longer than the steps, so the step-size
    control alone decides): the error against a fine RK4 reference stays below ``rtol`` and
    falls more than 100 times from rtol 1e-5 to 1e-8, with ever more steps."""
    y0, u, dist, k, ref, scale = open_loop_window
    work = np.empty((N_WORK, N_STATE))
    errors, steps = [], []
    for rtol in (1e-5, 1e-6, 1e-7, 1e-8):
        y, step, stats = y0.copy(), np.array([0.04]), np.zeros(3, dtype=np.int64)
        assert dopri5_sample(y, u, dist, k, 0.04, rtol, absolute_tolerances(), step, work,
                             stats, False)
        errors.append(float(np.max(np.abs(y - ref) / scale)))
        steps.append(int(stats[1]))
        assert errors[-1] <= rtol
    assert errors[-1] < errors[0] / 100.0
    assert steps == sorted(steps) and steps[-1] > 2 * steps[0]


def test_integration_failure_is_a_clear_error():
    """A plant state that turns non-finite stops the run with a SimulationError naming the
    time, instead of NaN states and commands; both integrators."""
    params = Params()
    sc = dataclasses.replace(dtaas.load_scenario("step"), duration=0.05)
    inputs = prepare(sc, params)
    y0 = inputs.y0.copy()
    y0[P1] = np.nan
    bad = dataclasses.replace(inputs, y0=y0)
    g = load_gains("paper").vector("asmc", params)
    d = pack_design(params)
    for integrator in INTEGRATORS:
        p = params.replace(simulation={"integrator": integrator})
        with pytest.raises(SimulationError, match=r"past t = 0\.0000 s \(" + integrator):
            run_prepared(bad, KINDS["asmc"], np.stack([g, g]), np.stack([d, d]), p)


# --- 6. convergence order ---------------------------------------------------------------------

WINDOW_S = 0.04


@pytest.fixture(scope="module")
def open_loop_window():
    """Open loop, held commands (front extending, rear retracting), started off equilibrium
    with the spools moving, over 40 ms: ``(y0, u, dist, k, reference, scale)`` with the final
    state of 4096 RK4 steps as the reference and per-state error scales. The window is free
    of switches: the spool openings keep their sign and stay below full, the rods keep their
    direction (friction's tanh saturated) and stay off the end stops, pressures stay far from
    the relief setting and the cavitation floor (checked along the reference trajectory)."""
    params = Params()
    k = pack(params)
    v = params.valve
    u = np.array([v.deadzone_upper + 0.4 / v.slope_upper, v.deadzone_lower - 0.3 / v.slope_lower])
    dist = zero_disturbance()
    work = np.empty((5, N_STATE))
    y0 = equilibrium_state(params, 0.3, 0.5)
    rk4_steps(y0, u, dist, k, 1e-4, 3000, work)             # 0.3 s: both rods under way
    y0[XV], y0[XVD] = 0.25, 20.0                            # spools off their references
    y0[N_CYL_STATE + XV], y0[N_CYL_STATE + XVD] = -0.2, -15.0
    y, path = y0.copy(), []
    for _ in range(4096 // 64):
        rk4_steps(y, u, dist, k, WINDOW_S / 4096, 64, work)
        path.append(y.copy())
    path = np.array(path)
    for i, sign in ((0, 1.0), (1, -1.0)):
        o = i * N_CYL_STATE
        assert np.all(sign * path[:, o + XV] > 0.05) and np.all(np.abs(path[:, o + XV]) < 1.0)
        assert np.all(sign * path[:, o + V] > 5.0 * k[K_VST])
        assert np.all((path[:, o + X] > 0.0) & (path[:, o + X] < k[K_L]))
        p = path[:, [o + P1, o + P2]]
        assert np.all(p > 1.0e6) and np.all(p < k[K_PRELIEF] - 20.0 * k[K_RELIEF_W])
    scale = np.array([1.0, 1.0, 1e7, 1e7, 1.0, 1e2] * 2)
    return y0, u, dist, k, y, scale


def test_rk4_convergence_order(open_loop_window):
    """Over the open-loop window the final-state error against the 1/4096 step reference falls
    as h^4: the fitted slope of log(error) against log(h) over h = T/32 .. T/256 is 4 +/- 0.2."""
    y0, u, dist, k, ref, scale = open_loop_window
    work = np.empty((5, N_STATE))

    def run(n):
        y = y0.copy()
        rk4_steps(y, u, dist, k, WINDOW_S / n, n, work)
        return y

    steps = np.array([32, 64, 128, 256])
    errors = np.array([np.max(np.abs(run(n) - ref) / scale) for n in steps])
    assert np.all(errors > 1e3 * np.finfo(float).eps)       # above round-off
    slope = np.polyfit(np.log(WINDOW_S / steps), np.log(errors), 1)[0]
    assert slope == pytest.approx(4.0, abs=0.2)


def test_finite_difference_jacobian_linear_entries():
    """The helper reproduces the exactly linear entries of the model: dx/dt = v and the spool's
    second-order dynamics ``d2xv/dt2 = wv^2 (xv_ref - xv) - 2 zeta wv dxv/dt``."""
    params = Params()
    k = pack(params)
    y = equilibrium_state(params, 0.3, 0.5)
    y[V] = 0.05
    jac = finite_difference_jacobian(y, np.array([4.0, -3.0]), zero_disturbance(), k)
    for i in range(2):
        o = i * N_CYL_STATE
        assert jac[o + X, o + V] == pytest.approx(1.0, rel=1e-9)
        assert jac[o + XV, o + XVD] == pytest.approx(1.0, rel=1e-9)
        assert jac[o + XVD, o + XV] == pytest.approx(-k[K_WV] ** 2, rel=1e-7)
        assert jac[o + XVD, o + XVD] == pytest.approx(-2.0 * k[K_ZV] * k[K_WV], rel=1e-7)
        assert jac[o + XV, o + P1] == 0.0 and jac[o + X, o + P2] == 0.0


# --- 10. determinism --------------------------------------------------------------------------

RESULT_ARRAYS = ("t", "x", "v", "p1", "p2", "spool", "u", "x_meas", "x_ref", "v_ref", "surface",
                 "disturbance_estimate", "nodes", "fault", "disturbance")


@pytest.mark.parametrize("controller", ["asmc", "pid"])
def test_same_seed_is_bit_identical(controller):
    """Two runs with noise on and the same seed agree bit for bit in every array."""
    sc = dtaas.load_scenario("step-disturbance")
    a = dtaas.simulate(sc, controller, seed=11)
    b = dtaas.simulate(sc, controller, seed=11)
    for name in RESULT_ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.seed == b.seed == 11


def test_different_seeds_differ():
    """Another seed draws other sensor noise: measurements and, through the loop, the states
    differ; the reference and the disturbances do not."""
    sc = dtaas.load_scenario("step")
    a = dtaas.simulate(sc, "asmc", seed=1)
    b = dtaas.simulate(sc, "asmc", seed=2)
    assert not np.array_equal(a.x_meas, b.x_meas)
    assert not np.array_equal(a.x, b.x)
    assert not np.array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.x_ref, b.x_ref)
    np.testing.assert_array_equal(a.disturbance, b.disturbance)


def test_seed_from_params_matches_seed_argument():
    """``params.simulation.seed`` and the ``seed`` argument are the same knob."""
    sc = dtaas.load_scenario("step")
    a = dtaas.simulate(sc, "smc", params=Params().replace(simulation={"seed": 5}))
    b = dtaas.simulate(sc, "smc", seed=5)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.x_meas, b.x_meas)
