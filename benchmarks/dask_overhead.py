"""Batch throughput on a 2-worker dask LocalCluster against the local process pool.

    python benchmarks/dask_overhead.py          # about 1 minute on 2 cores

The same 300 runs (100 drawn plants x PID, SMC, ASMC on ``target``, tuned gains) through
:func:`dtaas.batch.run_batch` with ``workers=2`` and with ``scheduler=`` a LocalCluster of
two single-threaded worker processes; each timed twice after a warm-up batch, the best kept.
Prints runs/s of both, their ratio, and whether the results are identical.
"""

from __future__ import annotations

import time

import numpy as np
from distributed import LocalCluster

from dtaas import Params
from dtaas.batch import Job, perturbed_params, run_batch


def main() -> None:
    base = Params()
    plants = [perturbed_params(base, np.random.default_rng([0, i])) for i in range(100)]
    jobs = [Job("target", c, p, "tuned", i, base) for i, p in enumerate(plants)
            for c in ("pid", "smc", "asmc")]

    def best_rate(**kw) -> tuple[float, list]:
        run_batch(jobs[:20], **kw)                      # warm-up: pools, compile caches
        times, out = [], None
        for _ in range(2):
            t0 = time.perf_counter()
            out = run_batch(jobs, **kw)
            times.append(time.perf_counter() - t0)
        return len(jobs) / min(times), out

    local, a = best_rate(workers=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        remote, b = best_rate(workers=2, scheduler=cluster.scheduler_address)
    same = all(x["metrics"] == y["metrics"] for x, y in zip(a, b))
    print(f"local pool: {local:.1f} runs/s; LocalCluster (2 workers): {remote:.1f} runs/s; "
          f"ratio {remote / local:.2f} (target >= 0.80); identical results: {same}")


if __name__ == "__main__":
    main()
