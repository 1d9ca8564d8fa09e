"""Physical parameters of the DTAAS plant, in SI units (docs/model.md).

Every parameter is a field of a frozen, keyword-only dataclass, declared with :func:`_p`,
which records its unit, meaning, source and allowed range. Values are checked when a group
is built, so an impossible plant cannot be constructed. :func:`load_params` reads a TOML
file whose tables are the groups below (``[fluid]``, ``[valve]``, ...) and rejects unknown
tables or keys, and a plant whose cylinders cannot hold the platform at the supply pressure;
a value far off its default's size (a likely unit mistake) gives a :class:`PlausibilityWarning`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import InputError


def _p(default: float, unit: str, doc: str, source: str, *, lo: float | None = 0.0,
       hi: float | None = None, lo_open: bool = True, hi_open: bool = False,
       kind: type = float, choices: tuple[str, ...] = ()) -> Any:
    """A parameter field: default, unit, meaning, source and allowed range ``lo .. hi``
    (or, for ``kind=str``, the allowed ``choices``)."""
    return field(default=default, metadata=dict(unit=unit, doc=doc, source=source, lo=lo,
                                                hi=hi, lo_open=lo_open, hi_open=hi_open,
                                                kind=kind, choices=choices))


def _describe_range(meta: dict) -> str:
    if meta["kind"] is bool:
        return "true or false"
    if meta["kind"] is str:
        return "one of " + ", ".join(f'"{c}"' for c in meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    parts = []
    if lo is not None:
        parts.append(f"{'>' if meta['lo_open'] else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if meta['hi_open'] else '<='} {hi:g}")
    return ("a finite number " + " and ".join(parts)).strip() if parts else "a finite number"


def check_texts(where: str, data: dict, keys: tuple[str, ...]) -> None:
    """Optional free-text fields (descriptions) must be strings when present."""
    for key in keys:
        if not isinstance(data.get(key, ""), str):
            raise InputError(f"{where}: {key} = {shown(data[key])} is not allowed; expected a "
                             f"string")


def shown(value: Any, limit: int = 60) -> str:
    """``repr`` of a user value for a one-line message, shortened if long."""
    try:
        text = repr(value)
    except ValueError:                          # an integer of more than 4300 digits
        return "<an integer too long to print>"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def shown_name(name: Any, limit: int = 80) -> str:
    """A key or file name for a one-line message: as written if printable, else quoted."""
    text = str(name)
    return text if text.isprintable() and len(text) <= limit else shown(text, limit)


def finite_number(value: Any) -> bool:
    """An int or float (not a bool) that is finite as a float (huge TOML integers are not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def check_value(where: str, name: str, value: Any, meta: dict) -> Any:
    """Check one value against its field's metadata; return it converted, or raise InputError."""
    kind = meta["kind"]
    allowed = _describe_range(meta)
    if kind is bool:
        if not isinstance(value, bool):
            raise InputError(f"{where}: {name} = {shown(value)} is not allowed; expected "
                             f"{allowed}")
        return value
    if kind is str:
        if value not in meta["choices"]:
            raise InputError(f"{where}: {name} = {shown(value)} is not allowed; expected "
                             f"{allowed}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: {name} = {shown(value)} is not allowed; expected {allowed}"
                         f" [{meta['unit']}]")
    if kind is int and (not isinstance(value, int) and not float(value).is_integer()):
        raise InputError(f"{where}: {name} = {shown(value)} is not allowed; expected an integer")
    finite = finite_number(value)
    value = kind(value) if finite else value
    lo, hi = meta["lo"], meta["hi"]
    bad = not finite
    if lo is not None:
        bad |= value <= lo if meta["lo_open"] else value < lo
    if hi is not None:
        bad |= value >= hi if meta["hi_open"] else value > hi
    if bad:
        raise InputError(f"{where}: {name} = {shown(value)} is not allowed; expected {allowed}"
                         f" [{meta['unit']}]")
    return value


class _Group:
    """Validation shared by all parameter groups."""

    def __post_init__(self) -> None:
        where = f"parameter group [{_table_name(type(self))}]"
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, check_value(where, f.name, getattr(self, f.name),
                                                         f.metadata))
        self._check_combinations(where)

    def _check_combinations(self, where: str) -> None:
        """Checks that involve more than one field (overridden where needed)."""


@dataclass(frozen=True, kw_only=True)
class Fluid(_Group):
    density: float = _p(870.0, "kg/m^3", "oil density", "ISO VG46 mineral oil (paper 900)")
    bulk_modulus: float = _p(1.0e9, "Pa", "effective bulk modulus of oil, hoses and entrained air",
                             "Merritt; Jelali & Kroll (paper 1.7e9 is pure oil)")
    cavitation_pressure: float = _p(0.0, "Pa", "gauge pressure at which the effective bulk "
                                    "modulus vanishes (cavitation floor)", "docs/model.md sec. 5",
                                    lo=-1.0e5, lo_open=False, hi=1.0e6)
    air_release_scale: float = _p(2.0e4, "Pa", "pressure scale over which the bulk modulus "
                                  "recovers above the cavitation pressure", "docs/model.md sec. 5")
    min_bulk_fraction: float = _p(1.0e-4, "-", "floor of bulk modulus / nominal, so a chamber "
                                  "at the floor refills", "numerical guard", hi=0.1)


@dataclass(frozen=True, kw_only=True)
class Supply(_Group):
    supply_pressure: float = _p(16.0e6, "Pa", "constant supply pressure ps (ideal source)",
                                "typical drill-rig hydraulics")
    tank_pressure: float = _p(0.3e6, "Pa", "tank (return) pressure pt", "docs/model.md sec. 11",
                              lo=0.0, lo_open=False)
    relief_pressure: float = _p(17.5e6, "Pa", "port relief setting", "paper Fig. 2 item 10")
    relief_gain: float = _p(20.0 / 60000.0 / 1.0e6, "m^3/(s Pa)", "relief flow per pressure "
                            "above the setting (20 L/min per MPa)", "docs/model.md sec. 5")
    relief_smoothing: float = _p(5.0e4, "Pa", "width of the smooth relief opening",
                                 "numerical smoothing")
    rated_pressure: float = _p(25.0e6, "Pa", "rated pressure of the cylinders, valve and "
                               "hoses: a run whose chamber pressure exceeds it is unsafe "
                               "(dtaas faults)", "25 MPa class components above the 17.5 MPa "
                               "relief and its override (ISO 4413)")

    def _check_combinations(self, where: str) -> None:
        if not (self.tank_pressure < self.supply_pressure < self.relief_pressure
                < self.rated_pressure):
            raise InputError(f"{where}: need tank_pressure < supply_pressure < relief_pressure "
                             f"< rated_pressure, got {self.tank_pressure:g} Pa, "
                             f"{self.supply_pressure:g} Pa, {self.relief_pressure:g} Pa, "
                             f"{self.rated_pressure:g} Pa")


@dataclass(frozen=True, kw_only=True)
class Cylinder(_Group):
    bore: float = _p(0.080, "m", "piston diameter", "sized: 80 kN at 16 MPa")
    rod: float = _p(0.045, "m", "rod diameter", "sized (area ratio n = 0.684)")
    stroke: float = _p(0.8, "m", "full stroke L", "paper Table 1")
    dead_volume_cap: float = _p(2.5e-4, "m^3", "cap-side volume at full retraction V01 "
                                "(hoses, manifold)", "docs/model.md sec. 11")
    dead_volume_rod: float = _p(2.5e-4, "m^3", "rod-side volume at full extension V02",
                                "docs/model.md sec. 11")
    internal_leakage: float = _p(2.0e-13, "m^3/(s Pa)", "cross-piston leakage Ci",
                                 "docs/model.md sec. 11 (paper's 8.2e-11 leaks 49 L/min)",
                                 lo=0.0, lo_open=False)
    external_leakage: float = _p(0.0, "m^3/(s Pa)", "leakage of each chamber to tank Ce",
                                 "paper eq. 5 (Cep), taken as zero", lo=0.0, lo_open=False)
    piston_mass: float = _p(20.0, "kg", "piston and rod mass mp", "docs/model.md sec. 11")

    @property
    def area_cap(self) -> float:
        """Cap-side piston area A1 [m^2]."""
        return math.pi / 4.0 * self.bore ** 2

    @property
    def area_rod(self) -> float:
        """Rod-side annulus area A2 [m^2]."""
        return math.pi / 4.0 * (self.bore ** 2 - self.rod ** 2)

    def _check_combinations(self, where: str) -> None:
        if not self.rod < self.bore:
            raise InputError(f"{where}: rod = {self.rod:g} m must be smaller than "
                             f"bore = {self.bore:g} m")


# Port area at full opening for 16 L/min at 5 bar per edge with Cd 0.65 and 870 kg/m^3.
_RATED_FLOW = 16.0 / 60000.0
_PORT_AREA = _RATED_FLOW / (0.65 * math.sqrt(2.0 * 5.0e5 / 870.0))


@dataclass(frozen=True, kw_only=True)
class Valve(_Group):
    port_area: float = _p(_PORT_AREA, "m^2", "metering area of the A-side edges at full "
                          "opening (w1 * xv_max); 16 L/min at 5 bar per edge", "NG6 "
                          "proportional valve class")
    discharge_coefficient: float = _p(0.65, "-", "orifice discharge coefficient Cd (paper "
                                      "C_sv)", "paper Table 1", hi=1.0)
    gradient_ratio: float = _p(1.0, "-", "B-side / A-side area gradient m", "paper eq. 3",
                               hi=10.0)
    command_limit: float = _p(10.0, "V", "input range +/- of the valve amplifier",
                              "paper eq. 8")
    deadzone_lower: float = _p(-1.5, "V", "left dead-zone breakpoint u_vr (< 0)",
                               "docs/model.md sec. 11 (identify on the rig)", lo=None, hi=0.0,
                               hi_open=True)
    deadzone_upper: float = _p(1.2, "V", "right dead-zone breakpoint u_vs (> 0)",
                               "docs/model.md sec. 11 (identify on the rig)")
    spool_frequency: float = _p(20.0, "Hz", "natural frequency of the spool", "direct-operated "
                                "proportional valves", hi=1000.0)
    spool_damping: float = _p(0.8, "-", "damping ratio of the spool", "docs/model.md sec. 11",
                              hi=10.0)
    null_leakage: float = _p(1.0e-13, "m^3/(s Pa)", "laminar leakage across each edge, open or "
                             "closed", "docs/model.md sec. 4", lo=0.0, lo_open=False)
    transition_pressure: float = _p(1.0e5, "Pa", "laminar-turbulent regularisation "
                                    "pressure p_cr", "docs/model.md sec. 4 (OpenModelica #12621)")

    def flow_gain(self, fluid: "Fluid") -> float:
        """Orifice gain ``Cd * port_area * sqrt(2/rho)`` [m^3/(s Pa^0.5)] at full opening."""
        return self.discharge_coefficient * self.port_area * math.sqrt(2.0 / fluid.density)

    @property
    def slope_upper(self) -> float:
        """Dead-zone slope k_vs above u_vs: opening fraction per V, full opening at the limit."""
        return 1.0 / (self.command_limit - self.deadzone_upper)

    @property
    def slope_lower(self) -> float:
        """Dead-zone slope k_vr below u_vr [1/V]."""
        return 1.0 / (self.command_limit + self.deadzone_lower)

    def _check_combinations(self, where: str) -> None:
        if not -self.command_limit < self.deadzone_lower < 0.0 < self.deadzone_upper \
                < self.command_limit:
            raise InputError(f"{where}: need -command_limit < deadzone_lower < 0 < "
                             f"deadzone_upper < command_limit, got {self.deadzone_lower:g} V, "
                             f"{self.deadzone_upper:g} V, limit {self.command_limit:g} V")


@dataclass(frozen=True, kw_only=True)
class Friction(_Group):
    coulomb: float = _p(800.0, "N", "Coulomb friction force of each cylinder", "about 1 % of "
                        "the maximum force", lo=0.0, lo_open=False)
    breakaway_ratio: float = _p(1.3, "-", "breakaway / Coulomb force", "docs/model.md sec. 11",
                                lo=1.0, lo_open=False, hi=10.0)
    stribeck_velocity: float = _p(0.01, "m/s", "Stribeck velocity threshold (Simscape "
                                  "Translational Friction)", "docs/model.md sec. 11")
    viscous: float = _p(5.0e3, "N s/m", "viscous friction coefficient", "docs/model.md sec. 11",
                        lo=0.0, lo_open=False)


@dataclass(frozen=True, kw_only=True)
class EndStop(_Group):
    stiffness: float = _p(1.0e8, "N/m", "end-stop contact stiffness", "docs/model.md sec. 11")
    damping: float = _p(4.0e4, "N s/m", "end-stop contact damping", "docs/model.md sec. 11",
                        lo=0.0, lo_open=False)


@dataclass(frozen=True, kw_only=True)
class Platform(_Group):
    mass: float = _p(2000.0, "kg", "platform mass M (drill unit, power head, feed beam)",
                     "docs/model.md sec. 11")
    spacing: float = _p(1.6, "m", "horizontal distance l1 between the cylinders", "paper eq. 1")
    pitch_inertia: float = _p(1.04e3, "kg m^2", "pitch inertia I about the centre of gravity",
                              "beam of 2.5 m", lo=0.0, lo_open=False)
    cg_offset: float = _p(0.2, "m", "centre of gravity ahead of the midpoint, toward the front",
                          "docs/model.md sec. 11", lo=None)
    gravity: float = _p(9.81, "m/s^2", "gravitational acceleration", "standard",
                        lo=0.0, lo_open=False)
    coupled: bool = _p(True, "-", "rigid platform couples the rods (false: independent "
                       "cylinders, paper eq. 7)", "docs/model.md sec. 6", kind=bool)

    def _check_combinations(self, where: str) -> None:
        if not abs(self.cg_offset) < self.spacing / 2.0:
            raise InputError(f"{where}: cg_offset = {self.cg_offset:g} m must lie between "
                             f"the cylinders, |cg_offset| < spacing/2 = {self.spacing / 2:g} m")


@dataclass(frozen=True, kw_only=True)
class Sensors(_Group):
    position_resolution: float = _p(5.0e-6, "m", "position quantisation step",
                                    "magnetostrictive sensor")
    position_noise: float = _p(20.0e-6, "m", "position noise standard deviation",
                               "magnetostrictive sensor", lo=0.0, lo_open=False)
    pressure_range: float = _p(25.0e6, "Pa", "pressure sensor full scale (0 .. range)",
                               "docs/model.md sec. 11")
    pressure_bits: int = _p(12, "bit", "pressure converter resolution", "docs/model.md sec. 11",
                            lo=1, lo_open=False, hi=32, kind=int)
    pressure_noise: float = _p(0.0025, "-", "pressure noise standard deviation / full scale",
                               "docs/model.md sec. 11", lo=0.0, lo_open=False, hi=0.1)
    noise: bool = _p(True, "-", "add sensor noise", "switch", kind=bool)
    quantisation: bool = _p(True, "-", "quantise the measurements", "switch", kind=bool)
    computation_delay: bool = _p(True, "-", "apply each command one sample late "
                                 "(controller computation time)", "paper PLC 1511C", kind=bool)


@dataclass(frozen=True, kw_only=True)
class Simulation(_Group):
    sample_time: float = _p(1.0e-3, "s", "controller sample time Ts (zero-order hold)",
                            "paper sec. 4.3.1 (1 kHz)", hi=0.1)
    integrator: str = _p("dopri5", "-", "plant integrator over each sample: adaptive "
                         "Dormand-Prince 5(4) or fixed-step RK4", "docs/performance.md",
                         kind=str, choices=("dopri5", "rk4"))
    rtol: float = _p(1.0e-7, "-", "relative local error tolerance of each dopri5 step",
                     "within 1e-8 m of Radau on every built-in scenario, docs/performance.md",
                     lo=1.0e-13, lo_open=False, hi=1.0e-2)
    substeps: int = _p(5, "-", "RK4 steps per sample (integrator rk4 only; step Ts/substeps)",
                       "within 1e-8 m of Radau on the nominal plant, docs/performance.md",
                       lo=1, lo_open=False, hi=10000, kind=int)
    seed: int = _p(0, "-", "seed of the sensor noise", "reproducibility", lo=0, lo_open=False,
                   hi=2 ** 63 - 1, kind=int)


_GROUPS: dict[str, type] = {
    "fluid": Fluid, "supply": Supply, "cylinder": Cylinder, "valve": Valve,
    "friction": Friction, "end_stop": EndStop, "platform": Platform, "sensors": Sensors,
    "simulation": Simulation,
}


def _table_name(cls: type) -> str:
    return next(name for name, c in _GROUPS.items() if c is cls)


@dataclass(frozen=True, kw_only=True)
class Params:
    """The whole plant: one group per TOML table. Both cylinders and valves share a group."""
    fluid: Fluid = field(default_factory=Fluid)
    supply: Supply = field(default_factory=Supply)
    cylinder: Cylinder = field(default_factory=Cylinder)
    valve: Valve = field(default_factory=Valve)
    friction: Friction = field(default_factory=Friction)
    end_stop: EndStop = field(default_factory=EndStop)
    platform: Platform = field(default_factory=Platform)
    sensors: Sensors = field(default_factory=Sensors)
    simulation: Simulation = field(default_factory=Simulation)

    def replace(self, **changes: dict[str, Any]) -> "Params":
        """A copy with some fields changed: ``p.replace(valve={"deadzone_upper": 1.0})``."""
        return params_from_dict(changes, base=self, where="Params.replace")


def group_classes() -> dict[str, type]:
    """The TOML table names and their dataclasses (used by docs and tests)."""
    return dict(_GROUPS)


def params_from_dict(data: dict[str, Any], *, base: Params | None = None,
                     where: str = "parameters") -> Params:
    """Override ``base`` (default: nominal) with ``{table: {key: value}}``; reject unknowns."""
    base = base or Params()
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected tables of parameters, got {type(data).__name__}")
    groups = {}
    for table, values in data.items():
        if table not in _GROUPS:
            raise InputError(f"{where}: unknown table [{shown_name(table)}]; allowed: "
                             f"{', '.join(_GROUPS)}")
        if not isinstance(values, dict):
            raise InputError(f"{where}: [{table}] must be a table of key = value, "
                             f"got {shown(values)}")
        cls = _GROUPS[table]
        known = {f.name: f for f in dataclasses.fields(cls)}
        for key, value in values.items():
            if key not in known:
                raise InputError(f"{where}: unknown key {table}.{shown_name(key)}; allowed: "
                                 f"{', '.join(known)}")
            check_value(f"{where}: [{table}]", key, value, known[key].metadata)
        try:
            groups[table] = dataclasses.replace(getattr(base, table), **values)
        except InputError as err:
            raise InputError(f"{where}: {err}") from None
    params = dataclasses.replace(base, **groups)
    _check_static_load(params, where)
    return params


def _check_static_load(params: Params, where: str) -> None:
    """Each rod's static load must be below what the supply can hold, A1 ps - A2 pt."""
    from .plant.layout import platform_matrices     # layout packs Params: imported late
    c, s, pl = params.cylinder, params.supply, params.platform
    capacity = c.area_cap * s.supply_pressure - c.area_rod * s.tank_pressure
    for cyl, load in zip(("front", "rear"), platform_matrices(params)[3:]):
        if load >= capacity:
            raise InputError(
                f"{where}: the cylinders cannot hold the static load at the supply pressure: "
                f"the {cyl} rod carries {load / 1e3:.4g} kN (platform.mass = {pl.mass:g} kg, "
                f"platform.cg_offset = {pl.cg_offset:g} m), but A1 x supply_pressure - A2 x "
                f"tank_pressure holds at most {capacity / 1e3:.4g} kN (cylinder.bore = "
                f"{c.bore:g} m, supply.supply_pressure = {s.supply_pressure:g} Pa); need a "
                f"lighter platform, a larger bore or a higher supply pressure")


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Read a TOML file, turning every way it can be bad into one InputError line."""
    path = Path(path)
    label = f"{what} file {shown_name(path, 4096)}"
    try:
        exists, regular = path.exists(), path.is_file()
    except OSError as err:                      # e.g. file name too long
        raise InputError(f"{label}: cannot be read ({err.strerror})") from None
    if not exists:
        raise InputError(f"{label}: not found")
    if not regular:
        raise InputError(f"{label}: is not a regular file")
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise InputError(f"{label}: cannot be read ({err.strerror})") from None
    if not raw.strip():
        raise InputError(f"{label}: is empty; expected TOML")
    if b"\x00" in raw:
        raise InputError(f"{label}: is binary; expected a UTF-8 TOML text file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"{label}: is not UTF-8 (byte {err.start}); "
                         f"expected a UTF-8 TOML text file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{label}: malformed TOML ({err})") from None
    except RecursionError:
        raise InputError(f"{label}: malformed TOML (arrays or tables nested too deeply)") \
            from None
    except ValueError as err:                   # an integer of more than 4300 digits
        raise InputError(f"{label}: malformed TOML ({str(err).split(';')[0]})") from None


class PlausibilityWarning(UserWarning):
    """An allowed value that is probably in the wrong unit; the run goes on (the command line
    prints it as one line ``dtaas: warning: ...``)."""


def plausibility_warning(where: str, message: str) -> None:
    """Warn that a value at ``where`` looks wrong (:class:`PlausibilityWarning`)."""
    warnings.warn(f"{where}: {message}", PlausibilityWarning, stacklevel=2)


PLAUSIBLE_FACTOR = 300.0   # a value this many times above or below its default is suspect
# units a value may have been written in instead of the SI unit: (name, size in SI units)
_MISTAKEN_UNITS: dict[str, tuple[tuple[str, float], ...]] = {
    "m": (("mm", 1e-3), ("um", 1e-6)), "m^2": (("mm^2", 1e-6), ("cm^2", 1e-4)),
    "m^3": (("L", 1e-3), ("cm^3", 1e-6)),
    "Pa": (("kPa", 1e3), ("bar", 1e5), ("MPa", 1e6), ("GPa", 1e9)),
    "kg": (("g", 1e-3), ("t", 1e3)), "kg/m^3": (("g/cm^3", 1e3),), "N": (("kN", 1e3),),
    "N/m": (("N/mm", 1e3), ("kN/mm", 1e6)), "N s/m": (("kN s/m", 1e3),),
    "m/s": (("mm/s", 1e-3),), "s": (("ms", 1e-3),), "Hz": (("kHz", 1e3),), "V": (("mV", 1e-3),),
    "m^3/(s Pa)": (("L/(min bar)", 1e-3 / 60.0 / 1e5),),
}


def unit_hint(unit: str, ratio: float) -> str:
    """The likely unit of a value ``ratio`` times its expected size in ``unit`` (the mistaken
    unit whose size brings it within a factor of about 3), or a plain hint."""
    if not 0.0 < ratio < math.inf:            # under- or overflowed: no unit explains it
        return "check its unit"
    fits = sorted((abs(math.log10(ratio) + math.log10(size)), name)   # no underflow
                  for name, size in _MISTAKEN_UNITS.get(unit, ()))
    if fits and fits[0][0] <= 0.5:
        return f"looks like {fits[0][1]} given for {unit}"
    return "check its unit"


def _warn_implausible(data: dict[str, Any], where: str) -> None:
    """Warn for each physical number given that is :data:`PLAUSIBLE_FACTOR` or more times
    above or below its (non-zero) default; anything else in ``data`` is left to validation."""
    for table, values in data.items():
        if table not in _GROUPS or not isinstance(values, dict):
            continue
        for f in dataclasses.fields(_GROUPS[table]):
            unit = f.metadata["unit"]
            if f.metadata["kind"] is not float or unit == "-" or f.default == 0 \
                    or not finite_number(values.get(f.name)) or values[f.name] == 0:
                continue
            value = float(values[f.name])
            ratio = abs(value / f.default)
            if 1.0 / PLAUSIBLE_FACTOR < ratio < PLAUSIBLE_FACTOR:
                continue
            size = (f"{ratio:.4g} times" if ratio > 1.0 else
                    f"1/{abs(f.default / value):.4g} of")   # a subnormal's ratio underflows
            plausibility_warning(where, f"{table}.{f.name} = {value:g} {unit} is {size} its "
                                        f"default {f.default:g} {unit}; "
                                        f"{unit_hint(unit, ratio)}")


def load_params(path: str | Path | None) -> Params:
    """Nominal parameters, overridden by the TOML file ``path`` if given.

    A value a :data:`PLAUSIBLE_FACTOR` times off its default's size gives a
    :class:`PlausibilityWarning` naming the key and the likely unit, before the file is
    validated (so the hint comes with an error it may cause).
    """
    if path is None:
        return Params()
    where = f"parameter file {shown_name(path, 4096)}"
    data = read_toml(path, "parameter")
    _warn_implausible(data, where)
    return params_from_dict(data, where=where)
