"""``identify_s``: ``dtaas identify`` on the default plan's logs of the nominal plant, as a
user runs it (issue 11's target: at most 60 s on two cores)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dtaas.identify.plan import experiments, scenario_text
from dtaas.logs import log_from_result, write_log
from dtaas.scenario import load_scenario
from dtaas.simulate import simulate

from .common import Settings

COMMAND = "dtaas identify LOG... --out fit.toml (the default plan's logs, nominal plant)"


def plan_logs(folder: Path, params) -> list[Path]:
    """The default plan's identification experiments run on ``params`` with the simulator
    (noise on, seed = the experiment's index), written as rig logs into ``folder``."""
    paths = []
    for j, e in enumerate(experiments(params)):
        plan = folder / f"{e.name}.toml"
        plan.write_text(scenario_text(e), encoding="utf-8")
        sc = load_scenario(plan, params)
        paths.append(folder / f"{e.name}.csv")
        write_log(paths[-1], log_from_result(simulate(sc, sc.controller, params=params,
                                                      seed=j)))
    return paths


def time_identify(paths: list[Path], out: Path) -> dict:
    """Wall time [s] of the command in a fresh process, and the load average before it."""
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "dtaas.cli", "identify", *map(str, paths), "--out",
                    str(out), "--overwrite"], check=True, capture_output=True)
    return {"wall_s": time.perf_counter() - t0, "load_average_before": load}


def measure(settings: Settings) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        paths = plan_logs(folder, settings.params)
        if settings.quick:
            paths = paths[:1]
        t = time_identify(paths, folder / "fit.toml")
    return {"results": {"identify_s": t["wall_s"], "identify_command": COMMAND},
            "details": {"identify": {**t, "logs": len(paths), "command": COMMAND}}}
