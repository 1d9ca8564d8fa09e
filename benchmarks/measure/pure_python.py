"""``pure_python_s`` and ``speedup_vs_python``: the run as plain Python (NUMBA_DISABLE_JIT=1)
in a fresh process, against the compiled run timed here as well."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from dtaas import load_scenario

from .common import CONTROLLER, SCENARIO, Settings
from .single_run import timed_simulate

_PYTHON_RUN = """
import json, sys, time, dataclasses
import numba, dtaas
from dtaas.simulate import closed_loop
assert numba.config.DISABLE_JIT and not hasattr(closed_loop, "signatures"), "numba is on"
sc = dtaas.load_scenario(sys.argv[1])
duration = float(sys.argv[3])
if duration < sc.duration:
    sc = dataclasses.replace(sc, duration=duration)
w0, c0 = time.perf_counter(), time.process_time()
dtaas.simulate(sc, sys.argv[2])
print(json.dumps({"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0,
                  "simulated_s": sc.duration}))
"""


def _python_run(duration: float) -> dict:
    """Wall and CPU time [s] of the run as plain Python, scaled to the full scenario."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, "-c", _PYTHON_RUN, SCENARIO, CONTROLLER,
                           str(duration)], env=env, capture_output=True, text=True, check=True)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    scale = load_scenario(SCENARIO).duration / out["simulated_s"]
    return {"measured": out, "extrapolated": scale != 1.0, "scale": scale,
            "wall_s": out["wall_s"] * scale, "cpu_s": out["cpu_s"] * scale}


def measure(settings: Settings) -> dict:
    """One plain-Python run (2 s of it with ``quick``, scaled) and the speedup over a warm
    compiled ``simulate()`` (median of 7)."""
    pp = _python_run(2.0 if settings.quick else 25.0)
    s = timed_simulate(settings)
    return {"results": {"pure_python_s": pp["wall_s"], "pure_python_cpu_s": pp["cpu_s"],
                        "pure_python_extrapolated": pp["extrapolated"],
                        "pure_python_simulated_s": pp["measured"]["simulated_s"],
                        "speedup_vs_python": pp["wall_s"] / s["wall_s"],
                        "speedup_vs_python_cpu": pp["cpu_s"] / s["cpu_s"]},
            "details": {"pure_python": {**pp, "compiled": s}}}
