"""Many independent closed-loop runs in one call, on all cores, with identical results.

    jobs = [Job("target", "asmc", params=perturbed_params(Params(), rng), seed=i)
            for i in range(200)]
    out = run_batch(jobs)                  # list of dicts, in job order
    out[0]["metrics"]["front"]["mean_abs_error_mm"]

Each job is one :func:`dtaas.simulate.simulate` call (the compiled loop) followed by
:func:`dtaas.metrics.result_metrics`. Jobs run in worker processes (``concurrent.futures``
with the ``forkserver`` start method where available, else ``spawn``); every worker loads
the same on-disk compiled kernels. A job's result depends only on the job itself (its
scenario, controller, plant and design parameters, gains and noise seed), never on which
worker ran it or in which order, so a batch gives bit for bit the same numbers with one
worker or many (tests/test_batch.py).

:func:`perturbed_params` draws a plant for Monte Carlo robustness studies around a base
plant, within the relative ranges :data:`PERTURBATIONS` (docs/model.md sec. 13 around the
nominal plant; :func:`perturbation_table` lists them for a base).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import multiprocessing
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterable, NamedTuple, Sequence

import numpy as np

from .control.gains import BUILTIN, GainSet, builtin_gains, load_gains
from .control.plugins import PluginFailure, register, registered_refs
from .errors import InputError
from .limit_cycle import result_limit_cycle
from .metrics import result_metrics
from .params import Params, params_from_dict
from .plant.layout import CYLINDERS
from .scenario import Scenario, builtin_names, load_scenario
from .simulate import simulate

ARRAY_FIELDS = ("t", "x", "v", "p1", "p2", "spool", "u", "x_meas", "x_ref", "v_ref", "surface",
                "disturbance_estimate", "nodes", "fault")


class Job(NamedTuple):
    """One run: a scenario (built-in name, file path or :class:`Scenario`), a controller
    (a built-in name, or a plugin's name or reference, :mod:`dtaas.control.plugins`), the plant ``params`` (None: nominal), a gain set (name,
    file or :class:`GainSet`), the noise ``seed`` (None: ``params.simulation.seed``) and what
    the controller believes, ``design_params`` (None: the plant itself)."""
    scenario: str | Scenario = "target"
    controller: str = "asmc"
    params: Params | None = None
    gains: str | GainSet = "paper"
    seed: int | None = None
    design_params: Params | None = None


# --- Monte Carlo draws ----------------------------------------------------------------------
class Perturbation(NamedTuple):
    """How a robustness draw sets one parameter around the base plant: ``kind`` "scale":
    base x factor, the factor uniform in [low, high] [-]; "offset": base + offset, the offset
    uniform in [low, high] in the parameter's unit (for quantities whose base can be 0)."""
    table: str
    key: str
    kind: str
    low: float
    high: float


# The robustness ranges of docs/model.md sec. 13, relative to the base plant, in drawn order.
# Each factor is the former absolute range over the nominal value, so around the nominal
# plant the draws cover the ranges of docs/model.md (in brackets).
PERTURBATIONS: tuple[Perturbation, ...] = (
    Perturbation("fluid", "density", "scale", 850.0 / 870.0, 900.0 / 870.0),   # [850, 900]
    Perturbation("fluid", "bulk_modulus", "scale", 0.7, 1.7),                  # [0.7, 1.7] GPa
    Perturbation("supply", "supply_pressure", "scale", 10.0 / 16.0, 21.0 / 16.0),  # [10, 21] MPa
    Perturbation("cylinder", "dead_volume_cap", "scale", 0.4, 2.0),            # [0.1, 0.5] L
    Perturbation("cylinder", "dead_volume_rod", "scale", 0.4, 2.0),            # [0.1, 0.5] L
    Perturbation("cylinder", "internal_leakage", "scale", 0.0, 5.0),           # [0, 1e-12]
    Perturbation("valve", "discharge_coefficient", "scale", 0.6 / 0.65, 0.7 / 0.65),  # [0.6, 0.7]
    Perturbation("valve", "gradient_ratio", "scale", 0.5, 1.0),                # [0.5, 1]
    Perturbation("valve", "deadzone_lower", "scale", 0.5 / 1.5, 2.0 / 1.5),    # [-2, -0.5] V
    Perturbation("valve", "deadzone_upper", "scale", 0.5 / 1.2, 2.0 / 1.2),    # [0.5, 2] V
    Perturbation("valve", "spool_frequency", "scale", 0.5, 3.0),               # [10, 60] Hz
    Perturbation("platform", "mass", "scale", 0.75, 1.5),                      # [1500, 3000] kg
    Perturbation("platform", "cg_offset", "offset", -0.2, 0.1),                # [0, 0.3] m
    Perturbation("friction", "coulomb", "scale", 300.0 / 800.0, 2000.0 / 800.0),  # [300, 2000] N
    Perturbation("valve", "port_area", "scale", 0.5, 2.0),   # rated flow [8, 32] L/min
)
# Heavier drill units on softer oil and a weaker supply (issue "quiet control"): the platform
# mass up to 1.75 x, the centre of gravity up to 0.4 m forward, the bulk modulus down to
# 0.7 GPa, the supply down to 14 MPa, which bring the load resonance down toward the loop's
# bandwidth; the other parameters as in PERTURBATIONS.
_HEAVY_SOFT = {("platform", "mass"): ("scale", 1.0, 1.75),             # [2000, 3500] kg
               ("platform", "cg_offset"): ("offset", 0.0, 0.2),        # [0.2, 0.4] m
               ("fluid", "bulk_modulus"): ("scale", 0.7, 1.0),         # [0.7, 1.0] GPa
               ("supply", "supply_pressure"): ("scale", 14.0 / 16.0, 1.0)}   # [14, 16] MPa
DRAWS: dict[str, tuple[Perturbation, ...]] = {
    "model": PERTURBATIONS,
    "heavy-soft": tuple(Perturbation(p.table, p.key, *_HEAVY_SOFT[p.table, p.key])
                        if (p.table, p.key) in _HEAVY_SOFT else p for p in PERTURBATIONS),
}


def _draw(name: str) -> tuple[Perturbation, ...]:
    if name not in DRAWS:
        raise InputError(f"draw {name!r} is not known; expected one of {', '.join(DRAWS)}")
    return DRAWS[name]


def perturbation_table(base: Params | None = None, draw: str = "model") -> list[dict[str, Any]]:
    """The ranges of ``draw`` (:data:`DRAWS`) around ``base`` (None: nominal), one row per
    parameter in the order
    drawn: ``parameter`` (table.key), ``unit``, ``kind``, ``low``, ``high`` (factor [-] or
    offset [unit]), ``base`` and the resulting absolute range ``from``, ``to`` [unit]. The
    relief pressure is not drawn: it keeps its ratio to the drawn supply pressure."""
    base = base or Params()
    rows = []
    for p in _draw(draw):
        group = getattr(base, p.table)
        value = getattr(group, p.key)
        ends = sorted(_perturbed(p, value, x) for x in (p.low, p.high))
        rows.append({"parameter": f"{p.table}.{p.key}",
                     "unit": type(group).__dataclass_fields__[p.key].metadata["unit"],
                     "kind": p.kind, "low": p.low, "high": p.high, "base": value,
                     "from": ends[0], "to": ends[1]})
    return rows


def _perturbed(p: Perturbation, base: float, draw: float) -> float:
    return base * draw if p.kind == "scale" else base + draw


def perturbed_params(base: Params | None = None,
                     rng: np.random.Generator | int | None = None, draw: str = "model") -> Params:
    """A plant drawn uniformly within the ranges ``draw`` (:data:`DRAWS`; "model":
    :data:`PERTURBATIONS`) around ``base`` (None: nominal).

    Every entry is drawn, in a fixed order from ``rng`` (a Generator or a seed), so a seed
    gives a plant. The port relief keeps its ratio to the supply pressure in ``base``, so
    that a high supply stays below it; scale factors keep each value's sign (the dead-zone
    breakpoints stay on their side of zero). Everything else (geometry, sensors, simulation
    settings) is taken from ``base``. A draw that is not a valid plant (a range that crosses
    an allowed bound for this base) raises :class:`InputError` naming the parameter.
    """
    base = base or Params()
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    changes: dict[str, dict[str, float]] = {}
    for p in _draw(draw):
        value = _perturbed(p, getattr(getattr(base, p.table), p.key),
                           float(rng.uniform(p.low, p.high)))
        changes.setdefault(p.table, {})[p.key] = value
    ratio = base.supply.relief_pressure / base.supply.supply_pressure
    changes["supply"]["relief_pressure"] = changes["supply"]["supply_pressure"] * ratio
    return params_from_dict(changes, base=base, where="plant drawn around the base plant")


# --- running --------------------------------------------------------------------------------
# Built-in scenarios and gain sets are package data: each process parses them once. Files
# given by path are read for every job (they may change between two batches).
@functools.lru_cache(maxsize=256)
def _builtin_scenario(name: str, sample_time: float, spacing: float, stroke: float) -> Scenario:
    # load_scenario uses the plant only to check the stroke at the sample times
    base = Params()
    plant = base.replace(simulation={"sample_time": sample_time},
                         platform={"spacing": spacing}, cylinder={"stroke": stroke})
    return load_scenario(name, plant)


def _resolve_scenario(scenario: str | os.PathLike | Scenario, params: Params) -> Scenario:
    if isinstance(scenario, Scenario):
        return scenario
    if str(scenario) in builtin_names():
        return _builtin_scenario(str(scenario), params.simulation.sample_time,
                                 params.platform.spacing, params.cylinder.stroke)
    return load_scenario(scenario, params)


def _resolve_gains(gains: str | os.PathLike | GainSet) -> GainSet:
    if isinstance(gains, GainSet):
        return gains
    return builtin_gains(str(gains)) if str(gains) in BUILTIN else load_gains(gains)


def run_job(job: Job | Sequence[Any], arrays: bool = False) -> dict[str, Any]:
    """Run one job in this process: ``{"metrics": ..., "limit_cycle": ..., "error": None, ...}``.

    ``"limit_cycle"`` is, per cylinder, ``{"oscillation_mm_s": ..., "limit_cycle": ...}``: the
    sustained rod oscillation while the reference holds [mm/s] (None: no hold long enough to
    judge) and whether it is a limit cycle (:func:`dtaas.limit_cycle.limit_cycle`). A job that
    cannot run (bad input, a failing simulation) gives ``"error"``: a one-line message, and
    ``"metrics"`` and ``"limit_cycle"``: None, instead of stopping the batch.
    """
    job = Job(*job)
    out: dict[str, Any] = {"scenario": getattr(job.scenario, "name", str(job.scenario)),
                           "controller": job.controller, "seed": job.seed, "error": None,
                           "metrics": None, "limit_cycle": None}
    try:
        params = job.params or Params()
        scenario = _resolve_scenario(job.scenario, params)
        gains = _resolve_gains(job.gains)
        result = simulate(scenario, job.controller, params=params, gains=gains,
                          design_params=job.design_params, seed=job.seed)
        out["gains"], out["seed"] = result.gains, result.seed
        out["metrics"] = result_metrics(result)
        lc = result_limit_cycle(result)
        out["limit_cycle"] = {cyl: {"oscillation_mm_s": None if np.isnan(lc.speed[i])
                                    else float(lc.speed[i] * 1e3),
                                    "limit_cycle": bool(lc.cycling[i])}
                              for i, cyl in enumerate(CYLINDERS)}
        if arrays:
            out["arrays"] = {name: getattr(result, name) for name in ARRAY_FIELDS}
    except PluginFailure:         # a broken law is not a bad draw: it stops the batch
        raise
    except Exception as err:      # noqa: BLE001 - one bad draw must not stop a Monte Carlo
        out["error"] = f"{type(err).__name__}: {err}".splitlines()[0]
    return out


def _run_chunk(chunk: list[tuple[int, Job]], arrays: bool,
               plugins: tuple[str, ...] = ()) -> list[tuple[int, dict]]:
    """Run a chunk of jobs, the controller plugins the caller resolved (their references,
    :func:`dtaas.control.plugins.registered_refs`) resolved here first."""
    register(plugins)
    return [(i, run_job(job, arrays)) for i, job in chunk]


def _warm() -> None:
    """Load (or compile, on an empty cache) the closed loop once, in this process."""
    sc = load_scenario(builtin_names()[0])
    simulate(dataclasses.replace(sc, duration=0.02), "asmc")


# glibc's malloc hands large freed blocks back to the system, so each run's arrays (about
# 12 MB for a 25 s run) would come back as fresh pages: 2100 page faults and 1.7 ms per run.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3        # mallopt parameters (glibc malloc.h)
MMAP_THRESHOLD = 32 << 20       # B: blocks below it come from the reusable heap (glibc's max)
TRIM_THRESHOLD = 256 << 20      # B: free heap kept by a worker before it is handed back


def _reuse_freed_memory() -> bool:
    """Worker initializer: keep freed memory for the next run (glibc; elsewhere nothing).

    Returns whether the allocator took the setting."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):          # not glibc (macOS, Windows)
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
                and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def _start_worker() -> None:
    """Worker initializer: ignore Ctrl-C, which the terminal sends to every process of the
    command (the parent reports it in one line and stops the workers, which would print a
    traceback each), and keep freed memory (:func:`_reuse_freed_memory`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _reuse_freed_memory()


@contextlib.contextmanager
def _quiet_start():
    """Start worker processes (and the fork server) inside this block: they inherit Ctrl-C
    blocked (and :func:`_start_worker` ignores it), so that one pressed while they import
    prints no traceback either; in this process it is raised when the block ends."""
    if not hasattr(signal, "pthread_sigmask"):     # no signal masks (Windows)
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool``'s workers now, their chunks unfinished (they ignore Ctrl-C)."""
    for process in list(pool._processes.values()):     # no public way before Python 3.14
        process.terminate()


def _context(start_method: str | None):
    """``forkserver`` (fork-safe with the BLAS threads numpy starts; the server imports dtaas
    and loads the compiled loop once for all pools of this process, so its workers start
    warm) where available, else ``spawn``; or as asked."""
    if start_method is None:
        methods = multiprocessing.get_all_start_methods()
        start_method = "forkserver" if "forkserver" in methods else "spawn"
    ctx = multiprocessing.get_context(start_method)
    if start_method == "forkserver":
        ctx.set_forkserver_preload(["dtaas._pool_preload"])
    return ctx


def available_cores() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:                      # not on Linux
        return os.cpu_count() or 1


def dask_client(scheduler: str):
    """A ``dask.distributed`` client of the scheduler at ``scheduler`` (``tcp://host:port``);
    a one-line error if dask is not installed or the scheduler does not answer."""
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--scheduler needs dask.distributed: pip install 'dtaas[dask]'"
                         ) from None
    try:
        return Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as err:
        raise InputError(f"--scheduler {scheduler}: no dask scheduler answers there "
                         f"({type(err).__name__})") from None


def run_batch(jobs: Iterable[Job | Sequence[Any]], workers: int | None = None, *,
              progress: Callable[[int, int], None] | bool | None = None,
              arrays: bool = False, chunksize: int | None = None,
              start_method: str | None = None,
              scheduler: str | None = None) -> list[dict[str, Any]]:
    """Run ``jobs`` on ``workers`` processes (None: every available core), or on the
    ``dask.distributed`` cluster whose scheduler is at ``scheduler`` (its workers must have
    dtaas installed; ``workers`` then only sets the chunk size); results in order.

    Each result is the dict of :func:`run_job` plus ``"index"``, the job's position; with
    ``arrays`` it also holds the run's arrays (:data:`ARRAY_FIELDS`, SI units, (N, 2)).
    ``progress(done, total)`` is called as chunks finish (``True``: a line on stderr).
    ``workers=1`` runs in this process. The numbers do not depend on ``workers``,
    ``chunksize`` or ``start_method`` (a ``multiprocessing`` start method; the default is
    ``forkserver``, and ``fork`` starts faster where it is safe). As with any
    ``multiprocessing`` code, a script calling this needs the ``if __name__ == "__main__":``
    guard. Ctrl-C raises ``KeyboardInterrupt`` here at once: the workers ignore it (no
    traceback of theirs) and are stopped, their runs unfinished.
    """
    jobs = [Job(*j) for j in jobs]
    n = len(jobs)
    if progress is True:
        progress = _print_progress
    workers = available_cores() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers = {workers}: need at least 1")
    workers = min(workers, max(n, 1))
    if chunksize is None:
        chunksize = max(1, -(-n // (workers * 4)))
    chunks = [list(enumerate(jobs))[i:i + chunksize] for i in range(0, n, chunksize)]
    results: list[dict[str, Any] | None] = [None] * n
    done = 0
    refs = registered_refs()
    client = dask_client(scheduler) if scheduler else None
    if client is not None:
        from distributed import as_completed
        pool = None
        stream = (f.result() for f in as_completed(
            client.map(_run_chunk, chunks, [arrays] * len(chunks), [refs] * len(chunks),
                       pure=False)))
    elif workers == 1:
        stream = (_run_chunk(c, arrays, refs) for c in chunks)
        pool = None
    else:
        _warm()                     # fill the compile cache once, before the workers read it
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=_context(start_method),
                                   initializer=_start_worker)
        with _quiet_start():         # map starts the workers
            stream = pool.map(_run_chunk, chunks, [arrays] * len(chunks), [refs] * len(chunks))
    try:
        for part in stream:
            for i, res in part:
                res["index"] = i
                results[i] = res
            done += len(part)
            if progress:
                progress(done, n)
    except KeyboardInterrupt:
        if pool is not None:
            _stop_workers(pool)
        raise
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        if client is not None:
            client.close()
    return results  # type: ignore[return-value]


def _print_progress(done: int, total: int) -> None:
    print(f"\r{done}/{total} runs", end="\n" if done == total else "", file=sys.stderr,
          flush=True)


__all__ = ["ARRAY_FIELDS", "Job", "PERTURBATIONS", "Perturbation", "available_cores",
           "perturbation_table", "perturbed_params", "run_batch", "run_job"]
