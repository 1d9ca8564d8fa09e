"""Tuning of the PID, SMC and ASMC gains: one method, the same effort, the same constraints.

The method (docs/tuning.md):

* **Search.** Differential evolution (``scipy.optimize.differential_evolution``, strategy
  ``best1bin``, deferred updating, no gradient polish) over each controller's free gains, in
  log space for every positive gain. Every controller gets the same budget of cost
  evaluations, the same population size and the same seed; the initial population is a
  Latin hypercube of the same size plus the paper's point (clipped to the bounds).
* **Objective.** The tuning scenarios of :data:`TUNING_SCENARIOS` (written for tuning, none of
  them a built-in scenario): a mixed-direction step, a sine at 0.25 Hz, smooth moves at
  0.15 m/s and a hold under four disturbances. The cost is the mean over scenarios and
  cylinders of ``ln(MAE / 1 mm)``: the log of the geometric-mean absolute error, so that every
  scenario counts by its relative improvement and no normalisation constant has to be chosen.
* **Constraints** (as penalties; all of them checked again on the rounded gains that ship):
  the loops on the linearised truth model (:func:`design_margins`, :mod:`dtaas.linear`:
  both chambers, the platform and its load resonance, the spools, the computation delay, the
  other cylinder's loop closed) are stable with phase margin >= 45 deg and gain margin
  >= 6 dB at every operating point (both cylinders, extending and retracting, at a hold and
  moving), for the SMC and ASMC at every slope of the reaching terms over ``|s|`` from 0 to
  valve saturation, and for the ASMC with its dead-zone inverse at the peak of the
  composite's gain as well. Chattering ``mean |u[k] - u[k-1]|`` <= 0.05 V per sample on
  every tuning scenario with sensor noise. The detuned-plant check (in :func:`evaluate`,
  plant :func:`detuned_params`): the same gains, designed for the nominal plant, on a plant
  with a softer oil, a lower supply, a wider dead zone, twice the friction and 1.5 times the
  mass must stay fault-free, settle, keep its error bounded, respect the chattering limit
  and show no sustained limit cycle.

``dtaas tune --out PATH`` tunes and writes a gain file (:func:`tune_all`,
:func:`write_tuned_set`); ``python -m dtaas.tuning --ablation JSON`` tunes the ablation
variants, ``--verify-report GAINS`` and ``--report`` print the tables of docs/tuning.md.
"""

from __future__ import annotations

import argparse
import copy
import functools
import datetime
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .control.design import pack_design
from .control.gains import SCHEMA, GainSet, load_gains
from .control.layout import KINDS
from .errors import InputError
from .params import Params
from .limit_cycle import limit_cycle
from .linear import (LoopMargins, OperatingPoint, dead_zone_composite_gain_range, fast_margins,
                     operating_points, surface_slopes)
from .plant.layout import N_CYL_STATE, V, X
from .scenario import Scenario, _parse
from .simulate import prepare, run_prepared

CONTROLLERS = ("pid", "smc", "asmc")

# --- constraints --------------------------------------------------------------------------
PM_MIN_DEG = 45.0          # phase margin of the loops on the linearised truth model
GM_MIN_DB = 6.0            # gain margin (both ways: the gain may double or halve)
CHATTER_MAX_V = 0.05       # mean |u[k] - u[k-1]| per sample, each tuning scenario, noise on
SETTLE_BAND_M = 2.0e-3     # detuned plant: max |e| over the last second of every hold
DETUNED_MAX_RATIO = 2.0    # detuned plant: max |e| <= ratio * nominal max |e| + allowance
DETUNED_MAX_ALLOW_M = 2.0e-3
DETUNED_FACTORS: dict[str, dict[str, float]] = {     # the tuned-for plant's value times
    "fluid": {"bulk_modulus": 0.7},                     # 1.0e9 -> 0.7e9 Pa nominal
    "supply": {"supply_pressure": 0.75},                # 16 -> 12 MPa nominal
    "valve": {"deadzone_lower": 1.3, "deadzone_upper": 1.3},   # dead zone +30 %
    "friction": {"coulomb": 2.0, "viscous": 2.0},       # friction x2
    "platform": {"mass": 1.5, "pitch_inertia": 1.5},    # mass x1.5
    "cylinder": {"piston_mass": 1.5},
}
PENALTY_WEIGHT = 10.0      # cost per unit of relative constraint violation
SURFACE_POINTS = 4         # |s| grid of a sliding law's margins (plus 0 and the layer's edge)
INFEASIBLE_BASE = 20.0     # cost floor of a candidate not simulated (margins violated);
                           # above any feasible cost (ln(MAE/1 mm) = 20 is 500 km)

# --- budget -------------------------------------------------------------------------------
POPULATION = 24
DEFAULT_BUDGET = 1440      # cost evaluations per controller (population x generations)
DEFAULT_SEED = 1

# --- search space: (key, low, high, log) in the gain file's units ---------------------------
SEARCH_SPACE: dict[str, tuple[tuple[str, float, float, bool], ...]] = {
    "pid": (("kp", 0.02, 20.0, True),                  # V/mm
            ("ki", 0.005, 50.0, True),                 # V/(mm s)
            ("kd", 1.0e-5, 0.1, True),                 # V s/mm
            ("velocity_feedforward", 0.0, 0.2, False)),  # V s/mm (1/g is about 0.037)
    "smc": (("k1", 0.05, 50.0, True),                  # 1/s
            ("k2+k3", 0.5, 300.0, True),               # 1/s, shipped as k2 = k3 = half
            ("eps", 0.01, 100.0, True),                # mm/s
            ("phi", 0.05, 10.0, True)),                # mm
    "asmc": (("k1", 0.05, 50.0, True),                 # 1/s
             ("k3", 0.5, 300.0, True),                 # 1/s
             ("k2", 0.01, 100.0, True),                # 1/(mm^beta s)
             ("eps", 0.01, 100.0, True),               # mm^(1-alpha)/s
             ("gamma", 0.1, 1.0e4, True),              # 1/s^2
             ("dead_zone_width", 0.1, 1.5, True)),     # V (sets the composite's gain peak)
}
# Gains held fixed (the rest of each section keeps the paper set's value and completion).
# SMC: k2 and k3 enter the law only as (k2 + k3) s: their sum is tuned, k2 = k3 = sum / 2.
FIXED: dict[str, dict[str, Any]] = {"pid": {}, "smc": {}, "asmc": {}}
TIED = {"k2+k3": ("k2", "k3")}
# Ablation variants, tuned by the same method: name -> (controller, overrides, keys not tuned)
VARIANTS: dict[str, tuple[str, dict[str, Any], tuple[str, ...]]] = {
    "pid": ("pid", {}, ()),
    "smc": ("smc", {}, ()),
    "asmc": ("asmc", {}, ()),
    "pid-no-ff": ("pid", {"velocity_feedforward": 0.0}, ("velocity_feedforward",)),
    "asmc-no-dz": ("asmc", {"dead_zone_compensation": False}, ("dead_zone_width",)),
    "asmc-no-observer": ("asmc", {"observer": False}, ("gamma",)),
    "asmc-no-dz-no-observer": ("asmc", {"dead_zone_compensation": False, "observer": False},
                               ("gamma", "dead_zone_width")),
}
FIXED_NOTES: dict[str, str] = {
    "pid": "derivative_filter = 0.01 s (paper completion)",
    "smc": "k2 = k3 (only k2 + k3 enters the law; their sum is tuned), pressure_filter = "
           "0.2 s",
    "asmc": "phi = 1 mm, alpha = beta = 0.6, pressure_filter = 0.2 s, sigma and the RBF "
            "structure as in the paper set",
}


# ------------------------------------------------------------------------- tuning scenarios

def _tuning_scenario_data() -> list[dict[str, Any]]:
    """The tuning scenarios, as scenario-file dicts (docs/scenarios.md format)."""
    return [
        {"name": "tune-step", "duration": 4.0,
         "description": "30 mm extension (front), 60 mm retraction (rear) at 0.5 s",
         "reference": {"frame": "cylinders",
                       "front": {"kind": "step", "initial": 0.25, "final": 0.28, "time": 0.5},
                       "rear": {"kind": "step", "initial": 0.45, "final": 0.39, "time": 0.5}},
         "window": [{"name": "tune", "start": 0.5, "band": {"front": 6e-4, "rear": 1.2e-3}}]},
        {"name": "tune-sine", "duration": 8.0,
         "description": "0.25 Hz sine, 50 mm (front) and 70 mm (rear) amplitude",
         "reference": {"frame": "cylinders",
                       "front": {"kind": "sine", "offset": 0.35, "amplitude": 0.05,
                                 "frequency": 0.25},
                       "rear": {"kind": "sine", "offset": 0.45, "amplitude": 0.07,
                                "frequency": 0.25, "phase": 1.0}},
         "window": [{"name": "tune", "start": 0.0, "band": 2e-3}]},
        {"name": "tune-move", "duration": 7.0,
         "description": "smooth moves at 0.15 m/s, 0.4 m/s^2, then a 2 s hold",
         "reference": {"frame": "cylinders",
                       "front": {"kind": "moves", "initial": 0.20, "max_velocity": 0.15,
                                 "max_acceleration": 0.4,
                                 "moves": [{"time": 0.5, "position": 0.50},
                                           {"time": 4.0, "position": 0.40}]},
                       "rear": {"kind": "moves", "initial": 0.60, "max_velocity": 0.15,
                                "max_acceleration": 0.4,
                                "moves": [{"time": 0.5, "position": 0.25},
                                          {"time": 4.0, "position": 0.35}]}},
         "window": [{"name": "tune", "start": 0.0, "band": 2e-3}]},
        {"name": "tune-disturbance", "duration": 8.0,
         "description": "hold; spool null shift +/-0.10 (0.5-2 s), 8 kN load on the front "
                        "rod (from 3 s), 3 L/min leak on the rear (5-6 s)",
         "reference": {"frame": "cylinders",
                       "front": {"kind": "constant", "value": 0.30},
                       "rear": {"kind": "constant", "value": 0.50}},
         "disturbance": [
             {"channel": "spool_offset", "cylinder": "front", "shape": "pulse",
              "amplitude": 0.10, "start": 0.5, "stop": 2.0},
             {"channel": "spool_offset", "cylinder": "rear", "shape": "pulse",
              "amplitude": -0.10, "start": 0.5, "stop": 2.0},
             {"channel": "force", "cylinder": "front", "shape": "step",
              "amplitude": -8000.0, "start": 3.0},
             {"channel": "leak", "cylinder": "rear", "shape": "pulse",
              "amplitude": 5.0e-5, "start": 5.0, "stop": 6.0}],
         "window": [{"name": "tune", "start": 0.5, "band": 2e-3}]},
    ]


TUNING_SCENARIOS = tuple(d["name"] for d in _tuning_scenario_data())
# scenarios that end in a hold of at least one second (the detuned plant must settle there)
_ENDS_IN_HOLD = {"tune-step", "tune-move", "tune-disturbance"}


def tuning_scenarios(params: Params | None = None) -> list[Scenario]:
    """The tuning scenarios, validated like any scenario file."""
    params = params or Params()
    return [_parse(d, f"tuning scenario {d['name']!r}", params) for d in _tuning_scenario_data()]


def detuned_params(base: Params | None = None) -> Params:
    """The detuned plant of the robustness check: ``base`` (default: nominal) with the
    factors of :data:`DETUNED_FACTORS`."""
    base = base or Params()
    return base.replace(**{table: {key: getattr(getattr(base, table), key) * factor
                                   for key, factor in keys.items()}
                           for table, keys in DETUNED_FACTORS.items()})


# ------------------------------------------------------------- linearised loop and margins

@dataclass(frozen=True)
class PointMargins:
    """Margins at one operating point, one composite dead-zone gain and, for a sliding law,
    one ``|s|`` [mm] with the reaching terms' slope there [1/s]."""
    op: OperatingPoint
    composite_gain: float
    surface_mm: float | None
    surface_slope: float | None
    margins: LoopMargins


def design_margins(controller: str, values: dict[str, Any], params: Params | None = None,
                   design: Params | None = None) -> tuple[LoopMargins, list[PointMargins]]:
    """Worst margins of a law's loops on the linearised truth model (:mod:`dtaas.linear`).

    Every operating point of :func:`~dtaas.linear.operating_points` (both cylinders, extend
    and retract, at a hold and moving), for a sliding law at every slope of its reaching terms
    over ``|s|`` from 0 to valve saturation (:func:`~dtaas.linear.surface_slopes`), and at both
    ends of the dead-zone composite's gain range above 0 (1 and its peak,
    :func:`~dtaas.linear.dead_zone_composite_gain_range`; PID and SMC: 1). The phase margin is
    the worst at gain 1; stability and the gain margin the worst over both gains, so
    ``GM >= 6 dB`` means the loop stays stable with the plant's gain doubled where the
    composite's slope peaks. Checking the two ends covers the gains between them as long as
    the loop is stable on an interval of gains that holds both (an assumption, not checked
    point by point). ``params`` is the plant, ``design`` what the laws believe (default: the
    plant).
    """
    params = params or Params()
    ops = operating_points(params)
    _, k_max = (dead_zone_composite_gain_range(values, params, design)
                if controller == "asmc" else (1.0, 1.0))
    gains = (1.0, k_max) if k_max > 1.0 else (1.0,)
    if controller == "pid":
        slopes = [(None, None)]
    else:
        fastest = max(op.design_speed for op in ops)
        slopes = surface_slopes(controller, values, fastest, n=SURFACE_POINTS)
    each = [PointMargins(op, kg, x, k, fast_margins(controller, values, params, op, k, kg,
                                                    design))
            for op in ops for kg in gains for x, k in slopes]
    at_one = [e.margins for e in each if e.composite_gain == 1.0]
    ms = [e.margins for e in each]
    worst = LoopMargins(stable=all(m.stable for m in ms),
                        phase_margin_deg=min(m.phase_margin_deg for m in at_one),
                        gain_margin_db=min(m.gain_margin_db for m in ms),
                        crossover_rad_s=max((m.crossover_rad_s for m in at_one
                                             if math.isfinite(m.crossover_rad_s)),
                                            default=math.nan),
                        phase_crossover_rad_s=min((m.phase_crossover_rad_s for m in ms
                                                   if math.isfinite(m.phase_crossover_rad_s)),
                                                  default=math.nan),
                        max_pole_radius=max(m.max_pole_radius for m in ms))
    return worst, each


# ------------------------------------------------------------------------------ evaluation

@dataclass
class Evaluation:
    """One candidate's cost and every constraint's value."""
    cost: float
    feasible: bool
    margins: LoopMargins
    simulated: bool = False
    mae_mm: dict[str, tuple[float, float]] = field(default_factory=dict)      # nominal
    chattering_v: dict[str, tuple[float, float]] = field(default_factory=dict)
    detuned: dict[str, dict[str, Any]] = field(default_factory=dict)
    violations: dict[str, float] = field(default_factory=dict)

    @property
    def geometric_mean_mae_mm(self) -> float:
        vals = [v for pair in self.mae_mm.values() for v in pair]
        return float(np.exp(np.mean(np.log(vals)))) if vals else math.nan


_CACHE: dict[tuple, Any] = {}
_CACHE_SIZE = 32


def _inputs(scenario: Scenario, params: Params, seed: int):
    """The loop inputs of a (scenario, plant, noise seed), prepared once per process."""
    key = (repr(scenario), repr(params), seed)
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = prepare(scenario, params, seed)
    return _CACHE[key]


@dataclass(frozen=True)
class RunSummary:
    mae: tuple[float, float]              # m, over the scenario's window
    max_abs: tuple[float, float]          # m, over the window
    last_second_max: tuple[float, float]  # m, max |e| over the last second
    chattering: tuple[float, float]       # V per sample, whole run
    fault: bool
    finite: bool
    limit_cycle: tuple[bool, bool] = (False, False)   # dtaas.limit_cycle, per cylinder


def run_summary(controller: str, gains: GainSet, scenario: Scenario, plant: Params,
                design: Params, seed: int) -> RunSummary:
    """Run one scenario and reduce it to what the cost and constraints need."""
    inp = _inputs(scenario, plant, seed)
    g = gains.vector(controller, design)
    d = pack_design(design)
    y, u, _, diag, _ = run_prepared(inp, KINDS[controller], np.stack([g, g]),
                                    np.stack([d, d]), plant)
    x = y[:, [X, N_CYL_STATE + X]]
    e = x - inp.x_ref
    w = scenario.windows[0]
    t = inp.t
    mae, mx, last, ch = [], [], [], []
    for i in range(2):
        m = t >= w.start[i] - 1e-12
        ei = e[m, i]
        mae.append(float(np.mean(np.abs(ei))))
        mx.append(float(np.max(np.abs(ei))))
        last.append(float(np.max(np.abs(e[t >= t[-1] - 1.0 + 1e-12, i]))))
        ch.append(float(np.mean(np.abs(np.diff(u[:, i])))))
    finite = bool(np.all(np.isfinite(y)) and np.all(np.isfinite(u)))
    if not finite:
        mae = mx = last = [math.inf, math.inf]
    cycling = limit_cycle(t, x, inp.x_ref, y[:, [V, N_CYL_STATE + V]], inp.v_ref).cycling
    return RunSummary(tuple(mae), tuple(mx), tuple(last), tuple(ch),
                      fault=bool(np.any(diag[:, :, 3] != 0.0)), finite=finite,
                      limit_cycle=(bool(cycling[0]), bool(cycling[1])))


@functools.lru_cache(maxsize=1)
def _paper() -> GainSet:
    """The paper set, read once per process (the base of every candidate)."""
    return load_gains("paper")


def gain_values(controller: str, x: dict[str, float], base: GainSet | None = None,
                overrides: dict[str, Any] | None = None) -> dict:
    """The full gain table ``values`` with one controller's section updated by ``x``.

    Without ``base`` the paper set supplies every gain that is not tuned, and :data:`FIXED`
    its fixed values; ``overrides`` (an ablation variant's switches) come last.
    """
    values = copy.deepcopy((base or _paper()).values)
    if base is None:
        values[controller].update(FIXED[controller])
    for key, v in x.items():
        if key in TIED:
            for k in TIED[key]:
                values[controller][k] = v / len(TIED[key])
        else:
            values[controller][key] = v
    values[controller].update(overrides or {})
    return values


def free_values(controller: str, section: dict[str, Any]) -> dict[str, float]:
    """A file section's values of the tuned keys (:data:`SEARCH_SPACE`; tied keys summed)."""
    return {key: (sum(section[k] for k in TIED[key]) if key in TIED else section[key])
            for key, *_ in SEARCH_SPACE[controller]}


def file_keys(controller: str) -> set[str]:
    """The file keys a controller's tuning sets."""
    out = set()
    for key, *_ in SEARCH_SPACE[controller]:
        out |= set(TIED.get(key, (key,)))
    return out


def evaluate(controller: str, x: dict[str, float] | None = None, *, params: Params | None = None,
             design: Params | None = None, seed: int = DEFAULT_SEED,
             base: GainSet | None = None, scenarios: list[Scenario] | None = None,
             full: bool = False, overrides: dict[str, Any] | None = None) -> Evaluation:
    """Cost and constraints of one candidate (``x``: free gains in the file's units; ``None``:
    the gains of ``base`` as they are) on the plant ``params`` (default: nominal), with the
    controllers believing ``design`` (default: the plant); the detuned check detunes the plant.

    Margins first: a candidate that violates them is not simulated (its cost is
    :data:`INFEASIBLE_BASE` plus the penalty). ``full`` simulates regardless.
    """
    params = params or Params()
    design = design or params
    values = gain_values(controller, x or {}, base, overrides)
    worst, _ = design_margins(controller, values[controller], params, design)
    viol: dict[str, float] = {}
    if not worst.stable:
        viol["linear loop unstable"] = 1.0 + worst.max_pole_radius
    pm, gm = worst.phase_margin_deg, worst.gain_margin_db
    if pm < PM_MIN_DEG:
        viol["phase margin"] = (PM_MIN_DEG - max(pm, -180.0)) / PM_MIN_DEG
    if gm < GM_MIN_DB:
        viol["gain margin"] = (GM_MIN_DB - gm) / GM_MIN_DB
    ev = Evaluation(cost=math.nan, feasible=False, margins=worst, violations=viol)
    if viol and not full:
        ev.cost = INFEASIBLE_BASE + PENALTY_WEIGHT * sum(viol.values())
        return ev
    gains = GainSet("candidate", values)
    scenarios = scenarios or tuning_scenarios(params)
    detuned = detuned_params(params)
    logs = []
    for sc in scenarios:
        nom = run_summary(controller, gains, sc, params, design, seed)
        det = run_summary(controller, gains, sc, detuned, design, seed)
        ev.mae_mm[sc.name] = tuple(v * 1e3 for v in nom.mae)
        ev.chattering_v[sc.name] = nom.chattering
        ev.detuned[sc.name] = {"limit_cycle": det.limit_cycle,
                               "mae_mm": tuple(v * 1e3 for v in det.mae),
                               "max_abs_mm": tuple(v * 1e3 for v in det.max_abs),
                               "nominal_max_abs_mm": tuple(v * 1e3 for v in nom.max_abs),
                               "last_second_max_mm": tuple(v * 1e3 for v in det.last_second_max),
                               "chattering_v": det.chattering, "fault": det.fault,
                               "finite": det.finite}
        logs += [math.log(max(v, 1e-9) * 1e3) for v in nom.mae]
        tag = sc.name
        if not (nom.finite and det.finite) or nom.fault or det.fault:
            viol[f"{tag}: non-finite or fault"] = 10.0
            continue
        for i in range(2):
            cyl = ("front", "rear")[i]
            for plant, run in (("nominal", nom), ("detuned", det)):
                if run.limit_cycle[i]:
                    viol[f"{tag} {cyl}: {plant} limit cycle"] = 1.0
            over = max(nom.chattering[i], det.chattering[i]) / CHATTER_MAX_V - 1.0
            if over > 0.0:
                viol[f"{tag} {cyl}: chattering"] = over
            bound = DETUNED_MAX_RATIO * nom.max_abs[i] + DETUNED_MAX_ALLOW_M
            if det.max_abs[i] > bound:
                viol[f"{tag} {cyl}: detuned max error"] = det.max_abs[i] / bound - 1.0
            if sc.name in _ENDS_IN_HOLD and det.last_second_max[i] > SETTLE_BAND_M:
                viol[f"{tag} {cyl}: detuned not settled"] = (det.last_second_max[i]
                                                             / SETTLE_BAND_M - 1.0)
    ev.simulated = True
    ev.feasible = not viol
    j = float(np.mean(logs)) if all(np.isfinite(logs)) else INFEASIBLE_BASE
    ev.cost = min(j, INFEASIBLE_BASE) + PENALTY_WEIGHT * sum(viol.values())
    return ev


# -------------------------------------------------------------------------------- search

def _space(variant: str) -> list[tuple[str, float, float, bool]]:
    controller, _, dropped = VARIANTS[variant]
    return [p for p in SEARCH_SPACE[controller] if p[0] not in dropped]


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

    def __call__(self, z: np.ndarray) -> float:
        controller, overrides, _ = VARIANTS[self.variant]
        return evaluate(controller, _decode(self.variant, z), params=self.params,
                        design=self.design, seed=self.seed, overrides=overrides).cost


def initial_population(variant: str, seed: int, size: int | None = None) -> np.ndarray:
    """Latin hypercube of ``size`` points (default :data:`POPULATION`), its first row
    replaced by the paper's point (clipped to the bounds)."""
    from scipy.stats import qmc
    size = POPULATION if size is None else size
    b = np.array(_bounds(variant))
    lhs = qmc.LatinHypercube(d=len(b), seed=seed).random(size)
    pop = b[:, 0] + lhs * (b[:, 1] - b[:, 0])
    paper = load_gains("paper").values[VARIANTS[variant][0]]
    pop[0] = _encode(variant, free_values(VARIANTS[variant][0], paper))
    return pop


def round_gains(x: dict[str, float], digits: int = 3) -> dict[str, float]:
    """Round to ``digits`` significant digits (what ships is what is verified)."""
    return {k: (0.0 if v == 0.0 else float(f"{v:.{digits}g}")) for k, v in x.items()}


def tune(controller: str, budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED,
         progress: Callable[[str], None] | None = None, workers: int = 1, *,
         params: Params | None = None, design: Params | None = None,
         on_generation: Callable[[str, int, int, float], None] | None = None
         ) -> dict[str, float]:
    """Tune one controller; returns its free gains (file units, rounded to 3 digits).

    ``controller`` is ``pid``, ``smc``, ``asmc`` or an ablation variant of :data:`VARIANTS`
    (tuned by the same method; its switches are not part of the returned gains).

    Differential evolution, ``best1bin``, mutation (0.5, 1), recombination 0.7, population
    :data:`POPULATION`, ``budget // POPULATION - 1`` generations after the initial population
    (so exactly ``POPULATION * (budget // POPULATION)`` cost evaluations), no polish.
    ``progress`` receives one line per generation, ``on_generation(controller, generation,
    generations, best cost)`` the same as numbers (a progress bar). ``params``: the plant
    tuned for (default: nominal); ``design``: what the controllers believe (default: the
    plant).
    """
    from scipy.optimize import differential_evolution
    if controller not in VARIANTS:
        raise InputError(f"unknown controller {controller!r}; allowed: {', '.join(VARIANTS)}")
    population = POPULATION
    generations = max(budget // population - 1, 0)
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

    res = differential_evolution(
        _Objective(controller, seed, params, design), _bounds(controller), strategy="best1bin",
        maxiter=generations, popsize=population,
        init=initial_population(controller, seed, population),
        mutation=(0.5, 1.0), recombination=0.7, seed=seed, polish=False, tol=0.0, atol=0.0,
        updating="deferred", workers=workers if workers > 1 else 1, callback=callback)
    # what ships is rounded: take the best final member whose rounded gains still meet every
    # constraint (verification runs, not counted in the budget)
    kind, overrides, _ = VARIANTS[controller]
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


# ------------------------------------------------------------------------------ gain file

def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) < 1e6):
        return f"{float(v):.1f}" if isinstance(v, float) else str(v)
    return f"{v:.6g}"


def gain_file_text(values: dict[str, dict[str, Any]], header: list[str],
                   tuned: dict[str, set[str]] | None = None,
                   description: str = "", method: str = "") -> str:
    """A complete gain file: every section and key of the schema, unit comments."""
    tuned = tuned or {}
    lines = [f"# {h}" if h else "#" for h in header]
    # a JSON string is a valid TOML basic string, whatever quotes the text holds
    lines += [f"description = {json.dumps(description)}", f"method = {json.dumps(method)}", ""]
    for section, schema in SCHEMA.items():
        lines.append(f"[{section}]")
        for key, spec in schema.items():
            tag = "tuned" if key in tuned.get(section, set()) else "fixed"
            text = f"{key} = {_fmt(values[section][key])}"
            lines.append(f"{text:<27} # {spec.unit} ({tag})")
        lines.append("")
    return "\n".join(lines)


def write_gain_file(path: str | Path, values: dict[str, dict[str, Any]], header: list[str],
                    *, tuned: dict[str, set[str]] | None = None, description: str = "",
                    method: str = "", overwrite: bool = False) -> Path:
    """Write a gain file; refuses to replace an existing file unless ``overwrite``.

    The text is validated (read back as a gain set) before anything is written, and written
    to a temporary file beside ``path`` that replaces it in one step: an interrupted write
    leaves the earlier file (or none), never half a file.
    """
    import os
    import tempfile
    import tomllib
    from .control.gains import _validate
    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError(f"gain file {path}: exists; pass overwrite=True (CLI: --overwrite) "
                         f"to replace it")
    text = gain_file_text(values, header, tuned, description, method)
    _validate(tomllib.loads(text), f"gain file {path}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def write_tuned_set(path: str | Path, values: dict[str, dict[str, Any]], *, budget: int,
                    seed: int, command: str, params: Params | None = None,
                    design: Params | None = None, overwrite: bool = False) -> Path:
    """Verify a tuned gain table and write it as a gain file whose header states the method,
    the constraints met and ``command``, the command that regenerates it."""
    ver = verify(GainSet("tuned", values), seed=seed, params=params, design=design)
    return write_gain_file(path, values, header_lines(budget, seed, ver, command),
                           tuned={c: file_keys(c) for c in CONTROLLERS},
                           description="tuned gains: one method, same effort and constraints "
                                       "for every controller (docs/tuning.md)",
                           method=f"differential evolution, {budget} evaluations per "
                                  f"controller, seed {seed}, constraints PM>=45 deg, GM>=6 dB "
                                  f"on the linearised truth model, chattering<=0.05 V/sample, "
                                  f"no limit cycle, detuned-plant check",
                           overwrite=overwrite)


# ------------------------------------------------------------------------ verification

@dataclass
class Verification:
    controller: str
    evaluation: Evaluation
    per_point: list[PointMargins]


def verify(gains: GainSet | str = "tuned", controllers: tuple[str, ...] = CONTROLLERS,
           seed: int = DEFAULT_SEED, params: Params | None = None,
           design: Params | None = None) -> dict[str, Verification]:
    """Margins, chattering and detuned-plant check of a gain set's controllers (plant
    ``params``, design model ``design``: as :func:`evaluate`)."""
    gains = load_gains(gains) if isinstance(gains, str) else gains
    out = {}
    for c in controllers:
        ev = evaluate(c, None, params=params, design=design, seed=seed, base=gains, full=True)
        _, each = design_margins(c, gains.values[c], params, design)
        out[c] = Verification(c, ev, each)
    return out


def tune_all(budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED,
             progress: Callable[[str], None] | None = None, workers: int = 1,
             controllers: tuple[str, ...] = CONTROLLERS, **kwargs) -> dict[str, dict[str, Any]]:
    """Tune every controller; returns the complete gain table (paper set + tuned gains).
    ``kwargs`` (``params``, ``design``, ``on_generation``) go to :func:`tune`."""
    values = copy.deepcopy(_paper().values)
    for c in controllers:
        values[c] = gain_values(c, tune(c, budget, seed, progress, workers, **kwargs))[c]
    return values


def header_lines(budget: int, seed: int, verification: dict[str, Verification],
                 command: str) -> list[str]:
    lines = [
        "Tuned gains: every controller tuned by the same method, effort and constraints",
        "(docs/tuning.md; dtaas/tuning.py).",
        f"Method: differential evolution (best1bin, population {POPULATION}, seed {seed}), "
        f"{POPULATION * (budget // POPULATION)} cost",
        "evaluations per controller; cost = mean ln(MAE / 1 mm) over the tuning scenarios "
        f"{', '.join(TUNING_SCENARIOS)}",
        "(none of them a built-in scenario) and both cylinders; constraints as penalties.",
        f"Regenerate: {command}",
        f"Date: {datetime.date.today().isoformat()}",
        f"Constraints met: stable, PM >= {PM_MIN_DEG:g} deg and GM >= {GM_MIN_DB:g} dB on the "
        "linearised truth model (dtaas.linear:",
        "both cylinders extending and retracting, at a hold and moving; SMC, ASMC: every slope "
        "of the reaching terms",
        "over |s| from 0 to valve saturation; ASMC: at the peak gain of the dead-zone "
        "composite too),",
        f"chattering <= {CHATTER_MAX_V:g} V/sample on every tuning scenario, detuned-plant "
        "check (bulk modulus 0.7 GPa, supply 12 MPa,",
        "dead zone +30 %, friction x2, mass x1.5): no fault, settles within 2 mm, "
        f"max error <= {DETUNED_MAX_RATIO:g} x nominal + {DETUNED_MAX_ALLOW_M * 1e3:g} mm.",
    ]
    for c, v in verification.items():
        m = v.evaluation.margins
        lines.append(f"  {c}: PM {m.phase_margin_deg:.1f} deg, GM {m.gain_margin_db:.1f} dB, "
                     f"crossover {m.crossover_rad_s:.1f} rad/s, max chattering "
                     f"{max(max(p) for p in v.evaluation.chattering_v.values()):.4f} V, "
                     f"constraints {'met' if v.evaluation.feasible else 'VIOLATED'}")
    lines.append("Fixed (not tuned): " + "; ".join(f"{c}: {n}" for c, n in FIXED_NOTES.items()))
    return lines


# ------------------------------------------------------------------------------- report

RANKED_SCENARIOS = ("step", "sine", "step-disturbance", "target", "target-disturbance")
_SECONDARY = {"step": ("paper", "settling_time_s"),
              "step-disturbance": ("paper", "settling_time_s"),
              "target-disturbance": ("load", "iae_mm_s")}


def _num_or_inf(v: Any) -> float:
    return math.inf if v is None else float(v)


def scenario_metrics(controller: str, gains: GainSet, scenario_name: str,
                     seed: int | None = None) -> dict[str, Any]:
    """The paper metric (and a secondary one) of a built-in scenario, both cylinders."""
    from .metrics import PRIMARY_KEYS, result_metrics
    from .scenario import load_scenario
    from .simulate import simulate
    sc = load_scenario(scenario_name)
    m = result_metrics(simulate(sc, controller, gains=gains, seed=seed))
    key = PRIMARY_KEYS[m["primary"]]
    out = {"metric": key, "front": _num_or_inf(m["front"][key]),
           "rear": _num_or_inf(m["rear"][key]),
           "chattering_v": max(m["front"]["chattering_v"], m["rear"]["chattering_v"])}
    if scenario_name in _SECONDARY:
        wname, k2 = _SECONDARY[scenario_name]
        wm = m if wname == "paper" else m["windows"][wname]
        out["secondary"] = (f"{wname}:{k2}" if wname != "paper" else k2,
                            _num_or_inf(wm["front"][k2]), _num_or_inf(wm["rear"][k2]))
    return out


def variant_gains(base: GainSet, controller: str, overrides: dict[str, Any],
                  replace: dict[str, Any] | None = None, name: str = "variant") -> GainSet:
    """``base`` with one controller's section changed (switches and/or gains)."""
    values = copy.deepcopy(base.values)
    values[controller].update(replace or {})
    values[controller].update(overrides)
    return GainSet(name, values)


def comparison(entries: list[tuple[str, str, GainSet]], scenarios: tuple[str, ...] | None = None,
               seed: int | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    """``{label: {scenario: metrics}}`` for entries ``(label, controller, gains)``."""
    from .scenario import builtin_names
    scenarios = scenarios or tuple(builtin_names())
    return {label: {sc: scenario_metrics(c, g, sc, seed) for sc in scenarios}
            for label, c, g in entries}


def _f(v: float) -> str:
    if not math.isfinite(v):
        return "never"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def ranking(res: dict[str, dict[str, Any]], labels: tuple[str, str, str]) -> list[dict]:
    """Per ranked scenario and cylinder: the order of ``labels`` (PID, SMC, ASMC) by the
    paper metric, and whether the paper's ranking (ASMC < SMC < PID) holds."""
    out = []
    for sc in RANKED_SCENARIOS:
        for cyl in ("front", "rear"):
            vals = {lab: res[lab][sc][cyl] for lab in labels}
            order = sorted(labels, key=lambda lab: vals[lab])
            out.append({"scenario": sc, "cylinder": cyl, "order": order,
                        "holds": order == [labels[2], labels[1], labels[0]], "values": vals})
    return out


def markdown_table(res: dict[str, dict[str, dict[str, Any]]], labels: list[str],
                   headers: list[str] | None = None) -> str:
    """Scenario rows, one column per (label, cylinder)."""
    headers = headers or labels
    scen = list(next(iter(res.values())))
    cols = [f"{h} {c}" for c in ("front", "rear") for h in headers]
    lines = ["| scenario | paper metric | " + " | ".join(cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for sc in scen:
        metric = res[labels[0]][sc]["metric"]
        cells = [_f(res[lab][sc][c]) for c in ("front", "rear") for lab in labels]
        lines.append(f"| `{sc}` | {metric} | " + " | ".join(cells) + " |")
        if "secondary" in res[labels[0]][sc]:
            name = res[labels[0]][sc]["secondary"][0]
            cells = [_f(res[lab][sc]["secondary"][1 + i]) for i in range(2) for lab in labels]
            lines.append(f"| `{sc}` | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def verification_markdown(gains: GainSet | str = "tuned", seed: int = DEFAULT_SEED) -> str:
    """Margins, chattering and detuned-plant tables of a gain set, as markdown."""
    ver = verify(gains, seed=seed)
    out = ["| controller | worst PM [deg] | worst GM [dB] | crossover [rad/s] | where the PM "
           "is smallest | where the GM is smallest | linear loops stable | all constraints "
           "met |", "|---|---|---|---|---|---|---|---|"]
    for c, v in ver.items():
        m, ok = v.evaluation.margins, v.evaluation.feasible
        w = min((e for e in v.per_point if e.composite_gain == 1.0),
                key=lambda e: e.margins.phase_margin_deg)
        g = min(v.per_point, key=lambda e: e.margins.gain_margin_db)
        where = w.op.name + (f", s = {w.surface_mm:.3g} mm (slope {w.surface_slope:.3g} 1/s)"
                             if w.surface_mm is not None else "")
        out.append(f"| {c.upper()} | {m.phase_margin_deg:.1f} | {m.gain_margin_db:.1f} | "
                   f"{m.crossover_rad_s:.1f} | {where} | {g.op.name}, composite gain "
                   f"{g.composite_gain:.2f} ({g.margins.phase_crossover_rad_s:.0f} rad/s) | "
                   f"{'yes' if m.stable else 'no'} | "
                   f"{'yes' if ok else 'NO: ' + str(v.evaluation.violations)} |")
    out.append("")
    out.append("| controller | tuning scenario | MAE nominal [mm] (front, rear) | chattering "
               "nominal [V] | MAE detuned [mm] | max error detuned / bound [mm] | last-second "
               "max error detuned [mm] | chattering detuned [V] |")
    out.append("|---|---|---|---|---|---|---|---|")
    for c, v in ver.items():
        ev = v.evaluation
        for sc, det in ev.detuned.items():
            bound = [DETUNED_MAX_RATIO * x + DETUNED_MAX_ALLOW_M * 1e3
                     for x in det["nominal_max_abs_mm"]]
            last = (", ".join(f"{x:.3f}" for x in det["last_second_max_mm"])
                    if sc in _ENDS_IN_HOLD else "(not a hold)")
            out.append(
                f"| {c.upper()} | `{sc}` | {ev.mae_mm[sc][0]:.3f}, {ev.mae_mm[sc][1]:.3f} | "
                f"{max(ev.chattering_v[sc]):.4f} | {det['mae_mm'][0]:.3f}, {det['mae_mm'][1]:.3f}"
                f" | {det['max_abs_mm'][0]:.2f} / {bound[0]:.1f}, {det['max_abs_mm'][1]:.2f} / "
                f"{bound[1]:.1f} | {last} | {max(det['chattering_v']):.4f} |")
    out.append("")
    out.append("Geometric-mean MAE over the tuning set (nominal): " + ", ".join(
        f"{c.upper()} {v.evaluation.geometric_mean_mae_mm:.4f} mm" for c, v in ver.items()))
    return "\n".join(out)


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dtaas.tuning", description=__doc__.split("\n")[0])
    ap.add_argument("--budget", type=int, default=DEFAULT_BUDGET)
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--verify", metavar="GAINS", help="check a gain set's constraints")
    ap.add_argument("--ablation", metavar="JSON", help="tune the ablation variants by the same "
                    "method and write their gains to JSON")
    ap.add_argument("--report", action="store_true", help="print the comparison tables of "
                    "docs/tuning.md (markdown)")
    ap.add_argument("--ablation-gains", metavar="JSON", help="variant gains for --report")
    ap.add_argument("--verify-report", metavar="GAINS", help="print the margin, chattering and "
                    "detuned-plant tables of a gain set (markdown)")
    a = ap.parse_args(argv)
    say = lambda s: print(s, file=sys.stderr, flush=True)   # noqa: E731
    if a.verify:
        for c, v in verify(a.verify, seed=a.seed).items():
            ev = v.evaluation
            print(f"{c}: feasible {ev.feasible}, PM {ev.margins.phase_margin_deg:.1f} deg, "
                  f"GM {ev.margins.gain_margin_db:.1f} dB, cost {ev.cost:.4f}, "
                  f"geomean MAE {ev.geometric_mean_mae_mm:.4f} mm, violations {ev.violations}")
    if a.verify_report:
        print(verification_markdown(a.verify_report, a.seed))
    if a.ablation:
        import json
        out = {}
        for name in VARIANTS:
            if name in CONTROLLERS:
                continue
            out[name] = tune(name, a.budget, a.seed, say, a.workers)
            Path(a.ablation).write_text(json.dumps(out, indent=1), encoding="utf-8")
        say(f"wrote {a.ablation}")
    if a.report:
        import json
        variants = (json.loads(Path(a.ablation_gains).read_text(encoding="utf-8"))
                    if a.ablation_gains else {})
        print(report_markdown(variants))
    return 0


def seed_robustness(gains: GainSet, seeds: tuple[int, ...] = (0, 1, 2, 3, 4)) -> str:
    """The tuned comparison repeated over sensor-noise seeds: each ranked metric's range and
    whether the order of PID, SMC and ASMC is the same for every seed (markdown)."""
    entries = [(c.upper(), c, gains) for c in CONTROLLERS]
    runs = [comparison(entries, scenarios=RANKED_SCENARIOS, seed=sd) for sd in seeds]
    labels = ("PID", "SMC", "ASMC")
    lines = [f"| scenario | cylinder | PID (min-max over {len(seeds)} seeds) | SMC | ASMC | "
             "orders seen (best first) | paper ranking holds in |",
             "|---|---|---|---|---|---|---|"]
    for sc in RANKED_SCENARIOS:
        for cyl in ("front", "rear"):
            vals = {lab: [r[lab][sc][cyl] for r in runs] for lab in labels}
            orders = {}
            for r in runs:
                o = " < ".join(sorted(labels, key=lambda lab: r[lab][sc][cyl]))
                orders[o] = orders.get(o, 0) + 1
            holds = orders.get("ASMC < SMC < PID", 0)
            cells = [f"{_f(min(vals[lab]))}-{_f(max(vals[lab]))}" for lab in labels]
            seen = "; ".join(f"{o} ({n})" for o, n in sorted(orders.items(), key=lambda t: -t[1]))
            lines.append(f"| `{sc}` | {cyl} | " + " | ".join(cells) + f" | {seen} | "
                         f"{holds} of {len(seeds)} |")
    return "\n".join(lines)


def ablation_entries(tuned: GainSet, variants: dict[str, dict[str, float]]
                     ) -> list[tuple[str, str, GainSet]]:
    """The ablation runs: switches turned off on the tuned gains, and re-tuned variants."""
    entries = [
        ("ASMC", "asmc", tuned),
        ("ASMC no DZ inverse", "asmc",
         variant_gains(tuned, "asmc", {"dead_zone_compensation": False})),
        ("ASMC no observer", "asmc", variant_gains(tuned, "asmc", {"observer": False})),
        ("ASMC neither", "asmc", variant_gains(tuned, "asmc", {"dead_zone_compensation": False,
                                                               "observer": False})),
        ("PID", "pid", tuned),
        ("PID no FF", "pid", variant_gains(tuned, "pid", {"velocity_feedforward": 0.0})),
        ("SMC", "smc", tuned),
    ]
    for name, gains in variants.items():
        controller, overrides, _ = VARIANTS[name]
        entries.append((f"{name} (re-tuned)", controller,
                        variant_gains(load_gains("paper"), controller,
                                      {**FIXED[controller], **overrides}, gains, name)))
    return entries


def report_markdown(variants: dict[str, dict[str, float]] | None = None,
                    seed: int | None = None) -> str:
    """The comparison and ablation tables of docs/tuning.md, as markdown."""
    paper, tuned = load_gains("paper"), load_gains("tuned")
    out = []
    for label, gs in (("paper", paper), ("tuned", tuned)):
        entries = [(f"{c.upper()}", c, gs) for c in CONTROLLERS]
        res = comparison(entries, seed=seed)
        labels = ["PID", "SMC", "ASMC"]
        out.append(f"### {label} gains\n")
        out.append(markdown_table(res, labels))
        rk = ranking(res, ("PID", "SMC", "ASMC"))
        holds = sum(r["holds"] for r in rk)
        out.append(f"\nPaper ranking ASMC < SMC < PID holds in {holds} of {len(rk)} "
                   f"comparisons.\n")
        out.append("| scenario | cylinder | order (best first) | holds |\n|---|---|---|---|")
        for r in rk:
            out.append(f"| `{r['scenario']}` | {r['cylinder']} | {' < '.join(r['order'])} | "
                       f"{'yes' if r['holds'] else 'no'} |")
        chat = {lab: max(res[lab][sc]["chattering_v"] for sc in res[lab]) for lab in labels}
        out.append("\nMax chattering over the six scenarios [V/sample]: "
                   + ", ".join(f"{k} {v:.4f}" for k, v in chat.items()) + "\n")
    out.append("### tuned gains: the ranking over five sensor-noise seeds\n")
    out.append(seed_robustness(tuned) + "\n")
    entries = ablation_entries(tuned, variants or {})
    res = comparison(entries, seed=seed)
    labels = [e[0] for e in entries]
    out.append("### ablation (tuned gains; re-tuned variants by the same method)\n")
    for i in range(0, len(labels), 4):
        out.append(markdown_table(res, labels[i:i + 4]) + "\n")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(_main())
