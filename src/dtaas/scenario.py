"""Scenarios as data: references, disturbances and metric windows, read from TOML files.

The format is documented in docs/scenarios.md; the built-in files are in
``dtaas/data/scenarios``. A scenario gives its references either per cylinder
(``frame = "cylinders"``) or as platform lift and pitch (``frame = "platform"``), converted by
the inverse kinematics. Everything is validated on load; errors name the file and the key.
Values that run but look like a unit mistake (a band of 0.1 m or more, an event after the
end, a pitch in degrees) give a :class:`dtaas.params.PlausibilityWarning`.
"""

from __future__ import annotations

import functools
import json
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .kinematics import inverse_kinematics
from .control.layout import KINDS
from .control.plugins import resolve
from .params import (Params, check_texts, finite_number, plausibility_warning, read_toml, shown,
                     shown_name, unit_hint)
from .plant.layout import CYLINDERS, DISTURBANCE_CHANNELS, N_DIST

_PROFILE_KEYS = {
    "constant": {"value"},
    "step": {"initial", "final", "time"},
    "sine": {"offset", "amplitude", "frequency", "phase"},
    "moves": {"initial", "moves", "max_velocity", "max_acceleration"},
    "table": {"times", "values"},
}
_OPTIONAL = {"sine": {"phase"}}
_DIST_SHAPES = {
    "step": {"amplitude", "start"},
    "pulse": {"amplitude", "start", "stop"},
    "sine": {"amplitude", "frequency", "start", "stop", "phase"},
    "table": {"times", "values"},
    "spikes": {"amplitude", "start", "stop", "interval"},
}
_DIST_OPTIONAL = {"sine": {"stop", "phase"}}
MAX_MOVE_VELOCITY = 10.0          # m/s: the controllers' reference-speed guard
MAX_MOVE_ACCELERATION = 1.0e4     # m/s^2
_METRICS = ("mean_abs_error", "max_abs_error", "rms_error", "iae", "settling_time")
CACHED_SAMPLES = 500_000   # longest run whose references are remembered (20 MB an entry)


@dataclass(frozen=True)
class Window:
    """A metric window [start, stop) [s] per cylinder, with its settling band [m] and an
    optional specification ``limit`` of its primary metric [m, or s for settling_time]."""
    name: str
    start: tuple[float, float]
    stop: float
    band: tuple[float, float]
    primary: str
    paper: bool
    limit: float | None = None


@dataclass(frozen=True)
class OpenLoopSegment:
    """Valve commands [V] played instead of the controller over [start, stop) [s], per
    cylinder ``{"shape": "steps" | "linear", "times": [...], "values": [...]}`` (absolute
    times; before the first time the first value, after the last the last). A cylinder whose
    measured position leaves ``safe_stroke`` (lo, hi) [m] ends its segment there, and its
    controller takes it back from a fresh state; a cylinder without commands is held by its
    controller throughout."""
    start: float
    stop: float
    safe_stroke: tuple[float, float]
    commands: dict[str, dict[str, Any]]

    def command(self, cylinder: str, t: np.ndarray) -> np.ndarray:
        """The command [V] of ``cylinder`` at the instants ``t`` [s]."""
        c = self.commands[cylinder]
        times, values = np.asarray(c["times"], float), np.asarray(c["values"], float)
        if c["shape"] == "linear":
            return np.interp(t, times, values)
        return values[np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(values) - 1)]


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; ``references(t)`` and ``disturbance_samples(t)`` sample it,
    ``sampled_references(Ts, spacing)`` at the controller's sample instants."""
    name: str
    description: str
    paper_figure: str
    duration: float
    frame: str
    profiles: dict[str, dict[str, Any]]
    disturbances: tuple[dict[str, Any], ...]
    windows: tuple[Window, ...]
    source: str
    ranked: bool = True        # false: the paper metric is reported, not used to rank
    controller: str | None = None    # the controller the file asks for (``dtaas run FILE``)
    open_loop: tuple[OpenLoopSegment, ...] = ()

    def sample_times(self, sample_time: float) -> np.ndarray:
        """Controller sample instants ``k Ts`` [s], from an integer counter."""
        return _sample_times(self.duration, sample_time)

    def references(self, t: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference positions and velocities (N, 2) [m], [m/s] of both cylinders at ``t``."""
        return _references(self.frame, self.profiles, t, spacing)

    def sampled_references(self, sample_time: float, spacing: float
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sample instants [s] and the references at them (see :meth:`references`).

        Remembered by content (frame, profiles, duration, sample time, spacing) for runs of
        up to ``CACHED_SAMPLES`` samples, so a scenario run many times is sampled once; every
        call returns arrays of its own.
        """
        if _sample_count(self.duration, sample_time) > CACHED_SAMPLES:
            t = self.sample_times(sample_time)
            return (t, *self.references(t, spacing))
        cached = _cached_sampled_references(self.frame, json.dumps(self.profiles, sort_keys=True),
                                            self.duration, sample_time, spacing)
        return tuple(a.copy() for a in cached)

    def disturbance_samples(self, t: np.ndarray) -> np.ndarray:
        """Disturbance channels (N, 2, N_DIST), held over each sample (SI units)."""
        out = np.zeros((len(t), 2, N_DIST))
        for d in self.disturbances:
            idx = DISTURBANCE_CHANNELS[d["channel"]][0]
            values = _disturbance(d, t)
            for i, cyl in enumerate(CYLINDERS):
                if d["cylinder"] in (cyl, "both"):
                    out[:, i, idx] += values
        return out

    def paper_window(self) -> Window:
        return next(w for w in self.windows if w.paper)

    def open_loop_samples(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The open-loop commands at the sample instants ``t``: ``segment`` (N, 2) int, the
        1-based segment playing each cylinder's command (0: its controller acts), ``command``
        (N, 2) [V] and ``safe_stroke`` (S, 2) [m] per segment. Zero-length arrays when the
        scenario has no open-loop segment."""
        if not self.open_loop:
            return np.zeros((0, 2), np.int64), np.zeros((0, 2)), np.zeros((0, 2))
        segment = np.zeros((len(t), 2), np.int64)
        command = np.zeros((len(t), 2))
        for j, seg in enumerate(self.open_loop):
            on = (t >= seg.start) & (t < seg.stop)
            for i, cyl in enumerate(CYLINDERS):
                if cyl in seg.commands:
                    segment[on, i] = j + 1
                    command[on, i] = seg.command(cyl, t[on])
        return segment, command, np.array([seg.safe_stroke for seg in self.open_loop])


def _sample_count(duration: float, sample_time: float) -> int:
    return int(math.floor(duration / sample_time + 1e-9))


def _sample_times(duration: float, sample_time: float) -> np.ndarray:
    return np.arange(_sample_count(duration, sample_time)) * sample_time


def _references(frame: str, profiles: dict[str, dict[str, Any]], t: np.ndarray,
                spacing: float) -> tuple[np.ndarray, np.ndarray]:
    pos = np.zeros((len(t), 2))
    vel = np.zeros((len(t), 2))
    if frame == "cylinders":
        for i, cyl in enumerate(CYLINDERS):
            pos[:, i], vel[:, i] = _profile(profiles[cyl], t)
    else:
        z, dz = _profile(profiles["lift"], t)
        th, dth = _profile(profiles["pitch"], t)
        pos[:, 0], pos[:, 1] = inverse_kinematics(z, th, spacing)
        dhalf = 0.5 * spacing * dth / np.cos(th) ** 2
        vel[:, 0], vel[:, 1] = dz + dhalf, dz - dhalf
    return pos, vel


@functools.lru_cache(maxsize=8)
def _cached_sampled_references(frame: str, profiles_json: str, duration: float,
                               sample_time: float, spacing: float
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = _sample_times(duration, sample_time)
    return (t, *_references(frame, json.loads(profiles_json), t, spacing))


def _profile(p: dict[str, Any], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    kind = p["kind"]
    if kind == "constant":
        return np.full_like(t, p["value"]), np.zeros_like(t)
    if kind == "step":
        after = t >= p["time"]
        return np.where(after, p["final"], p["initial"]), np.zeros_like(t)
    if kind == "sine":
        w = 2.0 * math.pi * p["frequency"]
        ph = p.get("phase", 0.0)
        return (p["offset"] + p["amplitude"] * np.sin(w * t + ph),
                p["amplitude"] * w * np.cos(w * t + ph))
    if kind == "moves":
        return _moves(p, t)
    times, values = np.asarray(p["times"], float), np.asarray(p["values"], float)
    return np.interp(t, times, values), _segment_slopes(times, values, t)


def _segment_slopes(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Velocity of a linearly interpolated table: each segment's slope, held over the
    segment; zero before the first and after the last sample (the position is held there)."""
    slopes = np.diff(values) / np.diff(times)
    j = np.searchsorted(times, t, side="right") - 1
    inside = (j >= 0) & (j < len(slopes))
    return np.where(inside, slopes[np.clip(j, 0, len(slopes) - 1)], 0.0)


def move_duration(distance: float, v_max: float, a_max: float) -> float:
    """Duration [s] of a rest-to-rest move with velocity and acceleration limits."""
    d = abs(distance)
    if d >= v_max * v_max / a_max:
        return d / v_max + v_max / a_max
    return 2.0 * math.sqrt(d / a_max)


def _moves(p: dict[str, Any], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Trapezoidal-velocity (S-shaped position) moves, each starting at its ``time``.

    Each move is evaluated only over its own duration; after it the position holds.
    """
    vm, am = p["max_velocity"], p["max_acceleration"]
    pos = np.full_like(t, p["initial"])
    vel = np.zeros_like(t)
    start_pos = p["initial"]
    for move in p["moves"]:
        t0, target = move["time"], move["position"]
        dist = target - start_pos
        sgn = 1.0 if dist >= 0 else -1.0
        d = abs(dist)
        v_peak = min(vm, math.sqrt(d * am))
        t_acc = v_peak / am
        t_tot = move_duration(d, vm, am)
        first = int(np.searchsorted(t, t0, side="left"))       # t - t0 >= 0 from here on
        tau = t[first:] - t0
        end = first + int(np.searchsorted(tau, t_tot, side="right"))   # tau > t_tot beyond
        s, v = _move_profile(tau[:end - first], d, v_peak, t_acc, t_tot, am)
        pos[first:end], vel[first:end] = start_pos + sgn * s, sgn * v
        s_end, _ = _move_profile(np.array([t_tot]), d, v_peak, t_acc, t_tot, am)
        pos[end:], vel[end:] = start_pos + sgn * s_end[0], sgn * 0.0
        start_pos = target
    return pos, vel


def _move_profile(tau: np.ndarray, d: float, v_peak: float, t_acc: float, t_tot: float,
                  am: float) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] and speed [m/s] of one move at ``0 <= tau <= t_tot`` into it."""
    s = np.where(tau < t_acc, 0.5 * am * tau ** 2,
                 np.where(tau <= t_tot - t_acc, 0.5 * am * t_acc ** 2 + v_peak * (tau - t_acc),
                          d - 0.5 * am * (t_tot - tau) ** 2))
    v = np.where(tau < t_acc, am * tau, np.where(tau <= t_tot - t_acc, v_peak, am * (t_tot - tau)))
    return s, v


def _disturbance(d: dict[str, Any], t: np.ndarray) -> np.ndarray:
    shape = d["shape"]
    if shape == "table":
        return np.interp(t, np.asarray(d["times"], float), np.asarray(d["values"], float))
    on = t >= d["start"]
    if "stop" in d:
        on &= t < d["stop"]
    if shape == "sine":
        wave = np.sin(2.0 * math.pi * d["frequency"] * (t - d["start"]) + d.get("phase", 0.0))
        return np.where(on, d["amplitude"] * wave, 0.0)
    if shape == "spikes":     # one-sample pulses at start, start + interval, ... (< stop)
        out = np.zeros_like(t)
        if len(t) > 1:
            times = np.arange(d["start"], d["stop"], d["interval"])
            idx = np.rint(times / (t[1] - t[0])).astype(np.int64)
            out[idx[idx < len(t)]] = d["amplitude"]
        return out
    return np.where(on, d["amplitude"], 0.0)


# ------------------------------------------------------------------------------------ loading

def builtin_names(group: str = "scenarios") -> list[str]:
    """Names of the built-in scenarios (``group="faults"``: the fault scenarios), the paper's
    in the order of docs/scenarios.md."""
    order = ["step", "step-large", "sine", "step-disturbance", "target", "target-disturbance"]
    found = sorted(p.name[:-5] for p in _builtin_dir(group).iterdir()
                   if p.name.endswith(".toml"))
    return [n for n in order if n in found] + [n for n in found if n not in order]


def _builtin_dir(group: str):
    return resources.files("dtaas").joinpath("data", group)


def load_scenario(name_or_path: str | Path, params: Params | None = None) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file; validated against ``params``."""
    params = params or Params()
    name = str(name_or_path)
    group = next((g for g in ("scenarios", "faults") if name in builtin_names(g)), None)
    if group:
        text = _builtin_dir(group).joinpath(f"{name}.toml").read_text("utf-8")
        data, where = tomllib.loads(text), f"built-in scenario {name!r}"
    else:
        path = Path(name_or_path)
        try:
            missing = not path.exists()
        except OSError:                         # e.g. file name too long: read_toml says so
            missing = False
        if missing and path.suffix != ".toml":
            raise InputError(f"scenario {name!r}: not a built-in scenario "
                             f"({', '.join(builtin_names())}) and no such file")
        data, where = read_toml(path, "scenario"), f"scenario file {shown_name(path, 4096)}"
    return _parse(data, where, params)


def _num(where: str, key: str, value: Any, *, positive: bool = False,
         nonneg: bool = False) -> float:
    if not finite_number(value):
        raise InputError(f"{where}: {key} = {shown(value)} is not allowed; expected a finite "
                         f"number")
    if positive and value <= 0:
        raise InputError(f"{where}: {key} = {shown(value)} is not allowed; expected a number > 0")
    if nonneg and value < 0:
        raise InputError(f"{where}: {key} = {shown(value)} is not allowed; expected a number "
                         f">= 0")
    return float(value)


def _table(where: str, key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise InputError(f"{where}: {key} must be a table, got {shown(value)}")
    return value


def _keys(where: str, key: str, table: dict, required: set, optional: set = frozenset()):
    unknown = set(table) - required - optional
    if unknown:
        raise InputError(f"{where}: unknown key {key}.{shown_name(sorted(unknown)[0])}; allowed: "
                         f"{', '.join(sorted(required | optional))}")
    missing = required - set(table)
    if missing:
        raise InputError(f"{where}: missing key {key}.{sorted(missing)[0]}")


def _series(where: str, key: str, table: dict) -> None:
    times, values = table["times"], table["values"]
    if not isinstance(times, list) or not isinstance(values, list) or len(times) < 2 \
            or len(times) != len(values):
        raise InputError(f"{where}: {key}.times and {key}.values must be lists of the same "
                         f"length, at least 2")
    ts = [_num(where, f"{key}.times", x) for x in times]
    for v in values:
        _num(where, f"{key}.values", v)
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise InputError(f"{where}: {key}.times must increase strictly")


def _parse_profile(where: str, key: str, p: Any) -> dict[str, Any]:
    p = dict(_table(where, key, p))
    kind = p.pop("kind", None)
    if not isinstance(kind, str) or kind not in _PROFILE_KEYS:
        raise InputError(f"{where}: {key}.kind = {shown(kind)} is not allowed; expected one of "
                         f"{', '.join(_PROFILE_KEYS)}")
    opt = _OPTIONAL.get(kind, set())
    _keys(where, key, p, _PROFILE_KEYS[kind] - opt, opt)
    if kind == "table":
        _series(where, key, p)
    elif kind == "moves":
        _num(where, f"{key}.initial", p["initial"])
        for limit_key, top in (("max_velocity", MAX_MOVE_VELOCITY),
                               ("max_acceleration", MAX_MOVE_ACCELERATION)):
            value = _num(where, f"{key}.{limit_key}", p[limit_key], positive=True)
            if value > top:
                raise InputError(f"{where}: {key}.{limit_key} = {value:g} is not allowed; "
                                 f"expected a number > 0 and <= {top:g}")
        if not isinstance(p["moves"], list) or not p["moves"]:
            raise InputError(f"{where}: {key}.moves must be a non-empty list of "
                             f"{{time, position}} tables")
        last_end = -math.inf
        prev = p["initial"]
        for j, m in enumerate(p["moves"]):
            mk = f"{key}.moves[{j}]"
            _keys(where, mk, _table(where, mk, m), {"time", "position"})
            t0 = _num(where, f"{mk}.time", m["time"], nonneg=True)
            x1 = _num(where, f"{mk}.position", m["position"])
            if t0 < last_end - 1e-12:
                raise InputError(f"{where}: {mk}.time = {t0:g} s starts before the previous "
                                 f"move ends at {last_end:g} s")
            last_end = t0 + move_duration(x1 - prev, p["max_velocity"], p["max_acceleration"])
            prev = x1
    else:
        for k2, v in p.items():
            _num(where, f"{key}.{k2}", v, positive=(k2 == "frequency"))
    p["kind"] = kind
    return p


# channels whose values are bounded: (lowest allowed, highest allowed), both exclusive
_CHANNEL_RANGE = {"supply_drop": (-1.0, 1.0), "leak_scale": (-1.0, math.inf),
                  "sensor_noise": (-1.0, math.inf)}


def _check_channel_range(where: str, key: str, channel: str, shape: str,
                         d: dict[str, Any]) -> None:
    if channel not in _CHANNEL_RANGE:
        return
    lo, hi = _CHANNEL_RANGE[channel]
    if shape == "table":
        values = d["values"]
    elif shape == "sine":
        values = [d["amplitude"], -d["amplitude"]]
    else:
        values = [d["amplitude"], 0.0]
    for v in values:
        if not lo < v < hi:
            raise InputError(f"{where}: {key} of channel {channel} reaches {v:g}; allowed "
                             f"between {lo:g} and {hi:g} (exclusive)")


def _per_cylinder(where: str, key: str, value: Any, **kw) -> tuple[float, float]:
    if isinstance(value, dict):
        _keys(where, key, value, set(CYLINDERS))
        return tuple(_num(where, f"{key}.{c}", value[c], **kw) for c in CYLINDERS)
    v = _num(where, key, value, **kw)
    return (v, v)


def _parse(data: dict[str, Any], where: str, params: Params) -> Scenario:
    _keys(where, "scenario", data, {"name", "duration", "reference", "window"},
          {"description", "paper_figure", "disturbance", "ranked", "controller", "open_loop"})
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise InputError(f"{where}: name = {shown(name)} is not allowed; expected a non-empty "
                         f"string")
    check_texts(where, data, ("description", "paper_figure"))
    duration = _num(where, "duration", data["duration"], positive=True)
    ts = params.simulation.sample_time
    if duration < 10 * ts:
        raise InputError(f"{where}: duration = {duration:g} s is shorter than ten samples")
    if duration / ts > 5e7:
        raise InputError(f"{where}: duration = {duration:g} s is too long (> 5e7 samples)")
    ref = dict(_table(where, "reference", data["reference"]))
    frame = ref.pop("frame", "cylinders")
    if frame not in ("cylinders", "platform"):
        raise InputError(f"{where}: reference.frame = {shown(frame)} is not allowed; expected "
                         f"'cylinders' or 'platform'")
    names = CYLINDERS if frame == "cylinders" else ("lift", "pitch")
    _keys(where, "reference", ref, set(names))
    profiles = {n: _parse_profile(where, f"reference.{n}", ref[n]) for n in names}

    disturbances = []
    raw = data.get("disturbance", [])
    if not isinstance(raw, list):
        raise InputError(f"{where}: disturbance must be a list of [[disturbance]] tables")
    for j, d in enumerate(raw):
        key = f"disturbance[{j}]"
        d = dict(_table(where, key, d))
        channel, cyl, shape = d.pop("channel", None), d.pop("cylinder", None), d.pop("shape", None)
        if not isinstance(channel, str) or channel not in DISTURBANCE_CHANNELS:
            raise InputError(f"{where}: {key}.channel = {shown(channel)} is not allowed; expected "
                             f"one of {', '.join(DISTURBANCE_CHANNELS)}")
        if cyl not in (*CYLINDERS, "both"):
            raise InputError(f"{where}: {key}.cylinder = {shown(cyl)} is not allowed; expected "
                             f"front, rear or both")
        if not isinstance(shape, str) or shape not in _DIST_SHAPES:
            raise InputError(f"{where}: {key}.shape = {shown(shape)} is not allowed; expected one "
                             f"of {', '.join(_DIST_SHAPES)}")
        opt = _DIST_OPTIONAL.get(shape, set()) | ({"stop"} if shape == "step" else set())
        _keys(where, key, d, _DIST_SHAPES[shape] - opt, opt)
        if shape == "table":
            _series(where, key, d)
        else:
            for k2, v in d.items():
                _num(where, f"{key}.{k2}", v, positive=(k2 in ("frequency", "interval")),
                     nonneg=(k2 in ("start", "stop")))
            if shape == "spikes" and d["interval"] < ts:
                raise InputError(f"{where}: {key}.interval = {d['interval']:g} s is not "
                                 f"allowed; expected at least the sample time {ts:g} s")
            if "stop" in d and d["stop"] <= d["start"]:
                raise InputError(f"{where}: {key}.stop = {d['stop']:g} s must come after "
                                 f"start = {d['start']:g} s")
        _check_channel_range(where, key, channel, shape, d)
        disturbances.append({"channel": channel, "cylinder": cyl, "shape": shape, **d})

    windows = []
    raw = data["window"]
    if not isinstance(raw, list) or not raw:
        raise InputError(f"{where}: window must be a non-empty list of [[window]] tables")
    for j, w in enumerate(raw):
        key = f"window[{j}]"
        w = _table(where, key, w)
        _keys(where, key, w, {"name", "start", "band"}, {"stop", "primary", "limit"})
        wname = w["name"]
        if not isinstance(wname, str) or not wname.replace("_", "").replace("-", "").isalnum():
            raise InputError(f"{where}: {key}.name = {shown(wname)} is not allowed; expected a "
                             f"word of letters, digits, '-' or '_'")
        start = _per_cylinder(where, f"{key}.start", w["start"], nonneg=True)
        stop = _num(where, f"{key}.stop", w.get("stop", duration), positive=True)
        if max(start) >= stop or stop > duration + 1e-9:
            raise InputError(f"{where}: {key} must satisfy start < stop <= duration, got "
                             f"start {max(start):g} s, stop {stop:g} s, duration {duration:g} s")
        if stop - max(start) < ts - 1e-12:
            raise InputError(f"{where}: {key} spans {stop - max(start):g} s from its latest "
                             f"start, less than one sample ({ts:g} s); expected a longer window")
        band = _per_cylinder(where, f"{key}.band", w["band"], positive=True)
        primary = w.get("primary", "mean_abs_error")
        if primary not in _METRICS:
            raise InputError(f"{where}: {key}.primary = {shown(primary)} is not allowed; expected "
                             f"one of {', '.join(_METRICS)}")
        limit = (_num(where, f"{key}.limit", w["limit"], positive=True) if "limit" in w
                 else None)
        windows.append(Window(wname, start, stop, band, primary, paper=(j == 0), limit=limit))
    wnames = [w.name for w in windows]
    for j, wname in enumerate(wnames):
        if wname in wnames[:j]:
            raise InputError(f"{where}: window[{j}].name = {wname!r} is not allowed; window "
                             f"names must be unique")

    ranked = data.get("ranked", True)
    if not isinstance(ranked, bool):
        raise InputError(f"{where}: ranked = {shown(ranked)} is not allowed; expected true or "
                         f"false")
    controller = data.get("controller")
    if controller is not None:
        if not isinstance(controller, str):
            raise InputError(f"{where}: controller = {shown(controller)} is not allowed; "
                             f"expected one of {', '.join(KINDS)} or a plugin's name")
        try:
            controller = resolve(controller).name
        except InputError as err:
            raise InputError(f"{where}: controller = {shown(controller)}: {err}") from None
    sc = Scenario(name=name, description=str(data.get("description", "")),
                  paper_figure=str(data.get("paper_figure", "")), duration=duration,
                  frame=frame, profiles=profiles, disturbances=tuple(disturbances),
                  windows=tuple(windows), source=where, ranked=ranked, controller=controller,
                  open_loop=_parse_open_loop(where, data.get("open_loop", []), duration,
                                             params))
    _warn_implausible(sc, where, params)
    _check_stroke(sc, where, params)
    return sc


_COMMAND_SHAPES = ("steps", "linear")


def _parse_open_loop(where: str, raw: Any, duration: float,
                     params: Params) -> tuple[OpenLoopSegment, ...]:
    """The ``[[open_loop]]`` segments: ordered, not overlapping, inside the run; commands
    within the valve's command range, safe strokes inside the stroke."""
    if not isinstance(raw, list):
        raise InputError(f"{where}: open_loop must be a list of [[open_loop]] tables")
    limit, stroke = params.valve.command_limit, params.cylinder.stroke
    segments: list[OpenLoopSegment] = []
    for j, seg in enumerate(raw):
        key = f"open_loop[{j}]"
        seg = _table(where, key, seg)
        _keys(where, key, seg, {"start", "stop", "safe_stroke"}, set(CYLINDERS))
        start = _num(where, f"{key}.start", seg["start"], nonneg=True)
        stop = _num(where, f"{key}.stop", seg["stop"], positive=True)
        if not start < stop <= duration + 1e-9:
            raise InputError(f"{where}: {key} must satisfy start < stop <= duration, got "
                             f"start {start:g} s, stop {stop:g} s, duration {duration:g} s")
        if segments and start < segments[-1].stop:
            raise InputError(f"{where}: {key}.start = {start:g} s is before the previous "
                             f"segment's stop {segments[-1].stop:g} s; segments must be in order "
                             f"and not overlap")
        safe = seg["safe_stroke"]
        if not (isinstance(safe, list) and len(safe) == 2):
            raise InputError(f"{where}: {key}.safe_stroke must be [lowest, highest] in m")
        lo, hi = (_num(where, f"{key}.safe_stroke", v) for v in safe)
        if not 0.0 <= lo < hi <= stroke:
            raise InputError(f"{where}: {key}.safe_stroke = [{lo:g}, {hi:g}] m is not allowed; "
                             f"expected 0 <= lowest < highest <= the stroke {stroke:g} m")
        commands = {}
        for cyl in CYLINDERS:
            if cyl not in seg:
                continue
            ck = f"{key}.{cyl}"
            c = dict(_table(where, ck, seg[cyl]))
            _keys(where, ck, c, {"shape", "times", "values"})
            if c["shape"] not in _COMMAND_SHAPES:
                raise InputError(f"{where}: {ck}.shape = {shown(c['shape'])} is not allowed; "
                                 f"expected one of {', '.join(_COMMAND_SHAPES)}")
            _series(where, ck, c)
            worst = max(c["values"], key=abs)
            if abs(worst) > limit:
                raise InputError(f"{where}: {ck}.values reach {worst:g} V; allowed within the "
                                 f"valve's command range +/- {limit:g} V")
            commands[cyl] = c
        if not commands:
            raise InputError(f"{where}: {key} plays no command; expected a front or rear table")
        segments.append(OpenLoopSegment(start, stop, (lo, hi), commands))
    return tuple(segments)


PLAUSIBLE_BAND = 0.1      # m: a settling band this wide lets every error settle at once
PLAUSIBLE_OFFSET = 0.1    # m: a sensor offset this large is more likely mm than m
# pitch-profile keys that hold angles [rad]
_ANGLE_KEYS = {"constant": ("value",), "step": ("initial", "final"),
               "sine": ("offset", "amplitude"), "moves": ("initial",), "table": ()}


def _warn_implausible(sc: Scenario, where: str, params: Params) -> None:
    """Warn (:class:`PlausibilityWarning`) about values that run but are probably in the wrong
    unit: bands and sensor offsets of 0.1 m or more, events after the end of the run,
    frequencies at or above the controller's Nyquist frequency, pitch angles the platform
    cannot reach (degrees for radians)."""
    for j, w in enumerate(sc.windows):
        if max(w.band) >= PLAUSIBLE_BAND:
            plausibility_warning(where, f"window[{j}].band = {max(w.band):g} m is "
                                        f"{PLAUSIBLE_BAND:g} m or more, so every error settles "
                                        f"at once; {unit_hint('m', max(w.band) / 1e-3)}")
    nyquist = 0.5 / params.simulation.sample_time
    events = []
    for name, p in sc.profiles.items():
        key = f"reference.{name}"
        if p["kind"] == "step":
            events.append((f"{key}.time", p["time"]))
        if p["kind"] == "moves":
            events += [(f"{key}.moves[{j}].time", m["time"]) for j, m in enumerate(p["moves"])]
        if p["kind"] == "sine" and p["frequency"] >= nyquist:
            _warn_aliased(where, f"{key}.frequency", p["frequency"], nyquist)
    for j, d in enumerate(sc.disturbances):
        key = f"disturbance[{j}]"
        if "start" in d:
            events.append((f"{key}.start", d["start"]))
        if d.get("frequency", 0.0) >= nyquist:
            _warn_aliased(where, f"{key}.frequency", d["frequency"], nyquist)
        values = d["values"] if d["shape"] == "table" else [d["amplitude"]]
        if d["channel"] == "sensor_offset" and max(abs(v) for v in values) >= PLAUSIBLE_OFFSET:
            offset = max(abs(v) for v in values)
            plausibility_warning(where, f"{key} offsets the sensor by {offset:g} m; "
                                        f"{unit_hint('m', offset / 1e-3)}")
    for key, time in events:
        if time >= sc.duration:
            hint = "; looks like ms given for s" if time * 1e-3 < sc.duration else ""
            plausibility_warning(where, f"{key} = {time:g} s never comes: the run ends at "
                                        f"{sc.duration:g} s{hint}")
    if sc.frame == "platform":
        reach = math.atan(params.cylinder.stroke / params.platform.spacing)
        p = sc.profiles["pitch"]
        angles = [(f"reference.pitch.{k}", p[k]) for k in _ANGLE_KEYS[p["kind"]]]
        angles += [(f"reference.pitch.moves[{j}].position", m["position"])
                   for j, m in enumerate(p.get("moves", ()))]
        angles += [("reference.pitch.values", v) for v in p.get("values", ())]
        for key, angle in angles:
            if abs(angle) > reach:
                plausibility_warning(where, f"{key} = {angle:g} rad is beyond the "
                                            f"{reach:.3g} rad the platform can pitch; looks "
                                            f"like degrees given for radians")
                break


def _warn_aliased(where: str, key: str, frequency: float, nyquist: float) -> None:
    plausibility_warning(where, f"{key} = {frequency:g} Hz is at or above the controller's "
                                f"Nyquist frequency {nyquist:g} Hz, so the loop sees an alias; "
                                f"check its unit")


def _check_stroke(sc: Scenario, where: str, params: Params) -> None:
    """References must stay inside the stroke [0, L]; references and disturbances finite."""
    with np.errstate(all="ignore"):             # extreme finite inputs are judged below
        t, pos, vel = sc.sampled_references(params.simulation.sample_time,
                                            params.platform.spacing)
        dist = [_disturbance(d, t) for d in sc.disturbances]
    stroke = params.cylinder.stroke
    for i, cyl in enumerate(CYLINDERS):
        lo, hi = float(pos[:, i].min()), float(pos[:, i].max())
        if not (np.all(np.isfinite(pos[:, i])) and lo >= 0.0 and hi <= stroke):
            raise InputError(f"{where}: the {cyl} reference leaves the stroke: it spans "
                             f"{lo:g} .. {hi:g} m, allowed 0 .. {stroke:g} m")
        if not np.all(np.isfinite(vel[:, i])):
            raise InputError(f"{where}: the {cyl} reference velocity is not finite "
                             f"(times too close together?); expected a finite velocity")
    for j, values in enumerate(dist):
        if not np.all(np.isfinite(values)):
            raise InputError(f"{where}: disturbance[{j}] is not finite when sampled "
                             f"(frequency or values too large?); expected finite values")
