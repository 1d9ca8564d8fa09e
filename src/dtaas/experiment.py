"""One scenario, several controllers: run, tabulate, and write the result files safely.

Files are written into a hidden staging folder inside the output folder and moved into
place only when all of them are complete, so a run that fails half-way leaves nothing that
looks like a finished result; an output folder holding earlier results is refused unless
``overwrite`` is given.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import tomllib
from importlib import resources
from pathlib import Path
from typing import Callable

import numpy as np

from .control.gains import GainSet
from .errors import InputError
from .kinematics import pitch_angle
from .metrics import PRIMARY_KEYS, result_metrics
from .params import Params
from .plant.layout import CYLINDERS
from .plotting import disturbance_figure, save, tracking_figure
from .scenario import Scenario
from .simulate import Result, simulate

CONTROLLERS = ("pid", "smc", "asmc")
TABLE_ROWS = (("mean_abs_error_mm", "mean abs error [mm]"),
              ("max_abs_error_mm", "max abs error [mm]"),
              ("rms_error_mm", "RMS error [mm]"),
              ("iae_mm_s", "IAE [mm s]"),
              ("settling_time_s", "settling time [s]"),
              ("control_effort_v", "control effort RMS [V]"),
              ("chattering_v", "chattering [V/sample]"))


def run_controllers(scenario: Scenario, controllers=CONTROLLERS, *, params: Params,
                    gains: GainSet, progress: Callable[[str], None] | None = None
                    ) -> dict[str, Result]:
    """Run each controller on the same scenario, plant and noise (common random numbers)."""
    out = {}
    for c in controllers:
        if progress:
            progress(f"running {c} on {scenario.name} ({scenario.duration:g} s simulated)")
        out[c] = simulate(scenario, c, params=params, gains=gains)
    return out


def metrics_document(scenario: Scenario, results: dict[str, Result]) -> dict:
    """The content of metrics.json."""
    first = next(iter(results.values()))
    return {"scenario": scenario.name, "paper_figure": scenario.paper_figure,
            "gains": first.gains, "seed": first.seed,
            "controllers": {c: result_metrics(r) for c, r in results.items()}}


def improvement_percent(better: float | None, baseline: float | None) -> float | None:
    """How much smaller ``better`` is than ``baseline``, in % of the baseline."""
    if better is None or baseline is None or baseline == 0.0:
        return None
    return (baseline - better) / baseline * 100.0


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "not settled"
    if isinstance(v, float) and math.isnan(v):
        return "-"
    return f"{v:.{digits}f}"


def comparison_table(doc: dict, markdown: bool = False) -> str:
    """The paper-style table: each metric and cylinder, the controllers, ASMC's improvement."""
    ctrls = list(doc["controllers"])
    head = ["metric", "cylinder"] + [c.upper() for c in ctrls]
    has_asmc = "asmc" in ctrls
    head += [f"ASMC vs {c.upper()} [%]" for c in ctrls if c != "asmc"] if has_asmc else []
    rows = []
    for key, label in TABLE_ROWS:
        for cyl in CYLINDERS:
            vals = [doc["controllers"][c][cyl][key] for c in ctrls]
            row = [label, cyl] + [_fmt(v) for v in vals]
            if has_asmc:
                a = doc["controllers"]["asmc"][cyl][key]
                gains = (improvement_percent(a, doc["controllers"][c][cyl][key])
                         for c in ctrls if c != "asmc")
                row += ["-" if g is None else _fmt(g, 1) for g in gains]
            rows.append(row)
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    return text_table(head, rows)


def text_table(head: list[str], rows: list[list[str]]) -> str:
    """A plain-text table with aligned columns and a rule under the header."""
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    fmt = lambda r: "  ".join(str(x).ljust(w) for x, w in zip(r, widths)).rstrip()  # noqa: E731
    return "\n".join([fmt(head), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows])


def ranking_holds(doc: dict, cylinder: str) -> bool:
    """The paper's claim on its metric: ASMC < SMC < PID."""
    key = PRIMARY_KEYS[doc["controllers"]["asmc"]["primary"]]
    v = [doc["controllers"][c][cylinder][key] for c in CONTROLLERS]
    return None not in v and v[2] < v[1] < v[0]


def trajectories_table(results: dict[str, Result]) -> tuple[list[str], np.ndarray]:
    """Columns and data of trajectories.csv (SI units: s, m, V, Pa, deg, m/s)."""
    first = next(iter(results.values()))
    cols, data = ["t"], [first.t]
    for c, r in results.items():
        for i, cyl in enumerate(CYLINDERS):
            for name, arr in (("ref", r.x_ref), ("x", r.x), ("u", r.u), ("p1", r.p1),
                              ("p2", r.p2)):
                cols.append(f"{c}_{cyl}_{name}")
                data.append(arr[:, i])
        cols.append(f"{c}_pitch_deg")
        data.append(np.degrees(pitch_angle(r.x[:, 0], r.x[:, 1],
                                           r.params.platform.spacing)))
        if c == "asmc":
            for i, cyl in enumerate(CYLINDERS):
                cols.append(f"asmc_{cyl}_disturbance_estimate")
                data.append(r.disturbance_estimate[:, i])
    return cols, np.column_stack(data)


class OutputFolder:
    """Stage files, then move them into ``path`` together (see the module docstring).

    The folder is checked (and created) before any work is done, so a bad ``--out`` fails at
    once. With ``overwrite`` the earlier results are replaced as a whole: files of the
    earlier run that the new one does not write are removed, so nothing stale remains.
    """

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.overwrite = overwrite
        if self.path.exists() and not self.path.is_dir():
            raise InputError(f"--out {self.path}: exists and is not a folder")
        earlier = self._earlier() if self.path.is_dir() and not overwrite else []
        if earlier:
            raise InputError(f"--out {self.path}: holds earlier results ({', '.join(earlier[:4])}"
                             f"{', ...' if len(earlier) > 4 else ''}); choose another folder "
                             f"or pass --overwrite")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"--out {self.path}: cannot create the folder "
                             f"({err.strerror})") from None
        if not os.access(self.path, os.W_OK):
            raise InputError(f"--out {self.path}: the folder is not writable")

    def _earlier(self) -> list[str]:
        return sorted(p.name for p in self.path.iterdir() if not p.name.startswith("."))

    def __enter__(self) -> Path:
        try:
            self._stage = Path(tempfile.mkdtemp(prefix=".partial-", dir=self.path))
        except OSError as err:
            raise InputError(f"--out {self.path}: cannot write there ({err.strerror})") from None
        return self._stage

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                if self.overwrite:
                    for name in self._earlier():
                        target = self.path / name
                        shutil.rmtree(target) if target.is_dir() else target.unlink()
                for item in sorted(self._stage.iterdir()):
                    item.replace(self.path / item.name)
        except OSError as err:
            raise InputError(f"--out {self.path}: cannot write the results "
                             f"({err.strerror})") from None
        finally:
            shutil.rmtree(self._stage, ignore_errors=True)


def write_scenario_files(folder: Path, scenario: Scenario, results: dict[str, Result],
                         doc: dict) -> list[str]:
    """metrics.json, trajectories.csv and the figures of one scenario into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "metrics.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n",
                                         encoding="utf-8")
    cols, data = trajectories_table(results)
    np.savetxt(folder / "trajectories.csv", data, delimiter=",", header=",".join(cols),
               comments="", fmt="%.10g")
    save(tracking_figure(results), folder / "tracking.png")
    written = ["metrics.json", "trajectories.csv", "tracking.png"]
    if "asmc" in results and scenario_has_matched_disturbance(scenario):
        save(disturbance_figure(results["asmc"]), folder / "disturbance.png")
        written.append("disturbance.png")
    return written


def scenario_has_matched_disturbance(scenario: Scenario) -> bool:
    return any(d["channel"] in ("spool_offset", "leak") for d in scenario.disturbances)


def paper_results() -> dict:
    """The paper's reported numbers (model.md sec. 5), by scenario, cylinder and metric."""
    text = resources.files("dtaas").joinpath("data", "paper_results.toml").read_text("utf-8")
    return tomllib.loads(text)
