"""Gain sets: TOML files in the units the paper's gains are read in (mm and V), converted to
SI for the laws. Two ship in ``dtaas/data/gains``: ``paper`` (default) and ``tuned``.
A user's gain file may give any subset of the tables and keys: the rest come from ``paper``
(as a ``--params`` file merges over the defaults); an unknown table or key or a bad value is
still a one-line error.

Each key's unit and meaning is in :data:`SCHEMA`; docs/paper-deviations.md explains the
choices that complete the paper.
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..params import Params, check_texts, finite_number, read_toml, shown, shown_name
from .kernel import STALE_OPEN_MARGIN
from .plugins import ControllerSpec, is_known, resolve
from .layout import (G_ADD_DIST, G_ADD_SURFACE, G_ALPHA, G_BETA, G_CENTRE_RATE, G_DAMP_FILTER,
                     G_DAMP_GAIN, G_DZ_WIDTH, G_E_SCALE, G_EPS, G_FORCE_FILTER, G_GAMMA,
                     G_GAMMA_LOAD, G_K1, G_K2, G_K3, G_KD, G_KFF, G_KI, G_KP, G_MAX_NODES,
                     G_MERGE_DIST, G_OMEGA_C, G_OMEGA_O, G_P_FILTER, G_P_MAX, G_PHI,
                     G_PRED_FILTER, G_PRED_GAIN, G_SIGMA, G_TF, G_TRACK_LIMIT, G_TRACK_SAMPLES,
                     G_USE_DZ, G_USE_RBF, G_V_SCALE, G_VELOCITY_FILTER, G_WATCHDOG, G_WIDTH,
                     G_X_MARGIN, KINDS, N_GAINS, RBF_MAX_NODES)

MM = 1.0e-3


@dataclass(frozen=True)
class Gain:
    """One gain: its slot in the vector, unit as written in the file, factor to SI, meaning.

    ``lo``/``hi`` bound the file value (exclusive lower bound unless ``lo_closed``).
    """
    slot: int
    unit: str
    to_si: float | str
    doc: str
    lo: float = 0.0
    hi: float = math.inf
    lo_closed: bool = False
    boolean: bool = False


_SURFACE = {
    "k1": Gain(G_K1, "1/s", 1.0, "integral coefficient of the surface s = e + k1 int(e)"),
    "k2": Gain(G_K2, "1/s", 1.0, "reaching-law gain"),
    "k3": Gain(G_K3, "1/s", 1.0, "surface feedback gain"),
    "eps": Gain(G_EPS, "mm/s", MM, "switching gain of the boundary-layer term"),
    "phi": Gain(G_PHI, "mm", MM, "boundary-layer width of sat(s/phi)"),
    "pressure_filter": Gain(G_P_FILTER, "s", 1.0, "time constant of the low-pass filter of the "
                            "chamber pressures the design gain g is evaluated on (0: "
                            "instantaneous, which cancels the valve's damping)", lo_closed=True),
}
# every built-in law: active damping in the kernel (dtaas.control.kernel.controller_step)
_DAMPING = {
    "damping_gain": Gain(G_DAMP_GAIN, "V/MPa", 1.0e-6, "active damping: gain on the "
                         "high-passed load pressure p1 - n p2 subtracted from the command (0: "
                         "off)", lo_closed=True),
    "damping_filter": Gain(G_DAMP_FILTER, "s", 1.0, "time constant of the damping's high-pass "
                           "filter (a held load passes it only for about this long)"),
}
_INVERSE_ON = Gain(G_USE_DZ, "-", 1.0, "use the dead-zone inverse", boolean=True)
_INVERSE_WIDTH = Gain(G_DZ_WIDTH, "V", 1.0, "smoothing of the dead-zone inverse", lo_closed=True)
SCHEMA: dict[str, dict[str, Gain]] = {
    "safety": {
        "watchdog_time": Gain(G_WATCHDOG, "s", "samples", "position and both pressures "
                              "unchanged bit for bit over this much valve-open time (command "
                              f"more than {STALE_OPEN_MARGIN:g} V beyond a dead-zone "
                              "breakpoint) are stale, a frozen sensor; a still rod with the "
                              "valve closed never is (0: off)", lo_closed=True),
        "position_margin": Gain(G_X_MARGIN, "mm", MM, "a position beyond the stroke by more "
                                "than this is out of range"),
        "tracking_limit": Gain(G_TRACK_LIMIT, "mm", MM, "a tracking error above this that "
                               "does not decrease ... (0: supervision off)", lo_closed=True),
        "tracking_time": Gain(G_TRACK_SAMPLES, "s", "samples", "... for this long is a fault "
                              "(stuck valve, runaway)", lo_closed=True),
    },
    "pid": {
        "kp": Gain(G_KP, "V/mm", 1.0 / MM, "proportional gain"),
        "ki": Gain(G_KI, "V/(mm s)", 1.0 / MM, "integral gain", lo_closed=True),
        "kd": Gain(G_KD, "V s/mm", 1.0 / MM, "derivative gain (on the measurement)",
                   lo_closed=True),
        "derivative_filter": Gain(G_TF, "s", 1.0, "time constant of the derivative filter"),
        "velocity_feedforward": Gain(G_KFF, "V s/mm", 1.0 / MM, "reference-velocity "
                                     "feed-forward (not in the paper: 0)", lo_closed=True),
        **_DAMPING,
    },
    "smc": {**_SURFACE, **_DAMPING},
    "asmc": {
        **_SURFACE,
        "k2": Gain(G_K2, "1/(mm^beta s)", "beta", "power-rate reaching gain, k2 |s|^beta s"),
        "eps": Gain(G_EPS, "mm^(1-alpha)/s", "alpha", "power-rate switching gain, "
                    "eps |s|^alpha sat(s/phi)"),
        "alpha": Gain(G_ALPHA, "-", 1.0, "exponent of the switching term", hi=1.0),
        "beta": Gain(G_BETA, "-", 1.0, "exponent of the reaching term", hi=1.0),
        "dead_zone_width": Gain(G_DZ_WIDTH, "V", 1.0, "smoothing of the dead-zone inverse "
                                "(0: the paper's hard switch, eq. 13)", lo_closed=True),
        "gamma": Gain(G_GAMMA, "1/s^2", 1.0, "adaptation rate of the RBF weights",
                      lo_closed=True),
        "sigma": Gain(G_SIGMA, "1/s", 1.0, "sigma-modification leakage of the weights",
                      lo_closed=True),
        "error_scale": Gain(G_E_SCALE, "mm", MM, "normalisation of the error input"),
        "velocity_scale": Gain(G_V_SCALE, "mm/s", MM, "normalisation of the reference "
                               "velocity input"),
        "width": Gain(G_WIDTH, "-", 1.0, "Gaussian width b of every node (normalised input)"),
        "add_distance": Gain(G_ADD_DIST, "-", 1.0, "a node is added when the input is "
                             "farther than this from every centre"),
        "add_surface": Gain(G_ADD_SURFACE, "mm", MM, "... and |s| exceeds this",
                            lo_closed=True),
        "merge_distance": Gain(G_MERGE_DIST, "-", 1.0, "centres closer than this merge "
                               "(paper's omega_1)", lo_closed=True),
        "centre_rate": Gain(G_CENTRE_RATE, "-", 1.0, "per-sample step of the nearest "
                            "centre toward the input", lo_closed=True, hi=1.0),
        "max_nodes": Gain(G_MAX_NODES, "-", 1.0, f"cap on the node count "
                          f"(at most {RBF_MAX_NODES})", lo=1.0, lo_closed=True,
                          hi=RBF_MAX_NODES),
        "dead_zone_compensation": _INVERSE_ON,
        "observer": Gain(G_USE_RBF, "-", 1.0, "use the RBF observer", boolean=True),
        "prediction_gain": Gain(G_PRED_GAIN, "1/s", 1.0, "composite adaptation: rate of the "
                                "weights per m/s of prediction error, the measured speed "
                                "minus the design model's (0: the paper's law)",
                                lo_closed=True),
        "prediction_filter": Gain(G_PRED_FILTER, "s", 1.0, "time constant of the filter of "
                                  "both speeds in the prediction error"),
        **_DAMPING,
    },
    "adrc": {
        "omega_c": Gain(G_OMEGA_C, "rad/s", 1.0, "closed-loop bandwidth of the position loop"),
        "omega_o": Gain(G_OMEGA_O, "rad/s", 1.0, "bandwidth of the extended state observer "
                        "(both poles; below 2 / sample time)"),
        "pressure_filter": _SURFACE["pressure_filter"],
        "dead_zone_compensation": Gain(G_USE_DZ, "-", 1.0, "use the dead-zone inverse (off: "
                                       "the observer estimates the dead zone as disturbance)",
                                       boolean=True),
        "dead_zone_width": _INVERSE_WIDTH,
        **_DAMPING,
    },
    "arc": {
        "k1": Gain(G_K1, "1/s", 1.0, "position loop gain: z2 = v - (vr - k1 z1)"),
        "k2": Gain(G_K2, "1/s", 1.0, "velocity loop gain of the desired force"),
        "k3": Gain(G_K3, "1/s", 1.0, "force loop gain"),
        "load_adaptation": Gain(G_GAMMA_LOAD, "kN/m", 1.0e3, "rate of the load estimate per "
                                "m/s of velocity error, dW/dt = -gamma z2 (0: fixed at the "
                                "measured force)", lo_closed=True),
        "force_filter": Gain(G_FORCE_FILTER, "s", 1.0, "time constant of the desired-force "
                             "filter whose rate stands for its derivative"),
        "velocity_filter": Gain(G_VELOCITY_FILTER, "s", 1.0, "time constant of the rod "
                                "velocity's derivative filter", lo_closed=True),
        "dead_zone_compensation": _INVERSE_ON,
        "dead_zone_width": _INVERSE_WIDTH,
        **_DAMPING,
    },
}
BUILTIN = ("paper", "tuned")


@dataclass(frozen=True)
class GainSet:
    """A named gain set: ``values[section][key]`` in the file's units."""
    name: str
    values: dict[str, dict[str, Any]]

    def vector(self, controller: str, params: Params) -> np.ndarray:
        """SI gains vector of one controller (a plugin's: the safety block only, its own gains
        are :meth:`law_gains`); the safety block uses the sensor range and Ts."""
        if not is_known(controller):
            resolve(controller)                # a plugin not resolved yet, or an error
        g = np.zeros(N_GAINS)
        merged = {**self.values["safety"], **self.values.get(controller, {})}
        schema = {**SCHEMA["safety"], **SCHEMA.get(controller, {})}
        for key, spec in schema.items():
            g[spec.slot] = _to_si(spec, merged[key], merged, params)
        g[G_P_MAX] = params.sensors.pressure_range
        ts = params.simulation.sample_time
        if controller == "adrc" and g[G_OMEGA_O] * ts >= 2.0:
            raise InputError(f"gains {self.name!r}: adrc.omega_o = {g[G_OMEGA_O]:g} rad/s is not "
                             f"allowed at the sample time {ts:g} s; expected < {2.0 / ts:g} "
                             f"rad/s (beyond it the observer's discrete poles leave the unit "
                             f"circle)")
        return g


    def law_gains(self, spec: ControllerSpec) -> np.ndarray:
        """A plugin's own gains [SI], in its declaration order: this set's table
        ``[<plugin name>]``, the declared defaults where it gives no value."""
        return spec.si_gains(self.values.get(spec.name))


def _to_si(spec: Gain, value: Any, section: dict[str, Any], params: Params) -> float:
    value = float(value)
    if spec.to_si == "samples":
        return math.floor(value / params.simulation.sample_time + 0.5)
    if spec.to_si == "alpha":       # eps |s|^alpha with s in mm -> SI
        return value * MM ** (1.0 - section["alpha"])
    if spec.to_si == "beta":        # k2 |s|^beta s with s in mm -> SI
        return value * MM ** (-section["beta"])
    return value * spec.to_si


def _validate(values: Any, where: str,
              base: dict[str, dict[str, Any]] | None = None) -> dict[str, dict[str, Any]]:
    """The checked gains of a parsed file; tables and keys it leaves out are taken from
    ``base`` (None: the file must give every one)."""
    if not isinstance(values, dict):
        raise InputError(f"{where}: expected tables {', '.join(f'[{t}]' for t in SCHEMA)}")
    out = {}
    for section, schema in SCHEMA.items():
        if section not in values and base is None:
            raise InputError(f"{where}: missing table [{section}]")
        table = values.get(section, {})
        if not isinstance(table, dict):
            raise InputError(f"{where}: [{section}] must be a table of key = value, got "
                             f"{shown(table)}")
        unknown = set(table) - set(schema)
        if unknown:
            raise InputError(f"{where}: unknown key {section}.{shown_name(sorted(unknown)[0])}; "
                             f"allowed: {', '.join(schema)}")
        missing = [k for k in schema if k not in table]
        if missing and base is None:
            raise InputError(f"{where}: missing key {section}.{missing[0]} "
                             f"[{schema[missing[0]].unit}]")
        out[section] = {key: _check_gain(where, section, key, table[key], spec)
                        if key in table else base[section][key] for key, spec in schema.items()}
    for name in sorted(set(values) - set(SCHEMA) - {"description", "method"}):
        if not is_known(name) or name in KINDS:
            raise InputError(f"{where}: unknown table [{shown_name(name)}]; allowed: "
                             f"{', '.join(SCHEMA)}, or a plugin's name once --controllers "
                             f"names it")
        out[name] = _plugin_table(where, resolve(name), values[name])
    check_texts(where, values, ("description", "method"))
    return out


def _plugin_table(where: str, spec: ControllerSpec, table: Any) -> dict[str, float]:
    """A plugin's gain table, checked against its declarations (dtaas.control.plugins)."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: [{spec.name}] must be a table of key = value, got "
                         f"{shown(table)}")
    declared = {g.name: g for g in spec.gains}
    for key, value in table.items():
        if key not in declared:
            raise InputError(f"{where}: unknown key {spec.name}.{shown_name(key)}; allowed: "
                             f"{', '.join(declared) or 'none (the plugin declares no gains)'}")
        g = declared[key]
        if not (finite_number(value) and g.low <= value <= g.high):
            raise InputError(f"{where}: {spec.name}.{key} = {shown(value)} is not allowed; "
                             f"expected a finite number in [{g.low:g}, {g.high:g}] [{g.unit}]")
    return dict(table)


def _check_gain(where: str, section: str, key: str, value: Any, spec: Gain) -> Any:
    name = f"{section}.{key}"
    if spec.boolean:
        if not isinstance(value, bool):
            raise InputError(f"{where}: {name} = {shown(value)} is not allowed; expected true "
                             f"or false")
        return value
    ok = finite_number(value)
    if ok:
        ok = (value >= spec.lo if spec.lo_closed else value > spec.lo) and value <= spec.hi
    if not ok:
        bound = ">=" if spec.lo_closed else ">"
        upper = f" and <= {spec.hi:g}" if math.isfinite(spec.hi) else ""
        raise InputError(f"{where}: {name} = {shown(value)} is not allowed; expected a finite "
                         f"number {bound} {spec.lo:g}{upper} [{spec.unit}]")
    if key == "max_nodes" and not float(value).is_integer():
        raise InputError(f"{where}: {name} = {shown(value)} is not allowed; expected an integer")
    return value


@functools.lru_cache(maxsize=None)
def builtin_gains(name: str) -> GainSet:
    """A built-in gain set (``paper``, ``tuned``), read once per process and shared: callers
    copy its ``values`` before changing them."""
    return load_gains(name)


def load_gains(name_or_path: str | Path = "paper") -> GainSet:
    """A built-in gain set by name (``paper``, ``tuned``: complete), or a TOML file with any
    subset of its tables and keys, the rest taken from ``paper``; named after the file stem."""
    if str(name_or_path) in BUILTIN:
        name = str(name_or_path)
        text = resources.files("dtaas").joinpath("data", "gains", f"{name}.toml").read_text("utf-8")
        return GainSet(name, _validate(tomllib.loads(text), f"built-in gains {name!r}"))
    path = Path(name_or_path)
    return GainSet(path.stem, _validate(read_toml(path, "gain"),
                                        f"gain file {shown_name(path, 4096)}",
                                        base=builtin_gains("paper").values))
