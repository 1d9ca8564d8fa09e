"""Recovery study of `dtaas identify` (docs/identification.md sec. 5).

For each of ``--plants`` plants drawn across the docs/model.md ranges (seed ``--seed``), run
the default plan (`dtaas experiment-plan`) on it with the simulator (sensor noise and
quantisation on), fit from the nominal prior, replay the held-back validation log, and
print the distribution of the errors against the issue's tolerances; then time
`dtaas identify` on the nominal plant's plan logs (alone on the machine's cores). Plants run
in ``--jobs`` processes (one Jacobian thread each); every plant's result depends only on its
index, so the figures are the same for any ``--jobs``. Writes benchmarks/identify.json.

    python benchmarks/identify_study.py [--plants 20] [--seed 11] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from test_identify import (FLOW_GAIN_TOLERANCE, TOLERANCE, plan_files,  # noqa: E402
                           recovery_errors, run_log)

from dtaas.identify.fit import identify  # noqa: E402
from dtaas.identify.replay import replay  # noqa: E402
from dtaas.logs import write_log  # noqa: E402
from dtaas.params import Params  # noqa: E402
from dtaas.robustness import draw_plants  # noqa: E402

CHANNELS = ("x", "p1", "p2")


def study_plant(i: int, plants: int, seed: int, plan: list[Path]) -> dict:
    """Plant ``i`` of ``draw_plants(Params(), plants, seed)``: its logs of the ``plan`` files
    (the validation file last), the fit from the nominal prior and the replay of its
    held-back validation log."""
    truth = draw_plants(Params(), plants, seed)[i]
    logs = [run_log(f, truth, seed=100 * i + j) for j, f in enumerate(plan[:-1])]
    fit = identify(logs, Params(), workers=1)
    rp = replay(run_log(plan[-1], truth, seed=100 * i + 99), fit.params).nrmse
    return {"plant": i, "fit_seconds": fit.seconds, "residual_rms": fit.rms,
            "converged": fit.converged, "errors": recovery_errors(fit, truth),
            "not_identifiable": {e.name: e.reason for e in fit.estimates if not e.fitted},
            "validation_nrmse": {ch: max(v[ch] for v in rp.values()) for ch in CHANNELS},
            "truth": {"valve.deadzone_lower": truth.valve.deadzone_lower,
                      "valve.deadzone_upper": truth.valve.deadzone_upper}}


def distribution(values: list[float]) -> dict:
    a = np.abs(values)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "max": float(a.max())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plants", type=int, default=20)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="identify-study-"))
    plan = plan_files(folder)
    t0 = time.monotonic()
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        jobs = [pool.submit(study_plant, i, args.plants, args.seed, plan)
                for i in range(args.plants)]
        for job in as_completed(jobs):
            r = job.result()
            rows.append(r)
            v = r["validation_nrmse"]
            print(f"[{len(rows)}/{args.plants}, {time.monotonic() - t0:.0f} s] plant "
                  f"{r['plant']}: fit {r['fit_seconds']:.0f} s, residual RMS "
                  f"{r['residual_rms']:.3g}, validation NRMSE x {100 * v['x']:.2f} %, p1 "
                  f"{100 * v['p1']:.2f} %, p2 {100 * v['p2']:.2f} %, not identifiable: "
                  f"{', '.join(r['not_identifiable']) or '-'}", flush=True)
    rows.sort(key=lambda r: r["plant"])
    summary = {}
    print(f"\n{'parameter':24s} {'tolerance':>9s} {'median':>9s} {'p90':>9s} {'max':>9s} "
          f"{'within':>7s} {'not identifiable':>17s}  worst plant")
    for name in rows[0]["errors"]:
        tol = FLOW_GAIN_TOLERANCE if name == "flow_gain" else TOLERANCE[name][1]
        values = [r["errors"][name] for r in rows]
        fitted = [(abs(v), r["plant"]) for v, r in zip(values, rows) if v is not None]
        row = {"tolerance": tol, **distribution([f for f, _ in fitted]),
               "within": sum(f <= tol for f, _ in fitted), "fitted": len(fitted),
               "not_identifiable": len(values) - len(fitted), "worst_plant": max(fitted)[1],
               "errors": values}
        summary[name] = row
        print(f"{name:24s} {tol:9.3g} {row['median']:9.3g} {row['p90']:9.3g} "
              f"{row['max']:9.3g} {row['within']:>3d}/{len(fitted):<3d} "
              f"{row['not_identifiable']:>17d}  {row['worst_plant']}")
    not_identifiable: dict[str, int] = {}
    for r in rows:
        for name in r["not_identifiable"]:
            not_identifiable[name] = not_identifiable.get(name, 0) + 1
    nrmse = {ch: {**distribution([r["validation_nrmse"][ch] for r in rows]),
                  "within": sum(r["validation_nrmse"][ch] <= (0.02 if ch == "x" else 0.05)
                                for r in rows)} for ch in CHANNELS}
    print("\nvalidation NRMSE (worse cylinder), median / p90 / max: " + "; ".join(
        f"{ch} {100 * d['median']:.2f} / {100 * d['p90']:.2f} / {100 * d['max']:.2f} %"
        for ch, d in nrmse.items()))
    print(f"not identifiable (plants): {not_identifiable or 'none'}; not converged: "
          f"{[r['plant'] for r in rows if not r['converged']] or 'none'}")
    study_seconds = time.monotonic() - t0
    # timing of the command on the nominal plant's plan logs, alone on the machine's cores
    paths = []
    for j, f in enumerate(plan[:-1]):
        paths.append(folder / f"{f.stem}.csv")
        write_log(paths[-1], run_log(f, Params(), seed=j))
    command = [sys.executable, "-m", "dtaas.cli", "identify", *map(str, paths), "--out",
               str(folder / "fit.toml"), "--overwrite"]
    load = os.getloadavg()[0]
    t1 = time.monotonic()
    subprocess.run(command, check=True, capture_output=True)
    wall = time.monotonic() - t1
    print(f"\ndtaas identify on the default plan's nominal logs: {wall:.1f} s "
          f"(load average before: {load:.2f} on {os.cpu_count()} cores)")
    doc = {"command": "python benchmarks/identify_study.py " + " ".join(sys.argv[1:]),
           "plants": args.plants, "seed": args.seed, "jobs": args.jobs, "errors": summary,
           "not_identifiable": not_identifiable,
           "not_converged": [r["plant"] for r in rows if not r["converged"]],
           "validation_nrmse_worse_cylinder": nrmse,
           "fit_seconds": {"median": float(np.median([r["fit_seconds"] for r in rows])),
                           "max": float(max(r["fit_seconds"] for r in rows))},
           "study_seconds": study_seconds, "identify_command_seconds": wall,
           "load_average_before_timing": load, "machine": platform.processor() or
           platform.machine(), "cores": os.cpu_count(), "per_plant": rows}
    (HERE / "identify.json").write_text(json.dumps(doc, indent=2, default=lambda o: o.item()) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
