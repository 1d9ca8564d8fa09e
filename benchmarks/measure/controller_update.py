"""``controller_update_python_us``: one ASMC update through the Python API
(``Controller.update``), on measurements recorded from a run."""

from __future__ import annotations

from dtaas import simulate
from dtaas.control.controller import Controller, Measurement, Reference

from .common import CONTROLLER, SCENARIO, Settings, clock, shortened


def _updates(settings: Settings, n_updates: int) -> dict:
    """Wall and CPU time of ``n_updates`` updates, median of 3 [s], and per update [us]."""
    params = settings.params
    r = simulate(shortened(SCENARIO, 10.0), CONTROLLER, params=params)
    xs, p1s, p2s = r.x_meas[:, 0], r.p1[:, 0], r.p2[:, 0]
    xr, vr = r.x_ref[:, 0], r.v_ref[:, 0]
    ctrl = Controller(CONTROLLER, params=params)
    ctrl.update(Measurement(float(xs[0]), float(p1s[0]), float(p2s[0])), Reference(float(xr[0])))
    ctrl.reset()
    m = min(n_updates, len(xs))
    rows = [(float(xs[i]), float(p1s[i]), float(p2s[i]), float(xr[i]), float(vr[i]))
            for i in range(m)]

    def run():
        for x, a, b, ref, vel in rows:
            ctrl.update(Measurement(x, a, b), Reference(ref, vel))

    t, _ = clock(run, repeat=3)
    return {**t, "updates": m, "us_per_update": t["wall_s"] / m * 1e6,
            "cpu_us_per_update": t["cpu_s"] / m * 1e6, "nodes_at_end": ctrl.diagnostics.nodes}


def measure(settings: Settings) -> dict:
    """10 000 updates (2000 with ``quick``) [us per update]."""
    api = _updates(settings, 2000 if settings.quick else 10000)
    return {"results": {"controller_update_python_us": api["us_per_update"],
                        "controller_update_python_cpu_us": api["cpu_us_per_update"],
                        "controller_update_us": {"python_api": api["us_per_update"]}},
            "details": {"controller_api": api}}
