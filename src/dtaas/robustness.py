"""Monte Carlo robustness study: every controller on the same perturbed plants.

Run ``i`` draws a plant around the base plant from the seed ``(seed, i)``
(:func:`dtaas.batch.perturbed_params`, ranges :data:`dtaas.batch.DRAWS`: the model's ranges,
or heavier and softer plants) and gives
every controller that plant and the same sensor noise (common random numbers), while the
controllers keep the base plant as their design model. The study reports, per controller and
cylinder, how many runs ended in a sustained limit cycle (:mod:`dtaas.limit_cycle`), the
distribution of the scenario's paper metric over the healthy runs (no limit cycle on either
cylinder) and over all runs, and how often each controller was the best on the same plant
(a run in a limit cycle is never the best).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .batch import Job, perturbation_table, perturbed_params, run_batch
from .control.gains import GainSet
from .errors import InputError
from .experiment import CONTROLLERS
from .metrics import PRIMARY_KEYS
from .params import Params
from .plant.layout import CYLINDERS
from .scenario import Scenario


def draw_plants(base: Params, runs: int, seed: int, draw: str = "model") -> list[Params]:
    """The perturbed plants of a study: run ``i`` from the seed ``(seed, i)``, within the
    ranges ``draw`` (:data:`dtaas.batch.DRAWS`)."""
    plants = []
    for i in range(runs):
        try:
            plants.append(perturbed_params(base, np.random.default_rng([seed, i]), draw))
        except InputError as err:
            raise InputError(f"robustness plant {i} (seed {seed}): {err}") from None
    return plants


def robustness_study(scenario: Scenario, controllers=CONTROLLERS, *, runs: int, seed: int,
                     gains: GainSet, base: Params, design: Params | None = None,
                     draw: str = "model", workers: int | None = None,
                     scheduler: str | None = None,
                     progress: Callable[[int, int], None] | None = None) -> dict:
    """Run the study; returns ``{"metric", "plants", "ranges", "values", "oscillation",
    "limit_cycles", "summary", ...}``.

    ``values[c][cyl]`` is the list of the paper metric per run (None: never settled or the
    run failed), ``oscillation[c][cyl]`` the sustained rod oscillation while holding [mm/s]
    and ``limit_cycles[c][cyl]`` the limit-cycle verdict per run (None: failed or not
    judged); ``ranges`` the drawn ranges around ``base`` (:func:`perturbation_table`);
    ``summary[c][cyl]`` is :func:`summarise`. The controllers believe ``design`` (an
    identified model, say), or by default ``base``, the plant the draws scatter around.
    """
    plants = draw_plants(base, runs, seed, draw)
    jobs = [Job(scenario, c, plants[i], gains, seed + i, design or base)
            for i in range(runs) for c in controllers]
    out = run_batch(jobs, workers, progress=progress, scheduler=scheduler)
    key = PRIMARY_KEYS[scenario.paper_window().primary]
    values, oscillation, cycles = ({c: {cyl: [] for cyl in CYLINDERS} for c in controllers}
                                   for _ in range(3))
    errors = []
    for job, res in zip(jobs, out):
        if res["error"] is not None:
            errors.append(res["error"])
        for cyl in CYLINDERS:
            ok = res["error"] is None
            verdict = res["limit_cycle"][cyl] if ok else {}
            values[job.controller][cyl].append(res["metrics"][cyl][key] if ok else None)
            oscillation[job.controller][cyl].append(verdict.get("oscillation_mm_s"))
            cycles[job.controller][cyl].append(verdict.get("limit_cycle"))
    return {"scenario": scenario.name, "metric": key, "runs": runs, "seed": seed,
            "gains": gains.name, "draw": draw, "plants": plants,
            "ranges": perturbation_table(base, draw),
            "values": values, "oscillation": oscillation, "limit_cycles": cycles,
            "summary": summarise(values, cycles, controllers), "errors": errors}


def _stats(values: list[float | None], prefix: str = "") -> dict:
    finite = np.array([v for v in values if v is not None], dtype=float)
    return {f"median{prefix}": float(np.median(finite)) if finite.size else None,
            f"p90{prefix}": float(np.percentile(finite, 90)) if finite.size else None,
            f"max{prefix}": float(finite.max()) if finite.size else None}


def summarise(values: dict, cycles: dict, controllers=CONTROLLERS) -> dict:
    """Per controller and cylinder: ``limit_cycles`` (runs in which that rod was in a limit
    cycle), ``median``/``p90``/``max`` of the metric over the healthy runs (neither rod in a
    limit cycle) and ``median_all``/``p90_all``/``max_all`` over every run with a value,
    ``without_value`` (runs without a metric) and ``best_share``: the share of runs in which
    the controller had the smallest metric of all controllers on that plant, a run without a
    value or in a limit cycle counting as never the best.

    ``values[c][cyl]`` and ``cycles[c][cyl]`` are lists over the runs (metric or None;
    True, False or None).
    """
    controllers = list(controllers)
    runs = len(values[controllers[0]][CYLINDERS[0]])
    healthy = {c: [not any(cycles[c][cyl][i] for cyl in CYLINDERS) for i in range(runs)]
               for c in controllers}
    out: dict = {c: {} for c in controllers}
    for cyl in CYLINDERS:
        ranked = [{o: math.inf if values[o][cyl][i] is None or not healthy[o][i]
                   else values[o][cyl][i] for o in controllers} for i in range(runs)]
        for c in controllers:
            own = values[c][cyl]
            wins = sum(row[c] < math.inf and row[c] == min(row.values()) for row in ranked)
            out[c][cyl] = {
                "limit_cycles": sum(bool(v) for v in cycles[c][cyl]),
                **_stats([v for v, ok in zip(own, healthy[c]) if ok]),
                **_stats(own, "_all"),
                "without_value": sum(v is None for v in own),
                "best_share": wins / runs if runs else None}
    return out


def runs_table(study: dict) -> tuple[list[str], list[list]]:
    """Columns and rows of runs.csv: the drawn parameters, and per controller and cylinder
    each run's metric, sustained oscillation [mm/s] and limit-cycle verdict (1 or 0)."""
    runs = [(c, cyl) for c in study["values"] for cyl in CYLINDERS]
    drawn_keys = [r["parameter"].split(".") for r in study["ranges"]]
    cols = (["run"] + [r["parameter"] for r in study["ranges"]]
            + [f"{c}_{cyl}_{name}" for c, cyl in runs
               for name in (study["metric"], "oscillation_mm_s", "limit_cycle")])
    rows = []
    for i, plant in enumerate(study["plants"]):
        drawn = [getattr(getattr(plant, table), key) for table, key in drawn_keys]
        per_run = []
        for c, cyl in runs:
            cycle = study["limit_cycles"][c][cyl][i]
            per_run += [study["values"][c][cyl][i], study["oscillation"][c][cyl][i],
                        None if cycle is None else int(cycle)]
        rows.append([i] + drawn + ["" if v is None else v for v in per_run])
    return cols, rows
