"""The targets of the figures and the table ``benchmarks/run.py`` prints."""

from __future__ import annotations

TARGETS = {   # figure: (comparison, threshold) from issue 3; identify_s: 11; plugin_*: 12
    "single_run_s": ("<=", 0.060),
    "speedup_vs_python": (">=", 25.0),
    "speedup_vs_solve_ivp": (">=", 40.0),
    "compiled_max_position_error_m": ("<=", 1e-7),
    "solve_ivp_max_position_error_m": ("<=", 1e-7),
    "batch_runs_per_s": (">=", 50.0),
    "controller_update_python_us": ("<=", 10.0),
    "controller_update_compiled_us": ("<=", 1.0),
    "warm_start_s": ("<=", 3.0),
    "identify_s": ("<=", 60.0),
    "plugin_compiled_vs_builtin_asmc": ("<=", 1.5),
    "plugin_python_s": ("<=", 3.0),
}

_ROWS = [   # label, figure, its CPU figure
    ("single run, simulate() [s]", "single_run_s", "single_run_cpu_s"),
    ("  compiled kernel only [s]", "single_run_kernel_s", "single_run_kernel_cpu_s"),
    ("pure Python (NUMBA_DISABLE_JIT=1) [s]", "pure_python_s", "pure_python_cpu_s"),
    ("speedup vs pure Python [x]", "speedup_vs_python", "speedup_vs_python_cpu"),
    ("solve_ivp RK45 rtol 1e-6 [s]", "solve_ivp_s", "solve_ivp_cpu_s"),
    ("speedup vs solve_ivp [x]", "speedup_vs_solve_ivp", "speedup_vs_solve_ivp_cpu"),
    ("max |x - x_Radau|, compiled dopri5 [m]", "compiled_max_position_error_m", None),
    ("max |x - x_Radau|, compiled RK4 x5 [m]", "rk4_max_position_error_m", None),
    ("max |x - x_Radau|, RK45 [m]", "solve_ivp_max_position_error_m", None),
    ("batch, perturbed plants [runs/s]", "batch_runs_per_s", None),
    ("  first batch, with the pool start", "batch_runs_per_s_first_batch", None),
    ("  cores / CPU per run [runs/s]", "batch_runs_per_s_cpu_bound", None),
    ("ASMC update, Python API [us]", "controller_update_python_us",
     "controller_update_python_cpu_us"),
    ("ASMC update, compiled [us]", "controller_update_compiled_us", None),
    ("cold start, dtaas compare step [s]", "cold_start_s", None),
    ("warm start, dtaas compare step [s]", "warm_start_s", None),
    ("robustness, plants x 3 controllers [runs/s]", "robustness_runs_per_s", None),
    ("  controller-plant pairs [runs/s]", "robustness_controller_runs_per_s", None),
    ("tuning of PID, SMC, ASMC, dtaas tune [s]", "tune_s", None),
    ("dtaas identify, default plan [s]", "identify_s", None),
    ("compiled plugin (pressure-pid) run [s]", "plugin_compiled_s", None),
    ("  vs the built-in ASMC [x]", "plugin_compiled_vs_builtin_asmc", None),
    ("Python plugin (python-pid) run [s]", "plugin_python_s", None),
]


def check(results: dict) -> dict:
    """Per target: the target as text, the value and whether it is met (None: not measured)."""
    out = {}
    for key, (op, limit) in TARGETS.items():
        value = results.get(key)
        ok = None if value is None else (value <= limit if op == "<=" else value >= limit)
        out[key] = {"target": f"{op} {limit:g}", "value": value, "met": ok}
    return out


def table(results: dict) -> str:
    """The figures with their CPU time and target, one line each."""
    targets = check(results)
    lines = [f"{'figure':44s} {'wall':>11s} {'cpu':>11s}  target", "-" * 82]
    for label, key, cpu_key in _ROWS:
        v = results.get(key)
        c = results.get(cpu_key) if cpu_key else None
        t = targets.get(key)
        mark = "" if t is None else f"{t['target']:>9s} {_VERDICT[t['met']]}"
        lines.append(f"{label:44s} {_fmt(v):>11s} {_fmt(c):>11s}  {mark}")
    return "\n".join(lines)


_VERDICT = {True: "ok", False: "MISSED", None: "not measured"}


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and (abs(v) < 1e-3 or abs(v) >= 1e5):
        return f"{v:.2e}"
    return f"{v:.4g}"
