"""``plugin_*``: the example controller plugins on the benchmark run (issue targets: a
compiled plugin within 1.5 x the built-in ASMC's time, a Python plugin of PID size in at
most 3 s)."""

from __future__ import annotations

from pathlib import Path

from dtaas import load_scenario, simulate

from .common import CONTROLLER, SCENARIO, Settings, clock

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "plugins"
COMPILED = f"{EXAMPLES / 'pressure_pid.py'}:LAW"
PYTHON = f"{EXAMPLES / 'python_pid.py'}:PythonPid"


def measure(settings: Settings) -> dict:
    """Median wall times [s] of warm ``simulate()`` calls, alternated in one run."""
    sc = load_scenario(SCENARIO)
    for c in (CONTROLLER, "pid", COMPILED, PYTHON):
        simulate(sc, c, params=settings.params)        # compiled, loaded and resolved
    times = {c: clock(simulate, sc, c, params=settings.params, repeat=settings.repeat)[0]
             for c in (CONTROLLER, "pid", COMPILED)}
    times[PYTHON] = clock(simulate, sc, PYTHON, params=settings.params,
                          repeat=max(3, settings.repeat // 2))[0]
    asmc, compiled, python = (times[c]["wall_s"] for c in (CONTROLLER, COMPILED, PYTHON))
    return {"results": {"plugin_compiled_s": compiled,
                        "plugin_compiled_vs_builtin_asmc": compiled / asmc,
                        "plugin_python_s": python},
            "details": {"plugins": {"scenario": SCENARIO, "builtin_asmc": times[CONTROLLER],
                                    "builtin_pid": times["pid"],
                                    "compiled_pressure_pid": times[COMPILED],
                                    "python_pid": times[PYTHON]}}}
