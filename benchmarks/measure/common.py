"""What the pieces share: the run they time, their settings and the clock."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from dtaas import Params, load_scenario

SCENARIO = "target"
CONTROLLER = "asmc"


@dataclasses.dataclass(frozen=True)
class Settings:
    """``quick``: shorter runs, to test the script; ``jobs``: the batch size (None: default)."""
    quick: bool = False
    jobs: int | None = None
    params: Params = dataclasses.field(default_factory=Params)

    @property
    def repeat(self) -> int:
        """Repeats of a timed call whose median is kept."""
        return 3 if self.quick else 7


def clock(fn, *args, repeat: int = 1, **kwargs) -> tuple[dict, object]:
    """Median wall and CPU time [s] of ``repeat`` calls; also the last return value."""
    walls, cpus = [], []
    out = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn(*args, **kwargs)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return {"wall_s": float(np.median(walls)), "cpu_s": float(np.median(cpus)),
            "wall_min_s": float(min(walls)), "repeat": repeat}, out


def quiet(params: Params) -> Params:
    """No sensor noise or quantisation: the accuracy comparison of the integrators."""
    return params.replace(sensors={"noise": False, "quantisation": False})


def shortened(name: str, duration: float | None):
    """Scenario ``name``, cut to ``duration`` [s] (None: as it is)."""
    sc = load_scenario(name)
    return sc if duration is None else dataclasses.replace(sc, duration=duration)
