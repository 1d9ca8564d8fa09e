"""Reference closed loop with SciPy ``solve_ivp`` in place of the compiled integrators.

The same sensors, controllers (compiled laws) and held commands as :mod:`dtaas.simulate`,
but the plant is integrated by ``solve_ivp`` over each sample, restarted at every sample
(the command is discontinuous there). With ``Radau`` at tight tolerance it is the accuracy
oracle of :mod:`dtaas.plant.integrate`; with ``RK45`` it is the speed baseline of
docs/performance.md.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from .control.design import pack_design
from .control.gains import GainSet, load_gains
from .control.kernel import controller_step
from .control.layout import KINDS, N_STATE as N_CSTATE
from .params import Params
from .plant.integrate import absolute_tolerances
from .plant.layout import N_STATE
from .plant.model import rhs_python
from .plant.sensors import measure_cylinders
from .scenario import Scenario
from .simulate import prepare


def solve_ivp_loop(scenario: Scenario, controller: str = "asmc", *,
                   params: Params | None = None, gains: GainSet | str = "paper",
                   method: str = "Radau", rtol: float = 1e-9, atol: np.ndarray | None = None,
                   seed: int | None = None, duration: float | None = None) -> dict:
    """Closed loop with ``solve_ivp`` restarted at every sample.

    Returns arrays ``t`` (N,), ``y`` (N, 12) the state at each sample, ``u`` (N, 2) the
    applied commands. ``duration`` [s] shortens the scenario (for tests).
    """
    params = params or Params()
    gains = load_gains(gains) if isinstance(gains, str) else gains
    inputs = prepare(scenario, params, seed)
    ts = params.simulation.sample_time
    n = len(inputs.t) if duration is None else min(len(inputs.t), int(round(duration / ts)))
    g = gains.vector(controller, params)
    d = pack_design(params)
    kind = KINDS[controller]
    atol = absolute_tolerances(reference=True) if atol is None else atol
    st = np.zeros((2, N_CSTATE))
    y = inputs.y0.copy()
    out_y = np.empty((n, N_STATE))
    out_u = np.empty((n, 2))
    held = np.zeros(2)
    new = np.zeros(2)
    delay = params.sensors.computation_delay
    meas = np.zeros((2, 3))
    for k in range(n):
        measure_cylinders(y, inputs.noise_x[k], inputs.noise_p[k], inputs.dist[k], inputs.sn,
                          meas)
        for i in range(2):
            new[i] = controller_step(kind, st[i], g, d, meas[i, 0], meas[i, 1], meas[i, 2],
                                     inputs.x_ref[k, i], inputs.v_ref[k, i], ts)
        if not delay:
            held[:] = new
        out_y[k] = y
        out_u[k] = held
        sol = solve_ivp(rhs_python, (k * ts, (k + 1) * ts), y, method=method, rtol=rtol,
                        atol=atol, args=(held.copy(), inputs.dist[k], inputs.k))
        if not sol.success:
            raise RuntimeError(f"solve_ivp ({method}) failed at t = {k * ts:g} s: "
                               f"{sol.message}")
        y = sol.y[:, -1].copy()
        if delay:
            held[:] = new
    return {"t": inputs.t[:n], "y": out_y, "u": out_u}
