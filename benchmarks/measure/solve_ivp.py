"""``speedup_vs_solve_ivp`` and the accuracy figures: the compiled loop (dopri5, the default,
and fixed RK4) against SciPy RK45 (rtol 1e-6) and a Radau reference (rtol 1e-9), noise off."""

from __future__ import annotations

import numpy as np

from dtaas import load_scenario, simulate
from dtaas.plant.layout import N_STATE
from dtaas.reference import solve_ivp_loop

from .common import CONTROLLER, SCENARIO, Settings, clock, quiet, shortened


def _comparison(settings: Settings) -> dict:
    """Timings [s] and largest rod-position distance from Radau [m] of each integrator."""
    p = quiet(settings.params)
    p_rk4 = p.replace(simulation={"integrator": "rk4"})
    sc = shortened(SCENARIO, 2.0 if settings.quick else None)
    repeat = settings.repeat
    simulate(sc, CONTROLLER, params=p)
    simulate(sc, CONTROLLER, params=p_rk4)
    t_dopri5, res = clock(simulate, sc, CONTROLLER, params=p, repeat=repeat)
    t_rk4, res_rk4 = clock(simulate, sc, CONTROLLER, params=p_rk4, repeat=repeat)
    t_rk45, rk45 = clock(solve_ivp_loop, sc, CONTROLLER, params=p, method="RK45", rtol=1e-6)
    t_radau, radau = clock(solve_ivp_loop, sc, CONTROLLER, params=p, method="Radau",
                           rtol=1e-9)
    x_radau = radau["y"][:, [0, N_STATE // 2]]
    scale = load_scenario(SCENARIO).duration / sc.duration
    return {"simulated_s": sc.duration, "extrapolated": scale != 1.0, "scale": scale,
            "dopri5": {**t_dopri5, "max_position_error_m":
                       float(np.max(np.abs(res.x - x_radau))),
                       "evaluations_per_sample": res.integration.evaluations / len(res.t)},
            "rk4": {**t_rk4, "max_position_error_m":
                    float(np.max(np.abs(res_rk4.x - x_radau)))},
            "rk45": {**t_rk45, "max_position_error_m":
                     float(np.max(np.abs(rk45["y"][:, [0, N_STATE // 2]] - x_radau)))},
            "radau": t_radau}


def measure(settings: Settings) -> dict:
    """The comparison over the full 25 s (2 s with ``quick``, times scaled to 25 s)."""
    ig = _comparison(settings)
    dopri5, rk4, rk45, scale = ig["dopri5"], ig["rk4"], ig["rk45"], ig["scale"]
    return {"results": {
        # like for like: both loops on the noise-free plant of the accuracy comparison
        "solve_ivp_s": rk45["wall_s"] * scale, "solve_ivp_cpu_s": rk45["cpu_s"] * scale,
        "solve_ivp_extrapolated": ig["extrapolated"],
        "speedup_vs_solve_ivp": rk45["wall_s"] / dopri5["wall_s"],
        "speedup_vs_solve_ivp_cpu": rk45["cpu_s"] / dopri5["cpu_s"],
        "rk4_s": rk4["wall_s"] * scale, "radau_s": ig["radau"]["wall_s"] * scale,
        "accuracy_simulated_s": ig["simulated_s"],
        "compiled_max_position_error_m": dopri5["max_position_error_m"],
        "evaluations_per_sample": dopri5["evaluations_per_sample"],
        "rk4_max_position_error_m": rk4["max_position_error_m"],
        "solve_ivp_max_position_error_m": rk45["max_position_error_m"]},
        "details": {"integrators": ig}}
