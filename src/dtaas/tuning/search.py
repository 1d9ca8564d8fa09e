"""The search: differential evolution over each controller's free gains, the same
budget, population and seed for every controller."""

from __future__ import annotations

import copy
import math
import time
from typing import Any, Callable

import numpy as np

from ..batch import _context, _quiet_start, _start_worker, dask_client
from ..params import Params
from . import setup
from ..control.plugins import register, registered_refs
from .setup import (CONTROLLERS, DEFAULT_BUDGET, DEFAULT_SEED, search_space,
                    variant as variant_of)
from .objective import paper_set, evaluate, free_values, gain_values


# -------------------------------------------------------------------------------- search

def _space(variant: str) -> list[tuple[str, float, float, bool]]:
    controller, _, dropped = variant_of(variant)
    return [p for p in search_space(controller) if p[0] not in dropped]


def _encode(variant: str, x: dict[str, float]) -> np.ndarray:
    out = []
    for key, lo, hi, log in _space(variant):
        v = min(max(float(x[key]), lo), hi)
        out.append(math.log10(v) if log else v)
    return np.array(out)


def _decode(variant: str, z: np.ndarray) -> dict[str, float]:
    return {key: float(10.0 ** v if log else v)
            for (key, lo, hi, log), v in zip(_space(variant), z)}


def _bounds(variant: str) -> list[tuple[float, float]]:
    return [(math.log10(lo), math.log10(hi)) if log else (lo, hi)
            for _, lo, hi, log in _space(variant)]


class _Objective:
    """Picklable cost function of the encoded free gains (for the worker processes)."""

    def __init__(self, variant: str, seed: int, params: Params | None,
                 design: Params | None) -> None:
        self.variant, self.seed, self.params, self.design = variant, seed, params, design
        self.plugins = registered_refs()        # resolved again in a worker process

    def __call__(self, z: np.ndarray) -> float:
        register(self.plugins)
        controller, overrides, _ = variant_of(self.variant)
        return evaluate(controller, _decode(self.variant, z), params=self.params,
                        design=self.design, seed=self.seed, overrides=overrides).cost


class _ClusterMap:
    """``map(func, items)`` on a ``dask.distributed`` cluster, results in order: the
    ``workers`` of :func:`scipy.optimize.differential_evolution`."""

    def __init__(self, client) -> None:
        self.client = client

    def __call__(self, func, items) -> list:
        return self.client.gather(self.client.map(func, list(items), pure=False))


class _PoolMap:
    """``map(func, items)`` on ``workers`` local processes, results in order: the batch
    runner's pool (:mod:`dtaas.batch`: forkserver workers that start with the compiled loop
    loaded and keep freed memory), one candidate per task. A candidate that fails the margins
    is not simulated and costs a fraction of one that is, so chunks of several candidates
    (``Pool.map``'s default) leave a core idle at the end of a generation."""

    def __init__(self, workers: int) -> None:
        with _quiet_start():         # Ctrl-C: the main process stops the pool (terminate)
            self.pool = _context(None).Pool(workers, initializer=_start_worker)

    def __call__(self, func, items) -> list:
        return self.pool.map(func, items, chunksize=1)


def initial_population(variant: str, seed: int, size: int | None = None) -> np.ndarray:
    """Latin hypercube of ``size`` points (default :data:`POPULATION`), its first row
    replaced by the paper's point (clipped to the bounds)."""
    from scipy.stats import qmc
    size = setup.POPULATION if size is None else size
    b = np.array(_bounds(variant))
    lhs = qmc.LatinHypercube(d=len(b), seed=seed).random(size)
    pop = b[:, 0] + lhs * (b[:, 1] - b[:, 0])
    controller = variant_of(variant)[0]
    section = gain_values(controller, {})[controller]
    pop[0] = _encode(variant, free_values(controller, section))
    return pop


def round_gains(x: dict[str, float], digits: int = 3) -> dict[str, float]:
    """Round to ``digits`` significant digits (what ships is what is verified)."""
    return {k: (0.0 if v == 0.0 else float(f"{v:.{digits}g}")) for k, v in x.items()}


def tune(controller: str, budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED,
         progress: Callable[[str], None] | None = None, workers: int = 1, *,
         params: Params | None = None, design: Params | None = None,
         on_generation: Callable[[str, int, int, float], None] | None = None,
         scheduler: str | None = None) -> dict[str, float]:
    """Tune one controller; returns its free gains (file units, rounded to 3 digits).

    ``controller`` is a built-in law, an ablation variant of :data:`VARIANTS` (tuned by the
    same method; its switches are not part of the returned gains) or a plugin (its declared
    gains with ``tune``, over their declared bounds; no margins: a plugin declares no linear
    model).

    Differential evolution, ``best1bin``, mutation (0.5, 1), recombination 0.7, population
    :data:`POPULATION`, :func:`~.setup.generations` after the initial population (so exactly
    :func:`~.setup.evaluations` of ``budget``: whole generations), no polish.
    ``progress`` receives one line per generation, ``on_generation(controller, generation,
    generations, best cost)`` the same as numbers (a progress bar). ``params``: the plant
    tuned for (default: nominal); ``design``: what the controllers believe (default: the
    plant). ``scheduler``: the address of a ``dask.distributed`` scheduler whose workers
    evaluate each generation instead of ``workers`` local processes (the same result).
    """
    from scipy.optimize import differential_evolution
    variant_of(controller)                   # an unknown name: one line
    population = setup.POPULATION
    generations = setup.generations(budget)
    t0 = time.monotonic()
    gen = [0]

    def callback(intermediate_result):
        gen[0] += 1
        if on_generation is not None:
            on_generation(controller, gen[0], generations, float(intermediate_result.fun))
        if progress is not None:
            best = _decode(controller, intermediate_result.x)
            progress(f"{controller} generation {gen[0]}/{generations}: cost "
                     f"{intermediate_result.fun:.4f}, "
                     + ", ".join(f"{k} {v:.4g}" for k, v in best.items())
                     + f" ({time.monotonic() - t0:.0f} s)")

    client = dask_client(scheduler) if scheduler else None
    local = _PoolMap(workers) if client is None and workers > 1 else None
    try:
        res = differential_evolution(
            _Objective(controller, seed, params, design), _bounds(controller),
            strategy="best1bin", maxiter=generations, popsize=population,
            init=initial_population(controller, seed, population), mutation=(0.5, 1.0),
            recombination=0.7, seed=seed, polish=False, tol=0.0, atol=0.0,
            updating="deferred", callback=callback,
            workers=_ClusterMap(client) if client else local or 1)
    finally:
        if client is not None:
            client.close()
        if local is not None:
            local.pool.terminate()
    # what ships is rounded: take the best final member whose rounded gains still meet every
    # constraint (verification runs, not counted in the budget)
    kind, overrides, _ = variant_of(controller)
    order = np.argsort(res.population_energies)
    best = round_gains(_decode(controller, res.x))
    for j in order:
        cand = round_gains(_decode(controller, res.population[j]))
        ev = evaluate(kind, cand, params=params, design=design, seed=seed, overrides=overrides)
        if ev.feasible:
            best = cand
            break
    else:
        if progress is not None:
            progress(f"{controller}: no rounded member meets every constraint")
    if progress is not None:
        progress(f"{controller}: {res.nfev} evaluations, best cost {res.fun:.4f}, chosen "
                 + ", ".join(f"{k} {v:.4g}" for k, v in best.items())
                 + f" ({time.monotonic() - t0:.0f} s)")
    return best



def tune_all(budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED,
             progress: Callable[[str], None] | None = None, workers: int = 1,
             controllers: tuple[str, ...] = CONTROLLERS, **kwargs) -> dict[str, dict[str, Any]]:
    """Tune every controller; returns the complete gain table (paper set + tuned gains).
    ``kwargs`` (``params``, ``design``, ``on_generation``) go to :func:`tune`."""
    values = copy.deepcopy(paper_set().values)
    for c in controllers:
        values[c] = gain_values(c, tune(c, budget, seed, progress, workers, **kwargs))[c]
    return values
