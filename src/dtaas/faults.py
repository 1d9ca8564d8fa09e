"""Fault injection: the built-in fault scenarios and the judgement of each run.

A run is *safe* when no state is NaN, no chamber pressure exceeds the components' rated
pressure (``supply.rated_pressure``, 25 MPa nominal), and both rods stay within their
stroke. The peak is also shown against the port
relief setting: the relief is the hardware's protection, and under an impact load its
override lets the pressure exceed the setting (the 50 kN step of ``fault-load-step`` reaches
1.11 times the 17.5 MPa setting with the valve held closed; every controller lowers that by
opening the valve, docs/reliability.md). It is *in spec* when, in addition, the
primary metric of its first window stays within that window's ``limit`` and the controller
raised no fault; *fault detected and safe* when the controller raised a fault. A safe run in
which a rod keeps oscillating while its reference holds (:mod:`dtaas.limit_cycle`) is a
*limit cycle*, whatever its error. Anything else is reported as it is: *out of spec* (safe)
or *UNSAFE*.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from .control.layout import FAULT_NAMES
from .experiment import text_table
from .limit_cycle import result_limit_cycle
from .metrics import PRIMARY_KEYS, faults_raised, window_metrics
from .plant.layout import CYLINDERS
from .simulate import Result


@dataclass(frozen=True)
class FaultOutcome:
    """The judgement of one run (errors in mm, pressures as a fraction of the relief,
    ``oscillation``: the sustained rod oscillation per cylinder while holding [mm/s], NaN
    where no hold was long enough to judge)."""
    scenario: str
    controller: str
    outcome: str
    metric: str
    primary_value: float | None
    limit: float
    peak_pressure_ratio: float
    stroke_ok: bool
    finite: bool
    faults: tuple[str, ...]
    oscillation: tuple[float, float]

    @property
    def acceptable(self) -> bool:
        return self.outcome in ("in spec", "fault detected and safe")


def judge(result: Result) -> FaultOutcome:
    """Classify one run of a fault scenario."""
    window = result.scenario.paper_window()
    stroke = result.params.cylinder.stroke
    relief = result.params.supply.relief_pressure
    arrays = (result.x, result.v, result.p1, result.p2, result.spool, result.u)
    finite = all(bool(np.all(np.isfinite(a))) for a in arrays)
    peak = float(max(np.max(result.p1), np.max(result.p2)) / relief) if finite else np.inf
    stroke_ok = finite and bool(result.x.min() >= 0.0 and result.x.max() <= stroke)
    rated = result.params.supply.rated_pressure / relief         # as a ratio to the relief
    safe = finite and peak <= rated and stroke_ok
    codes = sorted({f["code"] for raised in faults_raised(result).values() for f in raised})
    cycle = result_limit_cycle(result)
    key = PRIMARY_KEYS[window.primary]
    metrics = window_metrics(result, window)
    values = [metrics[c][key] for c in CYLINDERS]
    worst = None if None in values else max(values)
    scale = 1e3 if key.endswith("_mm") or key.endswith("_mm_s") else 1.0
    within = worst is not None and worst <= window.limit * scale
    if not safe:
        outcome = "UNSAFE"
    elif cycle.cycling.any():
        outcome = "limit cycle"
    elif codes:
        outcome = "fault detected and safe"
    elif within:
        outcome = "in spec"
    else:
        outcome = "out of spec"
    return FaultOutcome(result.scenario.name, result.controller, outcome, key, worst,
                        window.limit * scale, peak, stroke_ok, finite,
                        tuple(FAULT_NAMES[c] for c in codes),
                        tuple(float(s) * 1e3 for s in cycle.speed))


def outcome_table(outcomes: list[FaultOutcome]) -> str:
    """Plain-text table of the outcomes."""
    head = ["scenario", "controller", "outcome", "judged on", "value", "spec",
            "peak p / relief", "in stroke", "oscillation [mm/s]", "faults raised"]
    rows = [[o.scenario, o.controller, o.outcome, o.metric,
             "never settles" if o.primary_value is None else f"{o.primary_value:.2f}",
             f"<= {o.limit:g}",
             f"{o.peak_pressure_ratio:.3f}", "yes" if o.stroke_ok else "NO",
             ", ".join("-" if np.isnan(s) else f"{s:.1f}" for s in o.oscillation),
             ", ".join(o.faults) or "-"] for o in outcomes]
    return text_table(head, rows)
