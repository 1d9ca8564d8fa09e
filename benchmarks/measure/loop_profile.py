"""``controller_update_compiled_us`` and the ``profile``: where the time of one run goes,
from compiled replays of each part of the loop (they reproduce the loop bit for bit)."""

from __future__ import annotations

import math

import numpy as np

from dtaas import load_scenario, simulate
from dtaas.control.design import pack_design
from dtaas.control.gains import load_gains
from dtaas.control.kernel import controller_step
from dtaas.control.layout import KINDS, N_STATE as N_CSTATE
from dtaas.metrics import result_metrics
from dtaas.plant.integrate import INTEGRATORS, N_STATS, N_WORK, absolute_tolerances, advance
from dtaas.plant.layout import N_STATE
from dtaas.simulate import prepare, run_prepared, same_disturbances

from .common import CONTROLLER, SCENARIO, Settings, clock


def _replay_kernels():
    """Compiled replays of the controllers, the plant and libm's functions."""
    from numba import njit

    @njit(cache=False)
    def controllers(kind, g, d, meas, x_ref, v_ref, ts, out):
        st = np.zeros((2, N_CSTATE))
        for kk in range(meas.shape[0]):
            for i in range(2):
                out[kk, i] = controller_step(kind, st[i], g[i], d[i], meas[kk, i, 0],
                                             meas[kk, i, 1], meas[kk, i, 2], x_ref[kk, i],
                                             v_ref[kk, i], ts)

    @njit(cache=False)
    def plant(method, y0, u, dist, k, ts, n_sub, rtol, atol, out, stats):
        y = y0.copy()
        work = np.empty((N_WORK, N_STATE))
        step = np.array([ts])
        for kk in range(u.shape[0]):
            out[kk] = y
            advance(method, y, u[kk], dist[kk], k, ts, n_sub, rtol, atol, step, work, stats,
                    kk > 0 and same_disturbances(dist[kk], dist[kk - 1]))

    @njit(cache=False)
    def libm(n, x0):
        s = 0.0
        for i in range(n):
            x = x0 + i * 1e-9
            s += math.exp(-x) + math.tanh(x) + math.sqrt(x)
        return s

    return controllers, plant, libm


def _profile(settings: Settings) -> dict:
    """CPU time [s] of the loop and of each replayed part, and their shares."""
    params, repeat = settings.params, settings.repeat
    controllers, plant, libm = _replay_kernels()
    sc = load_scenario(SCENARIO)
    inputs = prepare(sc, params)
    g = load_gains("paper").vector(CONTROLLER, params)
    d = pack_design(params)
    G, D = np.stack([g, g]), np.stack([d, d])
    kind = KINDS[CONTROLLER]
    y, u, meas, _, cost = run_prepared(inputs, kind, G, D, params)
    sim_settings = params.simulation
    n, sub, ts = len(inputs.t), sim_settings.substeps, sim_settings.sample_time
    method, atol = INTEGRATORS[sim_settings.integrator], absolute_tolerances()
    loop, _ = clock(run_prepared, inputs, kind, G, D, params, repeat=repeat)
    u_out = np.empty((n, 2))
    controllers(kind, G, D, meas, inputs.x_ref, inputs.v_ref, ts, u_out)          # compile
    t_ctrl, _ = clock(controllers, kind, G, D, meas, inputs.x_ref, inputs.v_ref, ts, u_out,
                      repeat=repeat)
    same_u = bool(np.array_equal(u_out[:-1], u[1:]))           # the replay is the loop's law
    y_out = np.empty_like(y)
    stats = np.zeros(N_STATS, dtype=np.int64)
    replay = (method, inputs.y0, u, inputs.dist, inputs.k, ts, sub, sim_settings.rtol, atol,
              y_out, stats)
    plant(*replay)
    same_y = bool(np.array_equal(y_out, y)) and int(stats[0]) == cost.evaluations
    t_plant, _ = clock(plant, *replay, repeat=repeat)
    libm(10, 0.5)
    n_libm = 2_000_000
    t_libm, _ = clock(libm, n_libm, 0.5, repeat=3)
    sim, _ = clock(simulate, sc, CONTROLLER, params=params, repeat=repeat)
    result = simulate(sc, CONTROLLER, params=params)
    t_metrics, _ = clock(result_metrics, result, repeat=repeat)
    t_prepare, _ = clock(prepare, sc, params, repeat=repeat)
    cpu = lambda t: t["cpu_s"]                                   # noqa: E731
    other = cpu(loop) - cpu(t_plant) - cpu(t_ctrl)
    rhs_calls = cost.evaluations
    return {
        "samples": n, "integrator": sim_settings.integrator, "rtol": sim_settings.rtol,
        "rhs_calls": rhs_calls,
        "steps": cost.accepted, "rejected_steps": cost.rejected,
        "loop": loop, "plant_replay": t_plant, "controller_replay": t_ctrl,
        "replays_match_the_loop": same_u and same_y,
        "fraction_plant": cpu(t_plant) / cpu(loop),
        "fraction_controller": cpu(t_ctrl) / cpu(loop),
        "fraction_sensors_and_loop": other / cpu(loop),
        "rhs_ns": cpu(t_plant) / rhs_calls * 1e9,
        "controller_update_ns": cpu(t_ctrl) / (2 * n) * 1e9,
        "libm_exp_tanh_sqrt_ns": cpu(t_libm) / n_libm * 1e9,
        "simulate": sim, "prepare": t_prepare, "metrics": t_metrics,
        "python_overhead_s": cpu(sim) - cpu(loop),
    }


def measure(settings: Settings) -> dict:
    """The profile of one 25 s run; the compiled controller update [us] is its replay's CPU
    time per update."""
    p = _profile(settings)
    us = p["controller_update_ns"] / 1e3
    return {"results": {"controller_update_compiled_us": us,
                        "controller_update_us": {"compiled": us}},
            "details": {"profile": p}}
