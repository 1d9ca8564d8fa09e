"""Speed of the compiled closed loop, measured side by side with its alternatives.

    python benchmarks/run.py                       # about 3-5 minutes on 2 cores
    python benchmarks/run.py --quick               # a smoke run of the script (shorter runs)

Prints a table and writes benchmarks/results.json (docs/performance.md explains every
figure). All runs are the 25 s ``target`` scenario with ASMC on both cylinders and the full
truth model unless stated. The machine may be shared: every figure is a median where
repeated, wall and CPU time are both recorded, and the ratios come from runs made one after
the other in this one invocation.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import dtaas
from dtaas import Params, load_scenario, simulate
from dtaas.batch import Job, available_cores, perturbed_params, run_batch
from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.control.design import pack_design
from dtaas.control.gains import load_gains
from dtaas.control.kernel import controller_step
from dtaas.control.layout import KINDS, N_STATE as N_CSTATE
from dtaas.plant.layout import N_STATE
from dtaas.plant.integrate import INTEGRATORS, N_STATS, N_WORK, absolute_tolerances, advance
from dtaas.reference import solve_ivp_loop
from dtaas.simulate import prepare, run_prepared, same_disturbances

HERE = Path(__file__).resolve().parent
SCENARIO = "target"
CONTROLLER = "asmc"
TARGETS = {   # figure: (comparison, threshold) from issue 3
    "single_run_s": ("<=", 0.060),
    "speedup_vs_python": (">=", 25.0),
    "speedup_vs_solve_ivp": (">=", 40.0),
    "compiled_max_position_error_m": ("<=", 1e-7),
    "solve_ivp_max_position_error_m": ("<=", 1e-7),
    "batch_runs_per_s": (">=", 50.0),
    "controller_update_python_us": ("<=", 10.0),
    "controller_update_compiled_us": ("<=", 1.0),
    "warm_start_s": ("<=", 3.0),
}


# --- helpers ----------------------------------------------------------------------------------
def clock(fn, *args, repeat: int = 1, **kwargs) -> tuple[dict, object]:
    """Median wall and CPU time [s] of ``repeat`` calls; also the last return value."""
    walls, cpus = [], []
    out = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn(*args, **kwargs)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return {"wall_s": float(np.median(walls)), "cpu_s": float(np.median(cpus)),
            "wall_min_s": float(min(walls)), "repeat": repeat}, out


def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        model = platform.processor() or "unknown"
    import numba
    import scipy
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, text=True,
                                capture_output=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                    cwd=HERE, text=True, capture_output=True).stdout.strip())
    except OSError:
        commit, dirty = "", False
    return {"nproc": os.cpu_count(), "available_cores": available_cores(), "cpu_model": model,
            "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "scipy": scipy.__version__,
            "dtaas": dtaas.__version__, "git_commit": commit, "git_dirty": dirty,
            "date": datetime.datetime.now().isoformat(timespec="seconds"),
            "load_average_start": list(os.getloadavg())}


def quiet(params: Params) -> Params:
    """No sensor noise or quantisation: the accuracy comparison of the integrators."""
    return params.replace(sensors={"noise": False, "quantisation": False})


def shortened(name: str, duration: float | None):
    sc = load_scenario(name)
    return sc if duration is None else dataclasses.replace(sc, duration=duration)


# --- the figures ------------------------------------------------------------------------------
def single_run(params: Params, repeat: int) -> dict:
    sc = load_scenario(SCENARIO)
    simulate(sc, CONTROLLER, params=params)                   # warm: compiled and loaded
    t, _ = clock(simulate, sc, CONTROLLER, params=params, repeat=repeat)
    inputs = prepare(sc, params)
    g = load_gains("paper").vector(CONTROLLER, params)
    d = pack_design(params)
    kt, _ = clock(run_prepared, inputs, KINDS[CONTROLLER], np.stack([g, g]), np.stack([d, d]),
                  params, repeat=repeat)
    return {"simulate": t, "kernel": kt}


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


def pure_python(duration: float) -> dict:
    """The same run with NUMBA_DISABLE_JIT=1 (the same source as plain Python)."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, "-c", _PYTHON_RUN, SCENARIO, CONTROLLER,
                           str(duration)], env=env, capture_output=True, text=True, check=True)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    full = load_scenario(SCENARIO).duration
    scale = full / out["simulated_s"]
    return {"measured": out, "extrapolated": scale != 1.0, "scale": scale,
            "wall_s": out["wall_s"] * scale, "cpu_s": out["cpu_s"] * scale}


def integrator_comparison(params: Params, duration: float | None, repeat: int) -> dict:
    """Compiled loop (dopri5, the default; and fixed RK4) vs SciPy RK45 (rtol 1e-6) vs Radau
    (rtol 1e-9), noise off."""
    p = quiet(params)
    p_rk4 = p.replace(simulation={"integrator": "rk4"})
    sc = shortened(SCENARIO, duration)
    simulate(sc, CONTROLLER, params=p)
    simulate(sc, CONTROLLER, params=p_rk4)
    t_dopri5, res = clock(simulate, sc, CONTROLLER, params=p, repeat=repeat)
    t_rk4, res_rk4 = clock(simulate, sc, CONTROLLER, params=p_rk4, repeat=repeat)
    t_rk45, rk45 = clock(solve_ivp_loop, sc, CONTROLLER, params=p, method="RK45", rtol=1e-6)
    t_radau, radau = clock(solve_ivp_loop, sc, CONTROLLER, params=p, method="Radau",
                           rtol=1e-9)
    x_radau = radau["y"][:, [0, N_STATE // 2]]
    full = load_scenario(SCENARIO).duration
    scale = full / sc.duration
    return {"simulated_s": sc.duration, "extrapolated": scale != 1.0, "scale": scale,
            "dopri5": {**t_dopri5, "max_position_error_m":
                       float(np.max(np.abs(res.x - x_radau))),
                       "evaluations_per_sample": res.integration.evaluations / len(res.t)},
            "rk4": {**t_rk4, "max_position_error_m":
                    float(np.max(np.abs(res_rk4.x - x_radau)))},
            "rk45": {**t_rk45, "max_position_error_m":
                     float(np.max(np.abs(rk45["y"][:, [0, N_STATE // 2]] - x_radau)))},
            "radau": t_radau}


def batch(params: Params, n_jobs: int, workers: int) -> dict:
    """Batches of ``n_jobs`` perturbed-plant runs: the first includes starting the pool's
    fork server (once per process: imports and loading the compiled loop); the next three
    run on the started server (new workers fork from it warm): the sustained throughput is
    their median."""
    rng = np.random.default_rng(20240601)
    jobs = [Job(SCENARIO, CONTROLLER, perturbed_params(params, rng), "paper", i, params)
            for i in range(n_jobs)]
    first, _ = clock(run_batch, jobs, workers)
    t, out = clock(run_batch, jobs, workers, repeat=3)
    errors = sum(r["error"] is not None for r in out)
    # CPU per job in this process: what the cores could do without a pool or other load
    sample = jobs[:max(4, n_jobs // 10)]
    t1, _ = clock(run_batch, sample, 1)
    cpu_per_job = t1["cpu_s"] / len(sample)
    return {**t, "jobs": n_jobs, "workers": workers, "errors": errors,
            "runs_per_s": n_jobs / t["wall_s"], "first_batch": first,
            "runs_per_s_first_batch": n_jobs / first["wall_s"], "cpu_per_job_s": cpu_per_job,
            "cpu_bound_runs_per_s": workers / cpu_per_job}


def _replay_kernels():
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


def profile(params: Params, repeat: int) -> dict:
    """Where the time of one run goes: compiled replays of each part of the loop."""
    controllers, plant, libm = _replay_kernels()
    sc = load_scenario(SCENARIO)
    inputs = prepare(sc, params)
    g = load_gains("paper").vector(CONTROLLER, params)
    d = pack_design(params)
    G, D = np.stack([g, g]), np.stack([d, d])
    kind = KINDS[CONTROLLER]
    y, u, meas, _, cost = run_prepared(inputs, kind, G, D, params)
    settings = params.simulation
    n, sub, ts = len(inputs.t), settings.substeps, settings.sample_time
    method, atol = INTEGRATORS[settings.integrator], absolute_tolerances()
    loop, _ = clock(run_prepared, inputs, kind, G, D, params, repeat=repeat)
    u_out = np.empty((n, 2))
    controllers(kind, G, D, meas, inputs.x_ref, inputs.v_ref, ts, u_out)          # compile
    t_ctrl, _ = clock(controllers, kind, G, D, meas, inputs.x_ref, inputs.v_ref, ts, u_out,
                      repeat=repeat)
    same_u = bool(np.array_equal(u_out[:-1], u[1:]))           # the replay is the loop's law
    y_out = np.empty_like(y)
    stats = np.zeros(N_STATS, dtype=np.int64)
    replay = (method, inputs.y0, u, inputs.dist, inputs.k, ts, sub, settings.rtol, atol, y_out,
              stats)
    plant(*replay)
    same_y = bool(np.array_equal(y_out, y)) and int(stats[0]) == cost.evaluations
    t_plant, _ = clock(plant, *replay, repeat=repeat)
    libm(10, 0.5)
    n_libm = 2_000_000
    t_libm, _ = clock(libm, n_libm, 0.5, repeat=3)
    sim, _ = clock(simulate, sc, CONTROLLER, params=params, repeat=repeat)
    from dtaas.metrics import result_metrics
    result = simulate(sc, CONTROLLER, params=params)
    t_metrics, _ = clock(result_metrics, result, repeat=repeat)
    t_prepare, _ = clock(prepare, sc, params, repeat=repeat)
    cpu = lambda t: t["cpu_s"]                                   # noqa: E731
    other = cpu(loop) - cpu(t_plant) - cpu(t_ctrl)
    rhs_calls = cost.evaluations
    return {
        "samples": n, "integrator": settings.integrator, "rtol": settings.rtol,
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


def controller_api(params: Params, n_updates: int) -> dict:
    """One ASMC update through the Python API, on measurements recorded from a run."""
    sc = shortened(SCENARIO, 10.0)
    r = simulate(sc, CONTROLLER, params=params)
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


def _dtaas_command() -> list[str]:
    exe = Path(sys.executable).with_name("dtaas")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("dtaas")
    return [found] if found else [sys.executable, "-c", "from dtaas.cli import main; main()"]


def start_times(repeat: int) -> dict:
    """Wall time of ``dtaas compare step --out DIR`` in a fresh process: empty compile cache
    (NUMBA_CACHE_DIR pointed to a new folder), then the same cache filled."""
    cmd = _dtaas_command()
    with tempfile.TemporaryDirectory(prefix="dtaas-bench-") as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "cache"))
        env.pop("NUMBA_DISABLE_JIT", None)

        def once(tag: str) -> float:
            w0 = time.perf_counter()
            subprocess.run(cmd + ["compare", "step", "--out", str(Path(tmp) / tag)], env=env,
                           check=True, capture_output=True, text=True)
            return time.perf_counter() - w0

        cold = once("cold")
        warm = [once(f"warm{i}") for i in range(repeat)]
    return {"command": "dtaas compare step --out DIR", "cold_s": cold,
            "warm_s": float(np.median(warm)), "warm_runs_s": warm}


# --- report -----------------------------------------------------------------------------------
def check(results: dict) -> dict:
    out = {}
    for key, (op, limit) in TARGETS.items():
        value = results.get(key)
        ok = None if value is None else (value <= limit if op == "<=" else value >= limit)
        out[key] = {"target": f"{op} {limit:g}", "value": value, "met": ok}
    return out


def table(results: dict) -> str:
    rows = [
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
    ]
    targets = check(results)
    lines = [f"{'figure':40s} {'wall':>11s} {'cpu':>11s}  target", "-" * 78]
    for label, key, cpu_key in rows:
        v = results.get(key)
        c = results.get(cpu_key) if cpu_key else None
        t = targets.get(key)
        mark = "" if t is None else f"{t['target']:>9s} {'ok' if t['met'] else 'MISSED'}"
        lines.append(f"{label:40s} {_fmt(v):>11s} {_fmt(c):>11s}  {mark}")
    return "\n".join(lines)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and (abs(v) < 1e-3 or abs(v) >= 1e5):
        return f"{v:.2e}"
    return f"{v:.4g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs, to test the script")
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    ap.add_argument("--jobs", type=int, default=None, help="batch size (default 160)")
    args = ap.parse_args(argv)
    quick = args.quick
    params = Params()
    repeat = 3 if quick else 7
    info = machine()
    print(f"dtaas {dtaas.__version__}, {info['cpu_model']}, {info['nproc']} CPUs, "
          f"load {info['load_average_start'][0]:.2f}; {params.simulation.integrator} "
          f"rtol {params.simulation.rtol:g}", flush=True)
    raw = {}
    print("single run ...", flush=True)
    raw["single_run"] = single_run(params, repeat)
    print("pure Python ...", flush=True)
    raw["pure_python"] = pure_python(2.0 if quick else 25.0)
    print("solve_ivp RK45 and Radau ...", flush=True)
    raw["integrators"] = integrator_comparison(params, 2.0 if quick else None, repeat)
    print("batch ...", flush=True)
    n_jobs = args.jobs or (16 if quick else 160)
    raw["batch"] = batch(params, n_jobs, available_cores())
    print("controller update ...", flush=True)
    raw["controller_api"] = controller_api(params, 2000 if quick else 10000)
    print("profile ...", flush=True)
    raw["profile"] = profile(params, repeat)
    print("cold and warm start ...", flush=True)
    raw["start"] = start_times(1 if quick else 3)

    s, pp, ig = raw["single_run"]["simulate"], raw["pure_python"], raw["integrators"]
    dopri5, rk4, rk45 = ig["dopri5"], ig["rk4"], ig["rk45"]
    results = {
        "scenario": SCENARIO, "controller": CONTROLLER, "quick": quick,
        "integrator": params.simulation.integrator, "rtol": params.simulation.rtol,
        "single_run_s": s["wall_s"], "single_run_cpu_s": s["cpu_s"],
        "single_run_kernel_s": raw["single_run"]["kernel"]["wall_s"],
        "single_run_kernel_cpu_s": raw["single_run"]["kernel"]["cpu_s"],
        "pure_python_s": pp["wall_s"], "pure_python_cpu_s": pp["cpu_s"],
        "pure_python_extrapolated": pp["extrapolated"],
        "pure_python_simulated_s": pp["measured"]["simulated_s"],
        "speedup_vs_python": pp["wall_s"] / s["wall_s"],
        "speedup_vs_python_cpu": pp["cpu_s"] / s["cpu_s"],
        # like for like: both loops on the noise-free plant of the accuracy comparison
        "solve_ivp_s": rk45["wall_s"] * ig["scale"],
        "solve_ivp_cpu_s": rk45["cpu_s"] * ig["scale"],
        "solve_ivp_extrapolated": ig["extrapolated"],
        "speedup_vs_solve_ivp": rk45["wall_s"] / dopri5["wall_s"],
        "speedup_vs_solve_ivp_cpu": rk45["cpu_s"] / dopri5["cpu_s"],
        "rk4_s": rk4["wall_s"] * ig["scale"],
        "radau_s": ig["radau"]["wall_s"] * ig["scale"],
        "accuracy_simulated_s": ig["simulated_s"],
        "compiled_max_position_error_m": dopri5["max_position_error_m"],
        "evaluations_per_sample": dopri5["evaluations_per_sample"],
        "rk4_max_position_error_m": rk4["max_position_error_m"],
        "solve_ivp_max_position_error_m": rk45["max_position_error_m"],
        "batch_runs_per_s": raw["batch"]["runs_per_s"],
        "batch_runs_per_s_first_batch": raw["batch"]["runs_per_s_first_batch"],
        "batch_jobs": raw["batch"]["jobs"], "batch_workers": raw["batch"]["workers"],
        "batch_cpu_per_run_s": raw["batch"]["cpu_per_job_s"],
        "batch_runs_per_s_cpu_bound": raw["batch"]["cpu_bound_runs_per_s"],
        "controller_update_python_us": raw["controller_api"]["us_per_update"],
        "controller_update_python_cpu_us": raw["controller_api"]["cpu_us_per_update"],
        "controller_update_compiled_us": raw["profile"]["controller_update_ns"] / 1e3,
        "controller_update_us": {
            "python_api": raw["controller_api"]["us_per_update"],
            "compiled": raw["profile"]["controller_update_ns"] / 1e3},
        "cold_start_s": raw["start"]["cold_s"], "warm_start_s": raw["start"]["warm_s"],
        "start_command": raw["start"]["command"],
    }
    info["load_average_end"] = list(os.getloadavg())
    doc = {"results": results, "targets": check(results), "machine": info, "details": raw,
           "command": "python benchmarks/run.py" + (" --quick" if quick else "")}
    print()
    print(table(results))
    p = raw["profile"]
    print(f"\nprofile (CPU): plant {p['fraction_plant']:.0%}, controllers "
          f"{p['fraction_controller']:.0%}, sensors and loop {p['fraction_sensors_and_loop']:.0%}"
          f" of the compiled loop; {p['rhs_ns']:.0f} ns per rhs, "
          f"{p['controller_update_ns']:.0f} ns per controller update; Python around the "
          f"kernel {p['python_overhead_s'] * 1e3:.1f} ms per run")
    args.out.write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
    print(f"wrote {args.out}")
    return 0


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.bool_):
        return bool(v)
    raise TypeError(type(v))


if __name__ == "__main__":
    sys.exit(main())
