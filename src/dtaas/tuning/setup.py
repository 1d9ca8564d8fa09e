"""What the tuning holds fixed: the constraint limits, the detuned and drawn plants, the budget,
the search space, the ablation variants (docs/tuning.md secs. 1-3)."""

from __future__ import annotations

from typing import Any

from ..control.layout import KINDS
from ..control.plugins import resolve

CONTROLLERS = tuple(KINDS)   # the tuned set: every built-in law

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
# Drawn plants (docs/tuning.md sec. 2, "Drawn-plant check"): the same gains, designed for the
# tuned-for plant, on ROBUST_PLANTS plants of each robustness draw (dtaas.batch.DRAWS) around
# it, drawn from the tuning seed, run through ROBUST_SCENARIOS: a loop that the load resonance
# destabilises on a plant buzzes through the sine, in continuous motion, where Coulomb friction
# adds no damping. Limits: no fault, no limit cycle, chattering <= ROBUST_CHATTER_MAX_V.
ROBUST_DRAWS = ("model", "heavy-soft")
ROBUST_PLANTS = 12         # per draw
ROBUST_SCENARIOS = ("tune-sine",)
# ... and the draw's tail (docs/tuning.md sec. 2): the TAIL_PLANTS plants of TAIL_POOL drawn
# from the tuning seed in TAIL_DRAW with the most valve flow per newton of Coulomb friction
# (scenarios.flow_per_friction), run through TAIL_SCENARIOS (the sine, and the null shift that
# opens the valve at a hold): the plants on which a load-resonance limit cycle lives. The same
# limits.
TAIL_DRAW = "heavy-soft"
TAIL_POOL = 100
TAIL_PLANTS = 8
TAIL_SCENARIOS = ("tune-sine", "tune-disturbance")
ROBUST_CHATTER_MAX_V = 0.1   # mean |u[k] - u[k-1]| per sample, noise on
PENALTY_WEIGHT = 10.0      # cost per unit of relative constraint violation
SURFACE_POINTS = 4         # |s| grid of a sliding law's margins (plus 0 and the layer's edge)
INFEASIBLE_BASE = 20.0     # cost floor of a candidate not simulated (margins violated);
                           # above any feasible cost (ln(MAE/1 mm) = 20 is 500 km)

# --- budget -------------------------------------------------------------------------------
POPULATION = 24
DEFAULT_BUDGET = 1440      # cost evaluations per controller (population x generations)
DEFAULT_SEED = 1


def generations(budget: int) -> int:
    """Generations after the initial population that a budget of cost evaluations per
    controller buys: whole generations of :data:`POPULATION` (none below two of them)."""
    return max(budget // POPULATION - 1, 0)


def evaluations(budget: int) -> int:
    """The cost evaluations per controller that the search spends of ``budget``: the initial
    population and :func:`generations` more, a multiple of :data:`POPULATION` (the checks of
    the rounded final members come on top)."""
    return POPULATION * (generations(budget) + 1)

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
             ("dead_zone_width", 0.1, 1.5, True),      # V (sets the composite's gain peak)
             ("prediction_gain", 0.1, 100.0, True)),   # 1/s (composite adaptation)
    "adrc": (("omega_c", 1.0, 100.0, True),            # rad/s
             ("omega_o", 5.0, 500.0, True),            # rad/s (the observer's limit: 2000)
             ("dead_zone_width", 0.1, 1.5, True)),     # V
    "arc": (("k1", 1.0, 100.0, True),                  # 1/s
            ("k2", 1.0, 300.0, True),                  # 1/s
            ("k3", 1.0, 300.0, True),                  # 1/s
            ("load_adaptation", 1.0, 1.0e4, True),     # kN/m
            ("dead_zone_width", 0.1, 1.5, True)),      # V
}
# Active damping (dynamic pressure feedback in the kernel, docs/tuning.md sec. 2), the same for
# every law and held fixed, set once on 100 heavy-soft plants of the tuning seed through
# tune-disturbance with the set tuned without it: 0.15 V/MPa is the smallest of 0, 0.05, 0.1,
# 0.15 that leaves none of them cycling with the PID, SMC, ASMC or ARC (the ADRC's one cycling
# plant is not a resonance).
DAMPING = {"damping_gain": 0.15,     # V/MPa
           "damping_filter": 0.05}   # s: high pass at 3.2 Hz, below the 12-26 Hz load resonance
# Gains held fixed (the rest of each section keeps the paper set's value and completion).
# SMC: k2 and k3 enter the law only as (k2 + k3) s: their sum is tuned, k2 = k3 = sum / 2.
FIXED: dict[str, dict[str, Any]] = {law: dict(DAMPING) for law in CONTROLLERS}
TIED = {"k2+k3": ("k2", "k3")}
# Ablation variants, tuned by the same method: name -> (controller, overrides, keys not tuned)
VARIANTS: dict[str, tuple[str, dict[str, Any], tuple[str, ...]]] = {
    "pid": ("pid", {}, ()),
    "smc": ("smc", {}, ()),
    "asmc": ("asmc", {}, ()),
    "adrc": ("adrc", {}, ()),
    "arc": ("arc", {}, ()),
    "pid-no-ff": ("pid", {"velocity_feedforward": 0.0}, ("velocity_feedforward",)),
    "asmc-no-dz": ("asmc", {"dead_zone_compensation": False}, ("dead_zone_width",)),
    "asmc-no-observer": ("asmc", {"observer": False, "prediction_gain": 0.0},
                         ("gamma", "prediction_gain")),
    "asmc-no-dz-no-observer": ("asmc", {"dead_zone_compensation": False, "observer": False,
                                        "prediction_gain": 0.0},
                               ("gamma", "dead_zone_width", "prediction_gain")),
    "asmc-paper-adaptation": ("asmc", {"prediction_gain": 0.0}, ("prediction_gain",)),
    "pid-no-damping": ("pid", {"damping_gain": 0.0}, ()),
    "asmc-no-damping": ("asmc", {"damping_gain": 0.0}, ()),
}


def search_space(controller: str) -> tuple[tuple[str, float, float, bool], ...]:
    """The free gains (key, low, high, log) of a built-in law (:data:`SEARCH_SPACE`) or of a
    plugin: its declared gains with ``tune``, over their declared bounds, in the file's
    units."""
    if controller in SEARCH_SPACE:
        return SEARCH_SPACE[controller]
    return tuple((g.name, g.low, g.high, g.log) for g in resolve(controller).gains if g.tune)


def variant(name: str) -> tuple[str, dict[str, Any], tuple[str, ...]]:
    """(controller, overrides, keys not tuned) of an ablation variant of :data:`VARIANTS`,
    or of a plugin (``dtaas.control.plugins``), tuned as it is declared."""
    if name in VARIANTS:
        return VARIANTS[name]
    return resolve(name).name, {}, ()


FIXED_NOTES: dict[str, str] = {
    "pid": "derivative_filter = 0.01 s (paper completion)",
    "smc": "k2 = k3 (only k2 + k3 enters the law; their sum is tuned), pressure_filter = "
           "0.2 s",
    "asmc": "phi = 1 mm, alpha = beta = 0.6, pressure_filter = 0.2 s, sigma and the RBF "
            "structure as in the paper set",
    "adrc": "pressure_filter = 0.2 s, dead-zone inverse on (docs/baselines.md)",
    "arc": "force_filter = 0.03 s, velocity_filter = 0.02 s, dead-zone inverse on "
           "(docs/baselines.md)",
    "every law": (f"active damping {DAMPING['damping_gain']:g} V/MPa through a "
                  f"{DAMPING['damping_filter']:g} s high pass"),
}
