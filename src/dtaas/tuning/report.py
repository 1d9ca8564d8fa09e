"""The tables of docs/tuning.md: the comparison on the built-in scenarios, the ranking,
its robustness over noise seeds, the ablation, the margins and checks of a gain set."""

from __future__ import annotations

import copy
import math
from typing import Any


from ..control.gains import GainSet, load_gains
from .setup import (CONTROLLERS, DEFAULT_SEED, DETUNED_MAX_ALLOW_M, DETUNED_MAX_RATIO, FIXED,
                    ROBUST_CHATTER_MAX_V, VARIANTS)
from .scenarios import DRAWN_SETS, ENDS_IN_HOLD
from .files import verify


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
    from ..metrics import PRIMARY_KEYS, result_metrics
    from ..scenario import load_scenario
    from ..simulate import simulate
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
    from ..scenario import builtin_names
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
    """Margins, chattering, detuned- and drawn-plant tables of a gain set, as markdown."""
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
                    if sc in ENDS_IN_HOLD else "(not a hold)")
            out.append(
                f"| {c.upper()} | `{sc}` | {ev.mae_mm[sc][0]:.3f}, {ev.mae_mm[sc][1]:.3f} | "
                f"{max(ev.chattering_v[sc]):.4f} | {det['mae_mm'][0]:.3f}, {det['mae_mm'][1]:.3f}"
                f" | {det['max_abs_mm'][0]:.2f} / {bound[0]:.1f}, {det['max_abs_mm'][1]:.2f} / "
                f"{bound[1]:.1f} | {last} | {max(det['chattering_v']):.4f} |")
    out.append("")
    out.append("| controller | plants | scenario | runs | max chattering [V] | "
               f"plants over {ROBUST_CHATTER_MAX_V:g} V | limit cycles | faults | "
               "largest MAE [mm] (front, rear) |")
    out.append("|---|---|---|---|---|---|---|---|---|")
    for c, v in ver.items():
        for kind, sc in ((kind, sc) for kind, names, _ in DRAWN_SETS for sc in names):
            runs = [r for r in v.evaluation.drawn if (r["plants"], r["scenario"]) == (kind, sc)]
            ch = [max(r["chattering_v"]) for r in runs]
            out.append(f"| {c.upper()} | {kind} | `{sc}` | {len(runs)} | {max(ch):.4f} | "
                       f"{sum(x > ROBUST_CHATTER_MAX_V for x in ch)} | "
                       f"{sum(any(r['limit_cycle']) for r in runs)} | "
                       f"{sum(r['fault'] for r in runs)} | "
                       f"{max(r['mae_mm'][0] for r in runs):.3f}, "
                       f"{max(r['mae_mm'][1] for r in runs):.3f} |")
    out.append("")
    out.append("Geometric-mean MAE over the tuning set (nominal): " + ", ".join(
        f"{c.upper()} {v.evaluation.geometric_mean_mae_mm:.4f} mm" for c, v in ver.items()))
    return "\n".join(out)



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
        ("ASMC paper adaptation", "asmc", variant_gains(tuned, "asmc", {"prediction_gain": 0.0})),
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
        labels = [c.upper() for c in CONTROLLERS]
        out.append(f"### {label} gains\n")
        for i in range(0, len(labels), 3):
            out.append(markdown_table(res, labels[i:i + 3]) + "\n")
        rk = ranking(res, ("PID", "SMC", "ASMC"))
        holds = sum(r["holds"] for r in rk)
        out.append(f"Paper ranking ASMC < SMC < PID holds in {holds} of {len(rk)} "
                   f"comparisons.\n")
        out.append("| scenario | cylinder | order of the paper's three (best first) | holds | "
                   "order of all five |\n|---|---|---|---|---|")
        for r in rk:
            five = sorted(labels, key=lambda lab: res[lab][r["scenario"]][r["cylinder"]])
            out.append(f"| `{r['scenario']}` | {r['cylinder']} | {' < '.join(r['order'])} | "
                       f"{'yes' if r['holds'] else 'no'} | {' < '.join(five)} |")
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
