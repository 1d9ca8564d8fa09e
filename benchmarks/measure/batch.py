"""``batch_runs_per_s``: perturbed-plant runs through ``dtaas.batch.run_batch`` on every
available core."""

from __future__ import annotations

import numpy as np

from dtaas.batch import Job, available_cores, perturbed_params, run_batch

from .common import CONTROLLER, SCENARIO, Settings, clock


def _batches(settings: Settings, n_jobs: int, workers: int) -> dict:
    """Batches of ``n_jobs`` perturbed-plant runs: the first includes starting the pool's
    fork server (once per process: imports and loading the compiled loop); the next three
    run on the started server (new workers fork from it warm): the sustained throughput is
    their median."""
    params = settings.params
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


def measure(settings: Settings) -> dict:
    """160 runs (16 with ``quick``, or ``settings.jobs``) [runs/s]."""
    b = _batches(settings, settings.jobs or (16 if settings.quick else 160), available_cores())
    return {"results": {"batch_runs_per_s": b["runs_per_s"],
                        "batch_runs_per_s_first_batch": b["runs_per_s_first_batch"],
                        "batch_jobs": b["jobs"], "batch_workers": b["workers"],
                        "batch_cpu_per_run_s": b["cpu_per_job_s"],
                        "batch_runs_per_s_cpu_bound": b["cpu_bound_runs_per_s"]},
            "details": {"batch": b}}
