"""Cost and constraints of one candidate: the margins on the linearised truth model,
the runs on the tuning scenarios, the chattering, limit-cycle, detuned- and drawn-plant
checks."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.design import pack_design
from ..control.gains import GainSet, builtin_gains
from ..control.plugins import resolve
from ..limit_cycle import limit_cycle
from ..linear import (LoopMargins, OperatingPoint, dead_zone_composite_gain_range, fast_margins,
                      operating_points, surface_slopes)
from ..linear_law import is_numeric, numeric_margins
from ..params import Params
from ..plant.layout import N_CYL_STATE, V, X
from ..scenario import Scenario
from ..simulate import plugin_args, prepare, run_prepared, simulate
from .setup import (CHATTER_MAX_V, DEFAULT_SEED, DETUNED_MAX_ALLOW_M, DETUNED_MAX_RATIO, FIXED,
                    GM_MIN_DB, INFEASIBLE_BASE, PENALTY_WEIGHT, PM_MIN_DEG,
                    ROBUST_CHATTER_MAX_V, search_space, SETTLE_BAND_M, SURFACE_POINTS, TIED)
from .scenarios import DRAWN_SETS, ENDS_IN_HOLD, detuned_params, tuning_scenarios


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


# a Python plugin's law cannot be linearised: its margins are not known, and not constrained
NOT_CHECKED = LoopMargins(stable=True, phase_margin_deg=math.nan, gain_margin_db=math.nan,
                          crossover_rad_s=math.nan, phase_crossover_rad_s=math.nan,
                          max_pole_radius=math.nan)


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
    plant). An ASMC with composite adaptation (``prediction_gain`` > 0) is also taken as its
    numerically linearised law (:mod:`dtaas.linear_law`), which holds the prediction path. A compiled plugin's loops are those of its numerically linearised law
    (:mod:`dtaas.linear_law`), at composite gain 1 (its own handling of the dead zone is not
    known); a Python plugin's margins are :data:`NOT_CHECKED` (NaN), with no loops.
    """
    params = params or Params()
    form = resolve(controller).form
    if form == "python":
        return NOT_CHECKED, []
    ops = operating_points(params)
    _, k_max = (dead_zone_composite_gain_range(values, params, design)
                if controller in ("asmc", "adrc", "arc") else (1.0, 1.0))
    gains = (1.0, k_max) if k_max > 1.0 else (1.0,)
    if controller in ("smc", "asmc"):       # the reaching terms' slopes over |s|
        fastest = max(op.design_speed for op in ops)
        slopes = surface_slopes(controller, values, fastest, n=SURFACE_POINTS)
    else:                                   # no reaching terms: one linear law
        slopes = [(None, None)]
    # a loop is set by its point, composite gain and slope: several |s| with the same slope
    # (the SMC's two, inside and outside the layer) share one computation
    loops = {key: (numeric_margins(controller, values, params, key[0], key[1], design)
                   if is_numeric(controller) else
                   fast_margins(controller, values, params, key[0], key[2], key[1], design))
             for key in dict.fromkeys((op, kg, k) for op in ops for kg in gains
                                      for _, k in slopes)}
    each = [PointMargins(op, kg, x, k, loops[op, kg, k])
            for op in ops for kg in gains for x, k in slopes]
    if controller == "asmc" and values.get("prediction_gain", 0.0) > 0.0:
        # the composite adaptation's speed path is not in the analytic model: the law
        # linearised as it is, at every point and composite gain, counts as well
        each += [PointMargins(op, kg, None, None,
                              numeric_margins(controller, values, params, op, kg, design))
                 for op in ops for kg in gains]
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
    # drawn plants: per run of ROBUST_SCENARIOS x drawn plant and TAIL_SCENARIOS x tail plant
    # {"plants" ("drawn" or "tail"), "scenario", "chattering_v", "limit_cycle", "fault",
    # "mae_mm"}
    drawn: list[dict[str, Any]] = field(default_factory=list)
    violations: dict[str, float] = field(default_factory=dict)

    @property
    def geometric_mean_mae_mm(self) -> float:
        vals = [v for pair in self.mae_mm.values() for v in pair]
        return float(np.exp(np.mean(np.log(vals)))) if vals else math.nan


_CACHE: dict[tuple, Any] = {}
_CACHE_SIZE = 64      # 4 scenarios x (nominal, detuned) + 24 drawn plants + 2 x 8 of the tail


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
    spec = resolve(controller)
    if spec.form == "python":          # sample by sample (bit for bit the compiled loop's run)
        r = simulate(scenario, controller, params=plant, gains=gains, design_params=design,
                     seed=seed)
        t, x_ref, v_ref, x, v, u, fault = r.t, r.x_ref, r.v_ref, r.x, r.v, r.u, r.fault
    else:
        inp = _inputs(scenario, plant, seed)
        g = gains.vector(controller, design)
        d = pack_design(design)
        y, u, _, diag, _ = run_prepared(inp, spec.kind, np.stack([g, g]), np.stack([d, d]),
                                        plant, plugin_args(spec, gains))
        t, x_ref, v_ref = inp.t, inp.x_ref, inp.v_ref
        x, v, fault = y[:, [X, N_CYL_STATE + X]], y[:, [V, N_CYL_STATE + V]], diag[:, :, 3]
    e = x - x_ref
    w = scenario.windows[0]
    mae, mx, last, ch = [], [], [], []
    for i in range(2):
        m = t >= w.start[i] - 1e-12
        ei = e[m, i]
        mae.append(float(np.mean(np.abs(ei))))
        mx.append(float(np.max(np.abs(ei))))
        last.append(float(np.max(np.abs(e[t >= t[-1] - 1.0 + 1e-12, i]))))
        ch.append(float(np.mean(np.abs(np.diff(u[:, i])))))
    finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(v)) and np.all(np.isfinite(u)))
    if not finite:
        mae = mx = last = [math.inf, math.inf]
    cycling = limit_cycle(t, x, x_ref, v, v_ref).cycling
    return RunSummary(tuple(mae), tuple(mx), tuple(last), tuple(ch),
                      fault=bool(np.any(fault != 0.0)), finite=finite,
                      limit_cycle=(bool(cycling[0]), bool(cycling[1])))


def paper_set() -> GainSet:
    """The paper set, read once per process (the base of every candidate)."""
    return builtin_gains("paper")


def gain_values(controller: str, x: dict[str, float], base: GainSet | None = None,
                overrides: dict[str, Any] | None = None) -> dict:
    """The full gain table ``values`` with one controller's section updated by ``x``.

    Without ``base`` the paper set supplies every gain that is not tuned, and :data:`FIXED`
    its fixed values; ``overrides`` (an ablation variant's switches) come last.
    """
    values = copy.deepcopy((base or paper_set()).values)
    if controller not in values:          # a plugin: its declared defaults
        values[controller] = resolve(controller).defaults()
    if base is None:
        values[controller].update(FIXED.get(controller, {}))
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
            for key, *_ in search_space(controller)}


def file_keys(controller: str) -> set[str]:
    """The file keys a controller's tuning sets."""
    out = set()
    for key, *_ in search_space(controller):
        out |= set(TIED.get(key, (key,)))
    return out


def evaluate(controller: str, x: dict[str, float] | None = None, *, params: Params | None = None,
             design: Params | None = None, seed: int = DEFAULT_SEED,
             base: GainSet | None = None, scenarios: list[Scenario] | None = None,
             full: bool = False, overrides: dict[str, Any] | None = None) -> Evaluation:
    """Cost and constraints of one candidate (``x``: free gains in the file's units; ``None``:
    the gains of ``base`` as they are) on the plant ``params`` (default: nominal), with the
    controllers believing ``design`` (default: the plant); the detuned check detunes the plant,
    the drawn-plant check (:func:`drawn_violations`) runs those of ``scenarios`` that it names
    on the drawn plants and the draw's tail around it.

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
            if sc.name in ENDS_IN_HOLD and det.last_second_max[i] > SETTLE_BAND_M:
                viol[f"{tag} {cyl}: detuned not settled"] = (det.last_second_max[i]
                                                             / SETTLE_BAND_M - 1.0)
    drawn_violations(controller, gains, scenarios, params, design, seed, ev, viol)
    ev.simulated = True
    ev.feasible = not viol
    j = float(np.mean(logs)) if all(np.isfinite(logs)) else INFEASIBLE_BASE
    ev.cost = min(j, INFEASIBLE_BASE) + PENALTY_WEIGHT * sum(viol.values())
    return ev


def drawn_violations(controller: str, gains: GainSet, scenarios: list[Scenario],
                     params: Params, design: Params, seed: int, ev: Evaluation,
                     viol: dict[str, float]) -> None:
    """The drawn-plant check (:data:`~.scenarios.DRAWN_SETS`): each of ``ROBUST_SCENARIOS``
    that ``scenarios`` holds on every plant of :func:`robust_params`, and each of
    ``TAIL_SCENARIOS`` on every plant of :func:`tail_params` (fills ``ev.drawn``; adds to
    ``viol`` per kind of failure, summed over the runs, so each failing run counts as a
    nominal constraint does)."""
    parts = {"fault": 0.0, "limit cycle": 0.0, "chattering": 0.0}
    runs = [(kind, sc, plant) for kind, names, plants in DRAWN_SETS
            for sc in scenarios if sc.name in names for plant in plants(params, seed)]
    for kind, scenario, plant in runs:
        run = run_summary(controller, gains, scenario, plant, design, seed)
        bad = not run.finite or run.fault
        ev.drawn.append({"plants": kind, "scenario": scenario.name,
                         "chattering_v": run.chattering, "limit_cycle": run.limit_cycle,
                         "fault": bad,
                         "mae_mm": tuple(v * 1e3 for v in run.mae)})
        if bad:
            parts["fault"] += 10.0
            continue
        parts["limit cycle"] += float(any(run.limit_cycle))
        parts["chattering"] += max(0.0, max(run.chattering) / ROBUST_CHATTER_MAX_V - 1.0)
    for kind, value in parts.items():
        if value > 0.0:
            viol[f"drawn plants: {kind}"] = value
