"""The tuning scenarios (none of them a built-in scenario), the detuned and the drawn plants,
and the draw's tail."""

from __future__ import annotations

import functools
import math
from typing import Any

from ..params import Params
from ..robustness import draw_plants
from ..scenario import Scenario, _parse
from .setup import (DETUNED_FACTORS, ROBUST_DRAWS, ROBUST_PLANTS, ROBUST_SCENARIOS, TAIL_DRAW,
                    TAIL_PLANTS, TAIL_POOL, TAIL_SCENARIOS)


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
ENDS_IN_HOLD = {"tune-step", "tune-move", "tune-disturbance"}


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


@functools.lru_cache(maxsize=8)
def robust_params(base: Params, seed: int) -> tuple[Params, ...]:
    """The drawn plants of the tuning: :data:`ROBUST_PLANTS` of each draw of
    :data:`ROBUST_DRAWS` around ``base`` (:func:`dtaas.robustness.draw_plants` from the
    tuning ``seed``; the robustness study's own plants come from its seed, 0 in the docs)."""
    return tuple(p for draw in ROBUST_DRAWS for p in draw_plants(base, ROBUST_PLANTS, seed, draw))


def flow_per_friction(plant: Params) -> float:
    """A plant's exposure to a load-resonance limit cycle at a hold [m^3/(s N)]: the valve's
    flow at full opening across the whole supply, ``Cd A sqrt(2 ps / rho)``, per newton of
    Coulomb friction. A large flow gain raises the loop gain at the resonance; a small
    friction lets a small oscillation live where stiction would stop it."""
    v = plant.valve
    flow = v.discharge_coefficient * v.port_area * math.sqrt(
        2.0 * plant.supply.supply_pressure / plant.fluid.density)
    return flow / plant.friction.coulomb


@functools.lru_cache(maxsize=8)
def tail_params(base: Params, seed: int) -> tuple[Params, ...]:
    """The draw's tail of the tuning: the :data:`TAIL_PLANTS` of :data:`TAIL_POOL` plants of
    :data:`TAIL_DRAW` around ``base`` (from the tuning ``seed``) with the largest
    :func:`flow_per_friction`, largest first."""
    pool = draw_plants(base, TAIL_POOL, seed, TAIL_DRAW)
    return tuple(sorted(pool, key=flow_per_friction, reverse=True)[:TAIL_PLANTS])


# The drawn-plant check's runs (docs/tuning.md sec. 2): (label, the tuning scenarios run, the
# plants of a base plant and the tuning seed they run on)
DRAWN_SETS = (("drawn", ROBUST_SCENARIOS, robust_params), ("tail", TAIL_SCENARIOS, tail_params))
