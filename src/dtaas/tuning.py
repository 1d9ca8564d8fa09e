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
  phase margin >= 45 deg and gain margin >= 6 dB of the linearised sampled loop on the design
  model (:func:`design_margins`): for the PID at both cylinders' mid-stroke static load,
  extending and retracting; for the SMC and ASMC at the worst slope of the reaching terms
  over ``|s|`` from 0 to valve saturation (:func:`surface_slopes`). Chattering
  ``mean |u[k] - u[k-1]|`` <= 0.05 V per sample on every tuning scenario with sensor noise.
  The detuned-plant check (in :func:`evaluate`, plant :func:`detuned_params`): the same
  gains, designed for the nominal plant, on a plant with a softer oil, a lower supply, a
  wider dead zone, twice the friction and 1.5 times the mass must stay fault-free, settle,
  keep its error bounded and respect the chattering limit.

``python -m dtaas.tuning --write PATH`` regenerates a gain file (``--force`` to replace one);
``--ablation JSON`` tunes the ablation variants; ``--verify-report GAINS`` and ``--report``
print the tables of docs/tuning.md. The CLI can call :func:`tune`, :func:`tune_all`,
:func:`verify` and :func:`write_gain_file` directly.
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

from .control.design import full_opening_speed, pack_design
from .control.gains import SCHEMA, GainSet, load_gains
from .control.layout import KINDS
from .errors import InputError
from .params import Params
from .plant.equilibrium import equilibrium_state
from .plant.layout import N_CYL_STATE, P1, P2, X
from .scenario import Scenario, _parse
from .simulate import prepare, run_prepared

CONTROLLERS = ("pid", "smc", "asmc")

# --- constraints --------------------------------------------------------------------------
PM_MIN_DEG = 45.0          # phase margin of the linearised loop on the design model
GM_MIN_DB = 6.0            # gain margin (both ways: the gain may double or halve)
CHATTER_MAX_V = 0.05       # mean |u[k] - u[k-1]| per sample, each tuning scenario, noise on
SETTLE_BAND_M = 2.0e-3     # detuned plant: max |e| over the last second of every hold
DETUNED_MAX_RATIO = 2.0    # detuned plant: max |e| <= ratio * nominal max |e| + allowance
DETUNED_MAX_ALLOW_M = 2.0e-3
DETUNED_CHANGES: dict[str, dict[str, float]] = {
    "fluid": {"bulk_modulus": 0.7e9},                   # nominal 1.0e9 Pa
    "supply": {"supply_pressure": 12.0e6},              # nominal 16 MPa
    "valve": {"deadzone_lower": -1.5 * 1.3,             # dead zone +30 % (both breakpoints)
              "deadzone_upper": 1.2 * 1.3},
    "friction": {"coulomb": 2 * 800.0, "viscous": 2 * 5.0e3},          # friction x2
    "platform": {"mass": 1.5 * 2000.0, "pitch_inertia": 1.5 * 1.04e3},  # mass x1.5
    "cylinder": {"piston_mass": 1.5 * 20.0},
}
PENALTY_WEIGHT = 10.0      # cost per unit of relative constraint violation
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
             ("gamma", 0.1, 1.0e4, True)),             # 1/s^2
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
    "asmc-no-dz": ("asmc", {"dead_zone_compensation": False}, ()),
    "asmc-no-observer": ("asmc", {"observer": False}, ("gamma",)),
    "asmc-no-dz-no-observer": ("asmc", {"dead_zone_compensation": False, "observer": False},
                               ("gamma",)),
}
FIXED_NOTES: dict[str, str] = {
    "pid": "derivative_filter = 0.01 s (paper completion)",
    "smc": "k2 = k3 (only k2 + k3 enters the law; their sum is tuned)",
    "asmc": "phi = 1 mm, alpha = beta = 0.6, dead_zone_width = 0.35 V, sigma and the RBF "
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
    """The detuned plant of the robustness check (:data:`DETUNED_CHANGES`)."""
    return (base or Params()).replace(**DETUNED_CHANGES)


# ------------------------------------------------------------- linearised loop and margins
# Transfer functions are pairs (num, den) of coefficient arrays in ascending powers of z^-1.

def _padd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(len(a), len(b))
    return np.pad(a, (0, n - len(a))) + np.pad(b, (0, n - len(b)))


def tf_mul(*tfs: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    num, den = np.array([1.0]), np.array([1.0])
    for n, d in tfs:
        num, den = np.convolve(num, n), np.convolve(den, d)
    return num, den


def tf_add(*tfs: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    num, den = np.array([0.0]), np.array([1.0])
    for n, d in tfs:
        num, den = _padd(np.convolve(num, d), np.convolve(n, den)), np.convolve(den, d)
    return num, den


def _gain(k: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([float(k)]), np.array([1.0])


def _integrator(ts: float) -> tuple[np.ndarray, np.ndarray]:
    """The laws' integral state at sample k: ``Ts sum_{j<k} e_j`` -> ``Ts z^-1/(1 - z^-1)``."""
    return np.array([0.0, ts]), np.array([1.0, -1.0])


DELAY = (np.array([0.0, 1.0]), np.array([1.0]))   # one-sample computation delay


@functools.lru_cache(maxsize=16)
def plant_zoh(ts: float, spool_hz: float | None, spool_zeta: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """ZOH-sampled ``1/s`` times the spool's 2nd-order lag (``None``: no lag), unit gain."""
    from scipy.signal import cont2discrete
    if spool_hz is None:
        return np.array([0.0, ts]), np.array([1.0, -1.0])
    wv = 2.0 * math.pi * spool_hz
    num, den, _ = cont2discrete(([wv * wv], [1.0, 2.0 * spool_zeta * wv, wv * wv, 0.0]), ts,
                                method="zoh")
    num = np.atleast_1d(np.squeeze(num))
    num[np.abs(num) < 1e-14 * np.max(np.abs(num))] = 0.0
    return num, np.asarray(den, float)


@dataclass(frozen=True)
class Margins:
    """Stability margins of one loop ``L(z)`` (negative feedback ``1 + L = 0``)."""
    stable: bool                 # every closed-loop pole strictly inside the unit circle
    phase_margin_deg: float      # smallest over the gain crossovers (inf if none)
    gain_margin_db: float        # smallest |20 log10 |L|| over the phase crossovers (inf if none)
    crossover_rad_s: float       # gain-crossover frequency of the smallest phase margin
    max_pole_radius: float

    def meets(self, pm_min: float = PM_MIN_DEG, gm_min: float = GM_MIN_DB) -> bool:
        return (self.stable and self.phase_margin_deg >= pm_min
                and self.gain_margin_db >= gm_min)


def _wrap180(deg: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def loop_margins(num: np.ndarray, den: np.ndarray, ts: float, n_freq: int = 5000) -> Margins:
    """Gain and phase margins of the sampled loop ``L(z) = num(z^-1) / den(z^-1)``.

    The frequency response is evaluated on ``z = exp(j w Ts)``, ``w`` from 1e-5 of the Nyquist
    frequency up to it (log grid, Nyquist included). Gain crossovers: ``|L| = 1``; phase
    crossovers: ``L`` real and negative (phase -180 deg modulo 360), including at Nyquist.
    The gain margin is the distance in dB from ``|L|`` to 1 at the nearest phase crossover
    (an upper margin where ``|L| < 1``, a lower one where ``|L| > 1``). Stability is decided
    from the roots of ``den + num``.
    """
    num, den = np.asarray(num, float), np.asarray(den, float)
    char = _padd(num, den)
    poles = np.roots(np.trim_zeros(char, "b")) if np.count_nonzero(char) > 1 else np.array([])
    r_max = float(np.max(np.abs(poles))) if poles.size else 0.0
    stable = r_max < 1.0 - 1e-9
    theta = np.concatenate([np.logspace(math.log10(math.pi) - 5, math.log10(math.pi), n_freq)])
    w = np.exp(-1j * theta)                                   # z^-1 on the unit circle
    L = np.polyval(num[::-1], w) / np.polyval(den[::-1], w)
    mag = np.abs(L)
    ph = np.degrees(np.unwrap(np.angle(L)))
    # gain crossovers: log|L| changes sign, interpolated in log frequency
    lm = np.log(mag)
    pms, wcs = [], []
    for i in np.nonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))[0]:
        f = lm[i] / (lm[i] - lm[i + 1])
        phase = ph[i] + f * (ph[i + 1] - ph[i])
        pms.append(float(_wrap180(phase + 180.0)))
        wcs.append(float(theta[i] * (theta[i + 1] / theta[i]) ** f) / ts)
    # phase crossovers: (phase + 180) / 360 crosses an integer
    q = (ph + 180.0) / 360.0
    gms = []
    for i in np.nonzero(np.floor(q[:-1]) != np.floor(q[1:]))[0]:
        k = max(np.floor(q[i]), np.floor(q[i + 1]))
        f = (k - q[i]) / (q[i + 1] - q[i])
        gms.append(abs(float(lm[i] + f * (lm[i + 1] - lm[i]))) * 20.0 / math.log(10.0))
    l_nyq = L[-1]
    if abs(l_nyq.imag) <= 1e-9 * max(abs(l_nyq), 1e-300) and l_nyq.real < 0.0:
        gms.append(abs(20.0 * math.log10(abs(l_nyq.real))))
    if pms:
        j = int(np.argmin(pms))
        pm, wc = pms[j], wcs[j]
    else:
        pm, wc = math.inf, math.nan
    return Margins(stable=stable, phase_margin_deg=pm,
                   gain_margin_db=min(gms) if gms else math.inf, crossover_rad_s=wc,
                   max_pole_radius=r_max)


@dataclass(frozen=True)
class OperatingPoint:
    """Where the design model is linearised: a cylinder at mid stroke under its static load."""
    cylinder: str
    direction: str               # "extend" or "retract"
    p1: float                    # Pa
    p2: float                    # Pa
    flow_gain: float             # g: rod speed per volt beyond the dead zone [m/s per V]
    full_speed: float            # rod speed at full opening [m/s]
    slope: float                 # dead-zone slope [1/V]


def operating_points(params: Params | None = None) -> list[OperatingPoint]:
    """Both cylinders at mid stroke in static equilibrium, extending and retracting.

    ``g = k_v * v_full(p1, p2)``: the dead-zone slope beyond the breakpoint times the rod
    speed at full opening (paper eqs. 2-4 at the static load pressures).
    """
    return list(_operating_points(params or Params()))


@functools.lru_cache(maxsize=8)
def _operating_points(params: Params) -> tuple[OperatingPoint, ...]:
    d = pack_design(params)
    mid = 0.5 * params.cylinder.stroke
    y = equilibrium_state(params, mid, mid)
    out = []
    for i, cyl in enumerate(("front", "rear")):
        p1, p2 = float(y[i * N_CYL_STATE + P1]), float(y[i * N_CYL_STATE + P2])
        for direction, extend, slope in (("extend", True, params.valve.slope_upper),
                                         ("retract", False, params.valve.slope_lower)):
            v = float(full_opening_speed(p1, p2, extend, d))
            out.append(OperatingPoint(cyl, direction, p1, p2, slope * v, v, slope))
    return tuple(out)


def _reach(controller: str, values: dict[str, Any]):
    """Speed ``r(|s|)`` [mm/s] a sliding law demands at ``|s|`` [mm], and its slope [1/s]."""
    phi, k3 = values["phi"], values["k3"]
    if controller == "smc":
        kl, eps = values["k2"] + k3, values["eps"]

        def speed(x):
            return kl * x + eps * min(x / phi, 1.0)

        def slope(x):
            return kl + (eps / phi if x <= phi else 0.0)
        return speed, slope
    al, be, eps, k2 = values["alpha"], values["beta"], values["eps"], values["k2"]

    def speed(x):
        return k3 * x + eps * x ** al * min(x / phi, 1.0) + k2 * x ** (1.0 + be)

    def slope(x):
        sw = (1.0 + al) * eps * x ** al / phi if x <= phi else al * eps * x ** (al - 1.0)
        return k3 + sw + (1.0 + be) * k2 * x ** be
    return speed, slope


def surface_slopes(controller: str, values: dict[str, Any], full_speed: float,
                   n: int = 16) -> list[tuple[float, float]]:
    """Tangent slopes ``K(|s|) = dr/ds`` [1/s] of a sliding law's reaching terms.

    ``r(s)`` is the speed [mm/s] a law demands for a sliding variable ``s`` [mm] (file units):
    SMC ``(k2 + k3) s + eps sat(s/phi)``, ASMC ``k3 s + eps |s|^alpha sat(s/phi)
    + k2 |s|^beta s``. Returned at ``|s| = 0``, on a geometric grid of ``n`` points from
    ``phi/100`` up to ``s_sat``, where ``r`` reaches the full-opening speed ``full_speed``
    [m/s] (beyond it the valve saturates and the incremental gain falls), and on both sides of
    the boundary-layer edge ``|s| = phi``. The margins are taken at the worst of them, so a
    gain that grows with ``|s|`` (the ASMC's power-rate term) is held to the same margins as
    a constant one.
    """
    speed, slope = _reach(controller, values)
    phi = values["phi"]
    v = full_speed * 1e3                                       # mm/s
    lo, hi = 0.0, phi
    while speed(hi) < v and hi < 1e6:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if speed(mid) < v else (lo, mid)
    top = max(hi, phi * (1.0 + 1e-9))
    grid = {0.0, phi, phi * (1.0 + 1e-9)} | set(np.geomspace(phi / 100.0, top, n).tolist())
    return [(x, slope(x)) for x in sorted(grid) if x <= top]


def controller_tf(controller: str, values: dict[str, Any], ts: float,
                  surface_slope: float | None = None
                  ) -> tuple[tuple[np.ndarray, np.ndarray], bool]:
    """Linear feedback part of a law, from the measured position to the command.

    Returns ``(C(z), per_volt)``: with ``per_volt`` the law outputs volts (PID) and the loop
    gain carries the plant's ``g``; otherwise it outputs a rod speed [m/s] that the law
    divides by its own (nominal) ``g``, which cancels the plant's at the operating point.

    * PID: ``C = kp + ki Ts z^-1/(1 - z^-1) + kd a (1 - z^-1) / (Ts (1 - (1 - a) z^-1))``,
      ``a = Ts / (Tf + Ts)`` (backward-Euler filtered derivative on the measurement).
    * SMC: ``C = k1 + K (1 + k1 I(z))`` with ``I = Ts z^-1/(1 - z^-1)`` the laws' integral
      and ``K`` the reaching terms' slope (:func:`surface_slopes`; default: inside the
      boundary layer, ``k2 + k3 + eps/phi``).
    * ASMC: ``C = k1 + (K + F(z)) (1 + k1 I(z))``, ``K`` as above (default: at ``|s| = phi``),
      and the observer as one Gaussian node at its centre (``h = 1``):
      ``F(z) = gamma Ts z^-1 / (1 - (1 - sigma Ts) z^-1)``, the weight update
      ``W += Ts (gamma s h - sigma W)`` seen from ``s``; ``F = 0`` with ``observer = false``.
      The dead-zone inverse composed with the dead zone is the identity beyond the band, so it
      does not appear.
    """
    if controller == "pid":
        kp, ki, kd = (values["kp"] * 1e3, values["ki"] * 1e3, values["kd"] * 1e3)   # SI
        a = ts / (values["derivative_filter"] + ts)
        deriv = (np.array([a / ts, -a / ts]) * kd, np.array([1.0, -(1.0 - a)]))
        return tf_add(_gain(kp), tf_mul(_gain(ki), _integrator(ts)), deriv), True
    if controller not in ("smc", "asmc"):
        raise InputError(f"unknown controller {controller!r}; allowed: {', '.join(KINDS)}")
    k1 = values["k1"]
    if surface_slope is None:
        surface_slope = _reach(controller, values)[1](values["phi"])
    inner = _gain(surface_slope)
    if controller == "asmc" and values.get("observer", True):
        obs = (np.array([0.0, values["gamma"] * ts]),
               np.array([1.0, -(1.0 - values["sigma"] * ts)]))
        inner = tf_add(inner, obs)
    surface = tf_add(_gain(1.0), tf_mul(_gain(k1), _integrator(ts)))
    return tf_add(_gain(k1), tf_mul(inner, surface)), False


def design_loop(controller: str, values: dict[str, Any], op: OperatingPoint,
                params: Params | None = None, spool: bool = True,
                surface_slope: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Loop transfer ``L(z) = C(z) z^-1 g P(z)`` on the design model at ``op``.

    ``P`` is the ZOH-sampled integrator times the spool's lag (model.md sec. 4: 20 Hz,
    zeta 0.8), ``z^-1`` the computation delay; ``g`` is the operating point's flow gain for
    the PID, and cancels for the SMC and ASMC, whose laws divide by the nominal ``g``.
    """
    params = params or Params()
    ts = params.simulation.sample_time
    c, per_volt = controller_tf(controller, values, ts, surface_slope)
    p = plant_zoh(ts, params.valve.spool_frequency if spool else None, params.valve.spool_damping)
    k = op.flow_gain if per_volt else 1.0
    loop = [c, _gain(k), p]
    if params.sensors.computation_delay:
        loop.append(DELAY)
    return tf_mul(*loop)


@dataclass(frozen=True)
class PointMargins:
    """Margins at one operating point (and, for a sliding law, one ``|s|`` [mm])."""
    op: OperatingPoint
    surface_mm: float | None
    surface_slope: float | None
    margins: Margins


def design_margins(controller: str, values: dict[str, Any], params: Params | None = None
                   ) -> tuple[Margins, list[PointMargins]]:
    """Worst margins over the operating points (PID: both cylinders, extending and
    retracting) or over the sliding variable's range (SMC, ASMC: :func:`surface_slopes`)."""
    params = params or Params()
    ts = params.simulation.sample_time
    ops = operating_points(params)
    if controller == "pid":
        each = [PointMargins(op, None, None, loop_margins(
            *design_loop(controller, values, op, params), ts)) for op in ops]
    else:
        # the law's own g cancels the plant's: one loop for every point, the |s| range up to
        # the fastest point's saturation covering the others'
        op = max(ops, key=lambda o: o.full_speed)
        each = [PointMargins(op, x, k, loop_margins(
            *design_loop(controller, values, op, params, surface_slope=k), ts))
            for x, k in surface_slopes(controller, values, op.full_speed)]
    ms = [e.margins for e in each]
    worst = Margins(stable=all(m.stable for m in ms),
                    phase_margin_deg=min(m.phase_margin_deg for m in ms),
                    gain_margin_db=min(m.gain_margin_db for m in ms),
                    crossover_rad_s=max((m.crossover_rad_s for m in ms
                                         if math.isfinite(m.crossover_rad_s)), default=math.nan),
                    max_pole_radius=max(m.max_pole_radius for m in ms))
    return worst, each


# ------------------------------------------------------------------------------ evaluation

@dataclass
class Evaluation:
    """One candidate's cost and every constraint's value."""
    cost: float
    feasible: bool
    margins: Margins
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
    return RunSummary(tuple(mae), tuple(mx), tuple(last), tuple(ch),
                      fault=bool(np.any(diag[:, :, 3] != 0.0)), finite=finite)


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
             seed: int = DEFAULT_SEED, base: GainSet | None = None,
             scenarios: list[Scenario] | None = None, full: bool = False,
             overrides: dict[str, Any] | None = None) -> Evaluation:
    """Cost and constraints of one candidate (``x``: free gains in the file's units; ``None``:
    the gains of ``base`` as they are).

    Margins first: a candidate that violates them is not simulated (its cost is
    :data:`INFEASIBLE_BASE` plus the penalty). ``full`` simulates regardless.
    """
    params = params or Params()
    values = gain_values(controller, x or {}, base, overrides)
    worst, _ = design_margins(controller, values[controller], params)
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
        nom = run_summary(controller, gains, sc, params, params, seed)
        det = run_summary(controller, gains, sc, detuned, params, seed)
        ev.mae_mm[sc.name] = tuple(v * 1e3 for v in nom.mae)
        ev.chattering_v[sc.name] = nom.chattering
        ev.detuned[sc.name] = {"mae_mm": tuple(v * 1e3 for v in det.mae),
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

    def __init__(self, variant: str, seed: int) -> None:
        self.variant, self.seed = variant, seed

    def __call__(self, z: np.ndarray) -> float:
        controller, overrides, _ = VARIANTS[self.variant]
        return evaluate(controller, _decode(self.variant, z), seed=self.seed,
                        overrides=overrides).cost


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
         progress: Callable[[str], None] | None = None, workers: int = 1) -> dict[str, float]:
    """Tune one controller; returns its free gains (file units, rounded to 3 digits).

    ``controller`` is ``pid``, ``smc``, ``asmc`` or an ablation variant of :data:`VARIANTS`
    (tuned by the same method; its switches are not part of the returned gains).

    Differential evolution, ``best1bin``, mutation (0.5, 1), recombination 0.7, population
    :data:`POPULATION`, ``budget // POPULATION - 1`` generations after the initial population
    (so exactly ``POPULATION * (budget // POPULATION)`` cost evaluations), no polish.
    ``progress`` receives one line per generation.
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
        if progress is not None:
            best = _decode(controller, intermediate_result.x)
            progress(f"{controller} generation {gen[0]}/{generations}: cost "
                     f"{intermediate_result.fun:.4f}, "
                     + ", ".join(f"{k} {v:.4g}" for k, v in best.items())
                     + f" ({time.monotonic() - t0:.0f} s)")

    res = differential_evolution(
        _Objective(controller, seed), _bounds(controller), strategy="best1bin",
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
        ev = evaluate(kind, cand, seed=seed, overrides=overrides)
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

    The text is validated (read back as a gain set) before anything is written.
    """
    import tomllib
    from .control.gains import _validate
    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError(f"gain file {path}: exists; pass overwrite=True (CLI: --force) to "
                         f"replace it")
    text = gain_file_text(values, header, tuned, description, method)
    _validate(tomllib.loads(text), f"gain file {path}")
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------------------ verification

@dataclass
class Verification:
    controller: str
    evaluation: Evaluation
    per_point: list[PointMargins]


def verify(gains: GainSet | str = "tuned", controllers: tuple[str, ...] = CONTROLLERS,
           seed: int = DEFAULT_SEED) -> dict[str, Verification]:
    """Margins, chattering and detuned-plant check of a gain set's controllers."""
    gains = load_gains(gains) if isinstance(gains, str) else gains
    out = {}
    for c in controllers:
        ev = evaluate(c, None, seed=seed, base=gains, full=True)
        _, each = design_margins(c, gains.values[c])
        out[c] = Verification(c, ev, each)
    return out


def tune_all(budget: int = DEFAULT_BUDGET, seed: int = DEFAULT_SEED,
             progress: Callable[[str], None] | None = None, workers: int = 1,
             controllers: tuple[str, ...] = CONTROLLERS) -> dict[str, dict[str, Any]]:
    """Tune every controller; returns the complete gain table (paper set + tuned gains)."""
    values = copy.deepcopy(_paper().values)
    for c in controllers:
        values[c] = gain_values(c, tune(c, budget, seed, progress, workers))[c]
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
        f"Constraints met: PM >= {PM_MIN_DEG:g} deg and GM >= {GM_MIN_DB:g} dB on the design "
        "model (PID: both cylinders, extend and retract;",
        "SMC, ASMC: worst slope of the reaching terms over |s| from 0 to valve saturation),",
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
           "is smallest | linear loop stable | all constraints met |",
           "|---|---|---|---|---|---|---|"]
    for c, v in ver.items():
        m, ok = v.evaluation.margins, v.evaluation.feasible
        w = min(v.per_point, key=lambda e: e.margins.phase_margin_deg)
        where = (f"{w.op.cylinder}, {w.op.direction} "
                 f"(g = {w.op.flow_gain * 1e3:.2f} mm/s per V)"
                 if w.surface_mm is None else
                 f"s = {w.surface_mm:.3g} mm (slope {w.surface_slope:.3g} 1/s)")
        out.append(f"| {c.upper()} | {m.phase_margin_deg:.1f} | {m.gain_margin_db:.1f} | "
                   f"{m.crossover_rad_s:.1f} | {where} | {'yes' if m.stable else 'no'} | "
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
    ap.add_argument("--write", metavar="PATH", help="tune and write the gain file")
    ap.add_argument("--force", action="store_true", help="overwrite an existing gain file")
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
    if a.write:
        if Path(a.write).exists() and not a.force:
            raise SystemExit(f"{a.write} exists; pass --force to replace it")
        values = tune_all(a.budget, a.seed, say, a.workers)
        gs = GainSet("tuned", values)
        ver = verify(gs, seed=a.seed)
        cmd = (f"python -m dtaas.tuning --write {a.write} --force --budget {a.budget} "
               f"--seed {a.seed} --workers {a.workers}")
        write_gain_file(a.write, values, header_lines(a.budget, a.seed, ver, cmd),
                        tuned={c: file_keys(c) for c in CONTROLLERS},
                        description="tuned gains: one method, same effort and constraints "
                                    "for every controller (docs/tuning.md)",
                        method=f"differential evolution, {a.budget} evaluations per controller,"
                               f" seed {a.seed}, constraints PM>=45 deg, GM>=6 dB, chattering"
                               f"<=0.05 V/sample, detuned-plant check",
                        overwrite=a.force)
        say(f"wrote {a.write}")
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
