"""``tune_s``: the tuning of the paper's three controllers, what ``dtaas tune --controllers
pid,smc,asmc --out FILE`` does (``dtaas.tuning.tune_all``: its default budget and seed, every
core): the figure issue 13 asks to halve. The default command also tunes the ADRC."""

from __future__ import annotations

import os

from dtaas.tuning import DEFAULT_BUDGET, DEFAULT_SEED, tune_all

from .common import Settings, clock

CONTROLLERS = ("pid", "smc", "asmc")
COMMAND = "dtaas tune --controllers pid,smc,asmc --out FILE"


def measure(settings: Settings) -> dict:
    """Wall time [s] of one tuning at the default budget (24 evaluations per controller, the
    initial population only, with ``quick``); writing the gain file is not timed."""
    budget = 24 if settings.quick else DEFAULT_BUDGET
    workers = os.cpu_count() or 1
    t, _ = clock(tune_all, budget, DEFAULT_SEED, None, workers, CONTROLLERS,
                 params=settings.params)
    return {"results": {"tune_s": t["wall_s"], "tune_budget": budget, "tune_seed": DEFAULT_SEED,
                        "tune_command": COMMAND},
            "details": {"tune": {**t, "budget": budget, "seed": DEFAULT_SEED,
                                 "workers": workers, "controllers": list(CONTROLLERS),
                                 "command": COMMAND}}}
