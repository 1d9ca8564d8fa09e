"""The identification experiments: open-loop command segments between closed-loop holds,
written as scenario files (docs/scenarios.md, ``[[open_loop]]``) and as command CSVs a PLC
can play (docs/identification.md sec. 1).

The levels follow the prior plant ``params``: the dead-zone staircase and the ramps reach
2.5 times the wider prior breakpoint (the drawn breakpoints span 0.42-1.67 times the base),
the plateaus and pulses are placed beyond it; positions are fractions of the stroke. Every
segment alternates extension and retraction or is short, so the rods stay near their hold
position; the safe stroke ends a segment early on a plant that moves faster than assumed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..params import Params
from ..plant.layout import CYLINDERS

HOLD_CONTROLLER = "pid"        # holds the rods between and beside the segments
SAFE_STROKE = (0.125, 0.875)   # fraction of the stroke a segment may move the rods in
SETTLE = 2.0                   # s of closed-loop hold before the first segment
HOLD = 4.0                     # s of closed-loop hold between segments (re-centring)
STAIR_STEP = 0.25              # V between the staircase levels
STOP = 0.2                     # s at 0 V after each level of a "steps" segment
STAIR_DWELL = 0.25             # s each level is held, then its opposite


@dataclass(frozen=True)
class Segment:
    """Open-loop commands over [start, stop) [s]: ``shape`` ("steps" or "linear") and the
    breakpoints ``times`` [s] (absolute) and ``values`` [V], the same for both cylinders."""
    start: float
    stop: float
    shape: str
    times: tuple[float, ...]
    values: tuple[float, ...]


@dataclass(frozen=True)
class Experiment:
    """One scenario file: constant hold positions [m], its segments and what it identifies."""
    name: str
    description: str
    hold: float
    segments: tuple[Segment, ...]
    safe_stroke: tuple[float, float]

    @property
    def duration(self) -> float:
        return round(self.segments[-1].stop + 1.0, 6)


def _steps(start: float, levels: list[tuple[float, float]]) -> Segment:
    """A "steps" segment from (value [V], dwell [s]) pairs, each followed by 0 V for
    :data:`STOP` (the rods come to rest: the fit's windows start there), the last by 0.5 s."""
    times, values, t = [], [], start
    stopped = [x for level in levels for x in (level, (0.0, STOP))]
    for value, dwell in stopped[:-1] + [(0.0, 0.5)]:
        times.append(round(t, 6))
        values.append(round(value, 6))
        t += dwell
    return Segment(start, round(t, 6), "steps", tuple(times), tuple(values))


def _ramp(start: float, peak: float, duration: float) -> Segment:
    """A "linear" segment: 0 V to ``peak`` over ``duration``, then 0 V for 0.5 s."""
    end = round(start + duration, 6)
    return Segment(start, round(end + 0.5, 6), "linear",
                   (start, end, round(end + 1e-3, 6), round(end + 0.5, 6)),
                   (0.0, round(peak, 6), 0.0, 0.0))


def _sequence(first: float, builders) -> tuple[Segment, ...]:
    """Segments one after the other with a hold of :data:`HOLD` between them."""
    segments, t = [], first
    for build in builders:
        seg = build(t)
        segments.append(seg)
        t = seg.stop + HOLD
    return tuple(segments)


def experiments(params: Params | None = None) -> list[Experiment]:
    """The plan for the prior plant ``params`` (None: nominal)."""
    p = params or Params()
    v, stroke = p.valve, p.cylinder.stroke
    wide = max(-v.deadzone_lower, v.deadzone_upper)
    top = min(2.5 * wide, 0.6 * v.command_limit)
    lo_b, hi_b = -v.deadzone_lower, v.deadzone_upper
    limit = v.command_limit
    safe = (round(SAFE_STROKE[0] * stroke, 6), round(SAFE_STROKE[1] * stroke, 6))

    def beyond(fraction: float, sign: float) -> float:
        """A command ``fraction`` of the way from the prior breakpoint to the limit."""
        b = hi_b if sign > 0 else lo_b
        return sign * (b + fraction * (limit - b))

    n_stairs = int(round(top / STAIR_STEP))
    stairs = [(s * STAIR_STEP * j, STAIR_DWELL) for j in range(1, n_stairs + 1)
              for s in (1.0, -1.0)]
    plateaus = [(beyond(f, s), d) for f, d in ((0.2, 0.8), (0.45, 0.5), (0.7, 0.3))
                for s in (1.0, -1.0)]
    pulses = [(beyond(f, s), d) for f, d in ((0.55, 0.1), (0.3, 0.15)) for s in (1.0, -1.0)]
    dz = Experiment("plan-deadzone", "open-loop staircase of alternating commands, then slow "
                    "ramps, across the dead zone in both directions (the dead-zone breakpoints "
                    "and the flow gain near them)", round(0.5 * stroke, 6),
                    _sequence(SETTLE, [lambda t: _steps(t, stairs),
                                       lambda t: _ramp(t, top, 4.0),
                                       lambda t: _ramp(t, -top, 4.0)]), safe)
    fr = Experiment("plan-friction", "velocity plateaus at three openings in both directions "
                    "(Coulomb and viscous friction, the flow gain and the supply pressure)",
                    round(0.5 * stroke, 6),
                    _sequence(SETTLE, [lambda t: _steps(t, plateaus[:4]),
                                       lambda t: _steps(t, plateaus[4:])]), safe)
    dyn = [Experiment(f"plan-dynamics-{where}", "short command pulses whose stops ring the "
                      "oil springs (bulk modulus, dead volumes, mass, spool frequency), at "
                      f"{where} stroke", round(frac * stroke, 6),
                      _sequence(SETTLE, [lambda t: _steps(t, pulses)] * 2), safe)
           for where, frac in (("low", 0.3), ("high", 0.7))]
    return [dz, fr] + dyn


def validation_experiment(params: Params | None = None, seed: int = 7) -> Experiment:
    """A held-back log's experiment (not for the fit): random command levels beyond the
    prior dead zone, alternating in sign, 0.2-0.4 s each (and 0 V after each), drawn from ``seed``."""
    p = params or Params()
    v, stroke = p.valve, p.cylinder.stroke
    rng = np.random.default_rng(seed)
    levels = []
    for j in range(24):
        sign = 1.0 if j % 2 == 0 else -1.0
        b = v.deadzone_upper if sign > 0 else -v.deadzone_lower
        levels.append((sign * (b + rng.uniform(0.05, 0.4) * (v.command_limit - b)),
                       float(rng.uniform(0.2, 0.4))))
    return Experiment("validation", "random command levels across the dead zone, "
                      "alternating in sign: a log held back from the fit",
                      round(0.5 * stroke, 6), (_steps(SETTLE, levels),),
                      (round(SAFE_STROKE[0] * stroke, 6), round(SAFE_STROKE[1] * stroke, 6)))


def _toml_list(values) -> str:
    return "[" + ", ".join(f"{x:g}" for x in values) + "]"


def scenario_text(exp: Experiment) -> str:
    """The experiment as a scenario file (docs/scenarios.md)."""
    lines = ["# Identification experiment (dtaas experiment-plan; docs/identification.md). "
             "Units: m, s, V.",
             f'name = "{exp.name}"', f'description = "{exp.description}"',
             f"duration = {exp.duration:g}", f'controller = "{HOLD_CONTROLLER}"',
             "ranked = false", "", "[reference]",
             *(f'{c} = {{ kind = "constant", value = {exp.hold:g} }}' for c in CYLINDERS)]
    for seg in exp.segments:
        table = (f'{{ shape = "{seg.shape}", times = {_toml_list(seg.times)}, '
                 f'values = {_toml_list(seg.values)} }}')
        lines += ["", "[[open_loop]]", f"start = {seg.start:g}", f"stop = {seg.stop:g}",
                  f"safe_stroke = {_toml_list(exp.safe_stroke)}",
                  *(f"{c} = {table}" for c in CYLINDERS)]
    lines += ["", "[[window]]", 'name = "all"', "start = 0.0", "band = 0.001", ""]
    return "\n".join(lines)


def command_table(exp: Experiment, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """The commands at the sample instants: ``t`` (N,) [s] and ``u`` (N,) [V], NaN where the
    hold controller acts (the same for both cylinders)."""
    t = np.arange(int(np.floor(exp.duration / sample_time + 1e-9))) * sample_time
    u = np.full(len(t), np.nan)
    for seg in exp.segments:
        on = (t >= seg.start) & (t < seg.stop)
        times, values = np.asarray(seg.times), np.asarray(seg.values)
        if seg.shape == "linear":
            u[on] = np.interp(t[on], times, values)
        else:
            idx = np.clip(np.searchsorted(times, t[on], side="right") - 1, 0, len(values) - 1)
            u[on] = values[idx]
    return t, u


def command_csv(exp: Experiment, sample_time: float) -> str:
    """The PLC's command table, every cell a number, one row per sample: ``t`` [s] and per
    cylinder ``<cyl>_u`` (the command to play [V]; 0 where the rod is held),
    ``<cyl>_closed_loop`` (1: the position controller holds the rod at ``<cyl>_hold``, 0:
    play ``<cyl>_u``) and ``<cyl>_hold`` (the hold position [m])."""
    t, u = command_table(exp, sample_time)
    head = ",".join(["t"] + [f"{c}_{k}" for c in CYLINDERS for k in ("u", "closed_loop", "hold")])
    rows = [head]
    for ti, ui in zip(t, u):
        held = np.isnan(ui)
        cells = f"{0.0 if held else ui:.6g},{int(held)},{exp.hold:g}"
        rows.append(f"{ti:.6f}," + ",".join(cells for _ in CYLINDERS))
    return "\n".join(rows) + "\n"


def segment_outcomes(result) -> list[dict]:
    """What each open-loop segment of a run (:class:`dtaas.simulate.Result` of a scenario
    with ``[[open_loop]]``) did: ``start``, ``stop`` [s] and per cylinder it commands
    (``cylinders``) the ``lowest`` and ``highest`` true rod position over its span [m] and
    ``ended_s``, the sample [s] at which the measured position left its ``safe_stroke`` and
    ended it early (None: played to its stop), as the compiled loop ends it."""
    segment, _, safe = result.scenario.open_loop_samples(result.t)
    out = []
    for j, seg in enumerate(result.scenario.open_loop):
        cylinders = {}
        for i, cyl in enumerate(CYLINDERS):
            on = segment[:, i] == j + 1
            if not on.any():
                continue
            x, meas = result.x[on, i], result.x_meas[on, i]
            left = np.flatnonzero((meas < safe[j, 0]) | (meas > safe[j, 1]))
            cylinders[cyl] = {"lowest": float(x.min()), "highest": float(x.max()),
                              "ended_s": float(result.t[on][left[0]]) if left.size else None}
        out.append({"start": seg.start, "stop": seg.stop, "safe_stroke": seg.safe_stroke,
                    "cylinders": cylinders})
    return out


def stroke_check(files: list, plants: list[Params], progress=None) -> list[dict]:
    """Run each plan file on each plant (its hold controller, the noise of seed 0): per file
    the lowest and highest true rod position [m] over all plants, and on how many plants a
    safe stroke ended a segment early."""
    from ..scenario import load_scenario
    from ..simulate import simulate
    rows, done = [], 0
    for path in files:
        lo, hi, early = np.inf, -np.inf, 0
        for plant in plants:
            sc = load_scenario(path, plant)
            r = simulate(sc, sc.controller or HOLD_CONTROLLER, params=plant, seed=0)
            lo, hi = min(lo, float(r.x.min())), max(hi, float(r.x.max()))
            early += int(any(c["ended_s"] is not None for seg in segment_outcomes(r)
                             for c in seg["cylinders"].values()))
            done += 1
            if progress:
                progress(done, len(files) * len(plants))
        rows.append({"file": Path(path).name, "lowest": lo, "highest": hi, "ended_early": early})
    return rows
