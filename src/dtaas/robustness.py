"""Monte Carlo robustness study: every controller on the same perturbed plants.

Run ``i`` draws a plant within the ranges of model.md sec. 4 from the seed ``(seed, i)``
(:func:`dtaas.batch.perturbed_params`) and gives every controller that plant and the same
sensor noise (common random numbers), while the controllers keep the nominal design model.
The study reports, per controller and cylinder, the distribution of the scenario's paper
metric and how often each controller was the best on the same plant.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .batch import PERTURBATION_RANGES, Job, perturbed_params, run_batch
from .control.gains import GainSet
from .experiment import CONTROLLERS
from .metrics import PRIMARY_KEYS
from .params import Params
from .plant.layout import CYLINDERS
from .scenario import Scenario


def draw_plants(base: Params, runs: int, seed: int) -> list[Params]:
    """The perturbed plants of a study: run ``i`` from the seed ``(seed, i)``."""
    return [perturbed_params(base, np.random.default_rng([seed, i])) for i in range(runs)]


def robustness_study(scenario: Scenario, controllers=CONTROLLERS, *, runs: int, seed: int,
                     gains: GainSet, base: Params, workers: int | None = None,
                     progress: Callable[[int, int], None] | None = None) -> dict:
    """Run the study; returns ``{"metric", "plants", "values", "summary"}``.

    ``values[c][cyl]`` is the list of the paper metric per run (None: never settled or the
    run failed); ``summary[c][cyl]`` its median, 90th percentile, maximum, count of runs
    without a value, and the share of runs in which ``c`` was the best controller.
    """
    plants = draw_plants(base, runs, seed)
    jobs = [Job(scenario, c, plants[i], gains, seed + i, base)
            for i in range(runs) for c in controllers]
    out = run_batch(jobs, workers, progress=progress)
    key = PRIMARY_KEYS[scenario.paper_window().primary]
    values = {c: {cyl: [] for cyl in CYLINDERS} for c in controllers}
    errors = []
    for job, res in zip(jobs, out):
        if res["error"] is not None:
            errors.append(res["error"])
        for cyl in CYLINDERS:
            v = None if res["error"] is not None else res["metrics"][cyl][key]
            values[job.controller][cyl].append(v)
    summary = {c: {cyl: _summary(values, c, cyl, controllers) for cyl in CYLINDERS}
               for c in controllers}
    return {"scenario": scenario.name, "metric": key, "runs": runs, "seed": seed,
            "gains": gains.name, "plants": plants, "values": values, "summary": summary,
            "errors": errors}


def _summary(values: dict, c: str, cyl: str, controllers) -> dict:
    own = values[c][cyl]
    finite = np.array([v for v in own if v is not None], dtype=float)
    wins = 0
    for i in range(len(own)):
        row = [values[o][cyl][i] for o in controllers]
        row = [math.inf if v is None else v for v in row]
        wins += own[i] is not None and row[list(controllers).index(c)] == min(row)
    return {"median": float(np.median(finite)) if finite.size else None,
            "p90": float(np.percentile(finite, 90)) if finite.size else None,
            "max": float(finite.max()) if finite.size else None,
            "without_value": len(own) - int(finite.size),
            "best_share": wins / len(own) if own else None}


def runs_table(study: dict) -> tuple[list[str], list[list]]:
    """Columns and rows of runs.csv: the drawn parameters and each run's metric."""
    params = [f"{t}.{k}" for t, k in PERTURBATION_RANGES] + ["valve.port_area"]
    cols = ["run"] + params + [f"{c}_{cyl}_{study['metric']}" for c in study["values"]
                               for cyl in CYLINDERS]
    rows = []
    for i, plant in enumerate(study["plants"]):
        drawn = [getattr(getattr(plant, p.split(".")[0]), p.split(".")[1]) for p in params]
        metric = [study["values"][c][cyl][i] for c in study["values"] for cyl in CYLINDERS]
        rows.append([i] + drawn + ["" if v is None else v for v in metric])
    return cols, rows
