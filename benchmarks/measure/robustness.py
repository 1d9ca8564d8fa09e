"""``robustness_runs_per_s``: the Monte Carlo study of ``dtaas robustness target --runs 300``
in a fresh process, as the command runs it.

A run is what the study counts as one (``--runs``): one drawn plant with all three
controllers on it, so three closed-loop runs of ``target``; ``robustness_controller_runs_per_s``
counts the controller-plant pairs (what ``batch_runs_per_s`` and the command's progress bar
count)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from dtaas import load_scenario, simulate

from .common import CONTROLLER, SCENARIO, Settings

COMMAND = "dtaas robustness target --runs 300"

_STUDY = """
import json, sys, time
from dtaas.cli import robustness as command
from dtaas.control.gains import load_gains
from dtaas.params import load_params
from dtaas.robustness import robustness_study
from dtaas.scenario import load_scenario
default = {p.name: p.default for p in command.params}
base = load_params(default["params_file"])
sc = load_scenario(sys.argv[1], base)
w0 = time.perf_counter()
study = robustness_study(sc, runs=int(sys.argv[2]), seed=default["seed"],
                         gains=load_gains(default["gains"]), base=base,
                         workers=default["workers"])
print(json.dumps({"wall_s": time.perf_counter() - w0, "runs": study["runs"],
                  "controllers": len(study["summary"]), "errors": len(study["errors"])}))
"""


def _study(runs: int) -> dict:
    """Wall time [s] of the study on the local cores, from drawing the plants to the
    summary (the pool's start included, the imports and the output files not)."""
    simulate(load_scenario(SCENARIO), CONTROLLER)           # the compile cache is filled
    env = dict(os.environ)
    env.pop("DTAAS_SCHEDULER", None)
    env.pop("NUMBA_DISABLE_JIT", None)
    proc = subprocess.run([sys.executable, "-c", _STUDY, SCENARIO, str(runs)], env=env,
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure(settings: Settings) -> dict:
    """The 300-run study (10 runs with ``quick``) [runs/s]."""
    st = _study(10 if settings.quick else 300)
    wall = st["wall_s"]
    return {"results": {"robustness_runs_per_s": st["runs"] / wall,
                        "robustness_controller_runs_per_s":
                            st["runs"] * st["controllers"] / wall,
                        "robustness_s": wall, "robustness_runs": st["runs"],
                        "robustness_command": COMMAND},
            "details": {"robustness": {**st, "command": COMMAND}}}
