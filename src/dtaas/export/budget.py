"""What one update of an exported controller costs on an S7-1500 CPU, in its worst case
(docs/deployment.md sec. 3), and whether two cylinders' updates fit a share of the cycle.

The exported Structured Text is run once by :mod:`dtaas.export.st_runner` with operation
counting on, in the worst case of its gains (:func:`worst_update`), and the operations are
priced at the typical instruction times of the CPU (``dtaas/data/s7_1500.toml``). The
comparison (:class:`Price`): ``cylinders`` x (one cylinder's worst-case update) against
``share`` x the task's cycle (the exported sample time, 1 ms by default): the two
cylinders' blocks run in the same cyclic task, one after the other.

    program = StProgram.parse(structured_text(law, header(law, "plc", "nominal")))
    price = price_law(law, program, Params(), cpu="1511", share=0.5)
    price.fits, price.text()           # False, 'the ASMC's worst-case update costs 977 us ...'

``benchmarks/cycle_budget.py`` tabulates the same figures over node caps and CPUs.
"""

from __future__ import annotations

import tomllib
import warnings
from dataclasses import dataclass
from importlib import resources

from ..control.kernel import TRACK_CHECK
from ..errors import InputError
from ..params import Params, PlausibilityWarning
from .lower import Law
from .st import block_name

DEFAULT_CPU = "1511"        # the paper's CPU 1511C
DEFAULT_SHARE = 0.5         # of the cycle, for both cylinders
CYLINDERS = 2               # instances of the block in one cyclic task (front, rear)
CYLINDER_WORDS = "two"


def _load() -> tuple[dict[str, dict[str, float]], dict[str, tuple[str, int]], tuple[str, int]]:
    data = tomllib.loads(resources.files("dtaas").joinpath("data", "s7_1500.toml")
                         .read_text("utf-8"))
    # ns -> s as the decimal literal says (60e-9, not 60 * 1e-9: the same bits as before)
    cpus = {cpu: {kind: float(f"{ns}e-9") for kind, ns in times.items()}
            for cpu, times in data["cpu"].items()}
    price = {op: (kind, int(n)) for op, (kind, n) in data["price"].items()}
    return cpus, price, price.pop("default")


CPUS, PRICE, DEFAULT = _load()


class OverBudgetWarning(PlausibilityWarning):
    """An export written with ``--over-budget`` although its worst case does not fit (the
    command line prints it as one line ``dtaas: warning: ...``)."""


def priced(ops: dict[str, int], cpu: str = DEFAULT_CPU) -> float:
    """Time [s] of the counted operations ``ops`` on an S7-1500 CPU ``cpu``."""
    return sum(n * CPUS[cpu][PRICE.get(k, DEFAULT)[0]] * PRICE.get(k, DEFAULT)[1]
               for k, n in ops.items())


def check_cpu(cpu: str) -> str:
    """``cpu`` if it is one of :data:`CPUS`, else a one-line InputError."""
    if str(cpu) not in CPUS:
        raise InputError(f"--cpu {cpu}: no figures for it; allowed: {', '.join(CPUS)}")
    return str(cpu)


def worst_inputs(params: Params) -> dict[str, float]:
    """Measurements and references that the guard accepts on the plant ``params``: rod at
    mid-stroke on its reference, cap and rod pressures at 32 % and 28 % of the sensor range
    (0.4 m, 8 and 7 MPa on the nominal plant)."""
    x, p = 0.5 * params.cylinder.stroke, params.sensors.pressure_range
    return dict(position=x, pressure_cap=0.32 * p, pressure_rod=0.28 * p, position_ref=x,
                velocity_ref=0.0)


def worst_update(program, controller: str, cap: int, params: Params) -> dict[str, int]:
    """Operation counts of the worst-case update of ``program``'s block (its parameters at
    their exported values): the tracking supervision's look falls on this sample; for the
    ASMC the network is full (``cap`` nodes, every one close enough for its exponential) and
    every other node merges into the winner in the same update (the longest merge pass)."""
    inst = program.block(block_name(controller), count_ops=True)
    inputs = worst_inputs(params)
    inst(**inputs, reset=True)                       # filters started, network empty
    inst["st.track_phase"] = TRACK_CHECK - 1.0       # the supervision looks this sample
    if controller == "asmc":
        inst["prm.max_nodes"] = float(cap)
        n, ps = params.cylinder.area_rod / params.cylinder.area_cap, \
            params.supply.supply_pressure
        z = (0.0, 0.0, (inputs["pressure_cap"] - n * inputs["pressure_rod"]) / ps)
        centres = inst["st.centres"]
        for j in range(cap):
            centres[3 * j:3 * j + 3] = z
        inst["st.nodes"] = float(cap)
    before = dict(inst.ops)
    inst(**inputs, reset=False)
    if inst["fault_code"]:
        raise RuntimeError(f"the worst-case update of the {controller} faulted (code "
                           f"{inst['fault_code']}): it prices the guard's path, not the law's")
    return {k: v - before.get(k, 0) for k, v in inst.ops.items() if v - before.get(k, 0)}


def cycle_share(one_cylinder_s: float, cycle_s: float) -> float:
    """The share of the cycle ``cycle_s`` [s] that :data:`CYLINDERS` updates of
    ``one_cylinder_s`` [s] each take."""
    return CYLINDERS * one_cylinder_s / cycle_s


@dataclass(frozen=True)
class Price:
    """One cylinder's worst-case update on ``cpu`` against the cycle share allowed."""
    controller: str
    cpu: str
    nodes: int                  # the ASMC's node cap (max_nodes); 0 for the others
    one_cylinder_s: float       # s per update on the CPU
    cycle_s: float              # the task's cycle: the exported sample time
    share: float                # allowed share of the cycle for the CYLINDERS updates
    fitting_nodes: int | None   # the largest node cap that fits on this CPU (ASMC)
    fitting_cpus: tuple[str, ...]   # the CPUs on which this export fits

    @property
    def cycle_share(self) -> float:
        """The share of the cycle that the two cylinders' worst-case updates take."""
        return cycle_share(self.one_cylinder_s, self.cycle_s)

    @property
    def fits(self) -> bool:
        return self.cycle_share <= self.share

    def text(self) -> str:
        """``the ASMC's worst-case update costs 977 us per cylinder on a CPU 1511 (25 RBF
        nodes): two cylinders take 195 % of the 1 ms cycle (allowed: 50 %)``."""
        nodes = f" ({self.nodes} RBF nodes)" if self.controller == "asmc" else ""
        return (f"the {self.controller.upper()}'s worst-case update costs "
                f"{self.one_cylinder_s * 1e6:.0f} us per cylinder on a CPU {self.cpu}{nodes}: "
                f"the {CYLINDER_WORDS} cylinders take {100 * self.cycle_share:.0f} % of the "
                f"{self.cycle_s * 1e3:g} ms cycle (allowed: {100 * self.share:g} %, "
                "--cycle-share)")

    def remedies(self) -> str:
        """What would fit: fewer nodes, a faster CPU, or ``--over-budget``."""
        out = []
        if self.controller == "asmc" and self.fitting_nodes:
            out.append(f"max_nodes = {self.fitting_nodes} or fewer (an [asmc] gain)")
        if self.fitting_cpus:
            out.append(f"--cpu {' or '.join(self.fitting_cpus)}")
        return ", ".join(out + ["or --over-budget to write it anyway (with a warning)"])


def price_law(law: Law, program, params: Params, cpu: str = DEFAULT_CPU,
              share: float = DEFAULT_SHARE) -> Price:
    """The :class:`Price` of ``law`` exported as ``program`` (its parsed Structured Text) on
    the design model ``params``: its worst case at its own node cap (``max_nodes``)."""
    cpu = check_cpu(cpu)
    if not 0.0 < share <= 1.0:
        raise InputError(f"--cycle-share {100 * share:g}: allowed: more than 0 and at most "
                         "100 (percent of the cycle)")
    cap = 0
    if law.controller == "asmc":
        cap = int(next(f.value for f in law.params if f.name == "max_nodes"))
    ops = worst_update(program, law.controller, cap, params)

    def fits(t: float) -> bool:
        return cycle_share(t, law.sample_time) <= share

    fitting_nodes = None
    if law.controller == "asmc" and not fits(priced(ops, cpu)):
        fitting_nodes = next((n for n in range(cap - 1, 0, -1) if fits(priced(
            worst_update(program, law.controller, n, params), cpu))), None)
    fitting = tuple(c for c in CPUS if c != cpu and fits(priced(ops, c)))
    return Price(law.controller, cpu, cap, priced(ops, cpu), law.sample_time, share,
                 fitting_nodes, fitting)


def check_price(price: Price, over_budget: bool = False) -> None:
    """Refuse (one line, :class:`~dtaas.errors.InputError`) an export whose worst case does
    not fit the share of the cycle; with ``over_budget`` warn (:class:`OverBudgetWarning`)."""
    if price.fits:
        return
    if not over_budget:
        raise InputError(f"{price.text()}; allowed: {price.remedies()}")
    warnings.warn(f"{price.text()}; written anyway (--over-budget): measure the cycle with "
                  "RUNTIME on the PLC before closing the loop", OverBudgetWarning, stacklevel=2)
