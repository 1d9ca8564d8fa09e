"""``single_run_s``: one warm ``simulate()`` call of the 25 s run, and the kernel alone."""

from __future__ import annotations

import numpy as np

from dtaas import load_scenario, simulate
from dtaas.control.design import pack_design
from dtaas.control.gains import load_gains
from dtaas.control.layout import KINDS
from dtaas.simulate import prepare, run_prepared

from .common import CONTROLLER, SCENARIO, Settings, clock


def timed_simulate(settings: Settings) -> dict:
    """Median wall and CPU time [s] of ``simulate()`` on the benchmark run, compiled and
    warm."""
    sc = load_scenario(SCENARIO)
    simulate(sc, CONTROLLER, params=settings.params)          # warm: compiled and loaded
    t, _ = clock(simulate, sc, CONTROLLER, params=settings.params, repeat=settings.repeat)
    return t


def measure(settings: Settings) -> dict:
    """``simulate()`` and the compiled kernel (``run_prepared``) alone, medians [s]."""
    params = settings.params
    t = timed_simulate(settings)
    inputs = prepare(load_scenario(SCENARIO), params)
    g = load_gains("paper").vector(CONTROLLER, params)
    d = pack_design(params)
    kt, _ = clock(run_prepared, inputs, KINDS[CONTROLLER], np.stack([g, g]), np.stack([d, d]),
                  params, repeat=settings.repeat)
    return {"results": {"single_run_s": t["wall_s"], "single_run_cpu_s": t["cpu_s"],
                        "single_run_kernel_s": kt["wall_s"],
                        "single_run_kernel_cpu_s": kt["cpu_s"]},
            "details": {"single_run": {"simulate": t, "kernel": kt}}}
