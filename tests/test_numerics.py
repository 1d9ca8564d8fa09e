"""Numerical health of the plant integration: RK4 substeps against SciPy Radau, convergence
order, the finite-difference Jacobian helper, and bit-for-bit determinism."""

from __future__ import annotations

import numpy as np
import pytest

import dtaas
from dtaas.params import Params
from dtaas.plant.analysis import finite_difference_jacobian
from dtaas.plant.equilibrium import equilibrium_state
from dtaas.plant.layout import (K_L, K_PRELIEF, K_RELIEF_W, K_VST, K_WV, K_ZV, N_CYL_STATE,
                                N_STATE, P1, P2, V, X, XV, XVD, pack)
from dtaas.plant.model import rk4_steps, zero_disturbance
from dtaas.reference import solve_ivp_loop

# --- 5. RK4 substeps against Radau -----------------------------------------------------------

RADAU_CASES = [("step", "asmc"), ("step-large", "asmc"), ("sine", "asmc"), ("target", "asmc"),
               ("step", "pid")]


@pytest.mark.parametrize("scenario,controller", RADAU_CASES)
def test_rk4_substeps_match_radau(clean_params, scenario, controller):
    """Closed loop, first 1.5 s (the steps happen at 1 s), noise and quantisation off: the
    default RK4 substeps stay within 1e-7 m of ``solve_ivp`` Radau at rtol 1e-9 (model.md
    sec. 2 expects about 1e-9 m), and within 1e-5 ps of its pressures (a fortieth of the
    pressure sensor's 6 kPa resolution). Same controller, sensors and held commands in both."""
    params = clean_params
    sc = dtaas.load_scenario(scenario)
    ref = solve_ivp_loop(sc, controller, params=params, duration=1.5)
    res = dtaas.simulate(sc, controller, params=params)
    n = len(ref["t"])
    assert n == 1500
    np.testing.assert_array_equal(res.t[:n], ref["t"])
    ry = ref["y"]
    assert np.abs(res.x[:n] - ry[:, [X, N_CYL_STATE + X]]).max() <= 1e-7
    dp = max(np.abs(res.p1[:n] - ry[:, [P1, N_CYL_STATE + P1]]).max(),
             np.abs(res.p2[:n] - ry[:, [P2, N_CYL_STATE + P2]]).max())
    assert dp <= 1e-5 * params.supply.supply_pressure
    assert np.abs(res.x[:n] - res.x[0]).max() > 1e-3      # the rods did move in the window


@pytest.mark.slow
@pytest.mark.parametrize("scenario,duration", [("step-disturbance", 10.5),
                                               ("target-disturbance", 15.6)])
def test_rk4_substeps_match_radau_through_disturbances(clean_params, scenario, duration):
    """As above, through the disturbance windows (valve null shift at 8-10 s; cap-side leak at
    14-15.5 s), 10-16 s of closed loop."""
    sc = dtaas.load_scenario(scenario)
    ref = solve_ivp_loop(sc, "asmc", params=clean_params, duration=duration)
    res = dtaas.simulate(sc, "asmc", params=clean_params)
    n = len(ref["t"])
    ry = ref["y"]
    assert np.abs(res.x[:n] - ry[:, [X, N_CYL_STATE + X]]).max() <= 1e-7
    dp = max(np.abs(res.p1[:n] - ry[:, [P1, N_CYL_STATE + P1]]).max(),
             np.abs(res.p2[:n] - ry[:, [P2, N_CYL_STATE + P2]]).max())
    assert dp <= 1e-5 * clean_params.supply.supply_pressure


# --- 6. convergence order ---------------------------------------------------------------------

def test_rk4_convergence_order():
    """Open loop, held commands (front extending, rear retracting), started off equilibrium
    with the spools moving, over 40 ms: the final-state error against a 1/4096 step reference
    falls as h^4. Fitted slope of log(error) against log(h) over h = T/32 .. T/256 must be
    4 +/- 0.2. The window is free of switches: the spool openings keep their sign and stay
    below full, the rods keep their direction (friction's tanh saturated) and stay off the end
    stops, pressures stay far from the relief setting and the cavitation floor."""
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
    duration = 0.04

    def run(n, record=False):
        y = y0.copy()
        path = []
        for _ in range(n // 64 if record else 1):
            rk4_steps(y, u, dist, k, duration / n, 64 if record else n, work)
            path.append(y.copy())
        return y, np.array(path)

    ref, path = run(4096, record=True)
    # the switch-free regime, checked along the reference trajectory
    for i, sign in ((0, 1.0), (1, -1.0)):
        o = i * N_CYL_STATE
        assert np.all(sign * path[:, o + XV] > 0.05) and np.all(np.abs(path[:, o + XV]) < 1.0)
        assert np.all(sign * path[:, o + V] > 5.0 * k[K_VST])
        assert np.all((path[:, o + X] > 0.0) & (path[:, o + X] < k[K_L]))
        p = path[:, [o + P1, o + P2]]
        assert np.all(p > 1.0e6) and np.all(p < k[K_PRELIEF] - 20.0 * k[K_RELIEF_W])
    scale = np.array([1.0, 1.0, 1e7, 1e7, 1.0, 1e2] * 2)
    steps = np.array([32, 64, 128, 256])
    errors = np.array([np.max(np.abs(run(n)[0] - ref) / scale) for n in steps])
    assert np.all(errors > 1e3 * np.finfo(float).eps)       # above round-off
    slope = np.polyfit(np.log(duration / steps), np.log(errors), 1)[0]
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
