"""One scenario, several controllers: run, tabulate, and write the result files safely.

Files are written into a hidden staging folder inside the output folder and moved into
place only when all of them are complete, so a run that fails half-way (or is interrupted)
leaves nothing that looks like a finished result, and no new empty folder; an output folder
holding earlier results is refused unless ``overwrite`` is given. Every file records what
produced it (:func:`provenance`); the files, their columns and keys are described in
docs/outputs.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import textwrap
import tomllib
from dataclasses import dataclass
from importlib import resources
from importlib.metadata import version
from pathlib import Path
from typing import Callable

import numpy as np

from .control.gains import BUILTIN as BUILTIN_GAINS
from .control.gains import GainSet
from .errors import InputError
from .interface import Plant, simulate_with_plant
from .kinematics import pitch_angle
from .logs import log_from_result, parquet, write_log, write_parquet
from .metrics import PRIMARY_KEYS, faults_raised, result_metrics
from .params import Params, group_classes
from .plant.layout import CYLINDERS
from .plotting import (command_figure, disturbance_figure, platform_figure, save,
                       tracking_figure)
from .scenario import Scenario, builtin_names
from .simulate import Result, simulate

CONTROLLERS = ("pid", "smc", "asmc")
TABLE_ROWS = (("mean_abs_error_mm", "mean abs error [mm]"),
              ("max_abs_error_mm", "max abs error [mm]"),
              ("rms_error_mm", "RMS error [mm]"),
              ("iae_mm_s", "IAE [mm s]"),
              ("settling_time_s", "settling time [s]"),
              ("overshoot_percent", "overshoot [%]"),
              ("control_effort_v", "control effort RMS [V]"),
              ("chattering_v", "chattering [V/sample]"))


def run_controllers(scenario: Scenario, controllers=CONTROLLERS, *, params: Params,
                    gains: GainSet, design_params: Params | None = None,
                    progress: Callable[[str], None] | None = None,
                    plant: Plant | None = None) -> dict[str, Result]:
    """Run each controller on the same scenario, plant and noise (common random numbers);
    ``design_params`` is what the controllers believe (default: the plant ``params``);
    ``plant``: another plant, run by :func:`dtaas.interface.simulate_with_plant`."""
    out = {}
    for c in controllers:
        if progress:
            progress(f"running {c} on {scenario.name} ({scenario.duration:g} s simulated)")
        out[c] = (simulate(scenario, c, params=params, gains=gains, design_params=design_params)
                  if plant is None else
                  simulate_with_plant(plant, scenario, c, params=params, gains=gains,
                                      design_params=design_params))
    return out


@dataclass(frozen=True)
class Inputs:
    """The files behind a run as the user named them: a scenario name or file, a ``--params``
    file, a gain set name or file and a ``--design-params`` file; None: none (``params_file``,
    ``design_file``) or not known. ``plant``: the ``--plant`` FMU and its map (None: the
    built-in plant)."""
    scenario: str | None = None
    params_file: Path | None = None
    gains: str | None = None
    design_file: Path | None = None
    plant: tuple[Path, Path] | None = None


def _sha256(read: Callable[[], bytes], what: str) -> str:
    try:
        return hashlib.sha256(read()).hexdigest()
    except OSError as err:
        raise InputError(f"{what}: cannot be read ({err.strerror})") from None


def _packaged(*parts: str) -> dict:
    """A built-in data file: no path, the SHA-256 of the packaged file."""
    res = resources.files("dtaas").joinpath("data", *parts)
    return {"builtin": True, "path": None, "sha256": _sha256(res.read_bytes, "/".join(parts))}


def user_file(path: str | Path, what: str) -> dict:
    """A user's file: its path as given and the SHA-256 of its content."""
    return {"builtin": False, "path": str(path),
            "sha256": _sha256(Path(path).read_bytes, f"{what} file {path}")}


def scenario_source(name_or_path: str) -> dict:
    """Where a scenario came from: ``builtin``, ``path`` (None for a built-in), ``sha256``."""
    name = str(name_or_path)
    group = next((g for g in ("scenarios", "faults") if name in builtin_names(g)), None)
    return _packaged(group, f"{name}.toml") if group else user_file(name, "scenario")


def gains_source(name_or_path: str) -> dict:
    """Where a gain set came from: ``builtin``, ``path`` (None for a built-in), ``sha256``."""
    name = str(name_or_path)
    return _packaged("gains", f"{name}.toml") if name in BUILTIN_GAINS else user_file(name,
                                                                                        "gain")


def parameter_overrides(params: Params) -> dict:
    """The parameters that differ from the nominal plant, ``{table: {key: value}}`` (SI)."""
    nominal = Params()
    out = {}
    for table in group_classes():
        mine, default = getattr(params, table), getattr(nominal, table)
        changed = {f.name: getattr(mine, f.name) for f in dataclasses.fields(mine)
                   if getattr(mine, f.name) != getattr(default, f.name)}
        if changed:
            out[table] = changed
    return out


def provenance(result: Result, inputs: Inputs = Inputs()) -> dict:
    """What produced a result (docs/outputs.md): dtaas version, scenario, parameter file and
    overrides, gain set, seed and integrator; files ``inputs`` does not name are null."""
    return study_provenance(result.params, inputs, scenario=result.scenario.name,
                            gains=result.gains, seed=result.seed)


def study_provenance(params: Params, inputs: Inputs, *, scenario: str | None, gains: str,
                     seed: int | None) -> dict:
    """:func:`provenance` of a study on the plant ``params`` (a robustness study's base, the
    plant of ``dtaas margins``); ``scenario`` and ``seed`` None where there is none."""
    unknown = {"builtin": None, "path": None, "sha256": None}
    params_file, design_file = ({"path": None, "sha256": None} if path is None else
                                user_file(path, "parameter")
                                for path in (inputs.params_file, inputs.design_file))
    sim = params.simulation
    return {
        "dtaas_version": version("dtaas"),
        "scenario": {"name": scenario,
                     **(scenario_source(inputs.scenario) if inputs.scenario else unknown)},
        "params": {"path": params_file["path"], "sha256": params_file["sha256"],
                   "overrides": parameter_overrides(params)},
        "design_params": design_file,
        "plant": None if inputs.plant is None else {
            "fmu": user_file(inputs.plant[0], "plant FMU"),
            "map": user_file(inputs.plant[1], "plant map")},
        "gains": {"name": gains, **(gains_source(inputs.gains) if inputs.gains else unknown)},
        "seed": seed,
        "simulation": {"integrator": sim.integrator, "rtol": sim.rtol, "substeps": sim.substeps,
                       "sample_time_s": sim.sample_time},
    }


def integrator_text(integrator: str, rtol: float, substeps: int) -> str:
    """How the plant was integrated, for headers: the adaptive pair's tolerance or the fixed
    RK4 substeps."""
    return (f"{integrator} (rtol {rtol:g})" if integrator == "dopri5"
            else f"{integrator} ({substeps} substeps per sample)")


def describe_inputs(prov: dict) -> str:
    """The gain set and the parameter file (or that parameters were changed) of a provenance
    block, for headers and titles."""
    path = prov["params"]["path"]
    plant = (f", params '{path}'" if path is not None else
             ", parameters changed from nominal" if prov["params"]["overrides"] else "")
    design = prov["design_params"]["path"]
    believed = f", design model '{design}'" if design is not None else ""
    fmu = f", plant FMU '{prov['plant']['fmu']['path']}'" if prov.get("plant") else ""
    return f"gains '{prov['gains']['name']}'{plant}{believed}{fmu}"


def metrics_document(scenario: Scenario, results: dict[str, Result],
                     inputs: Inputs = Inputs()) -> dict:
    """The content of metrics.json: provenance, and per controller the metrics of every
    window and the faults raised (docs/outputs.md)."""
    first = next(iter(results.values()))
    return {"scenario": scenario.name, "paper_figure": scenario.paper_figure,
            "gains": first.gains, "seed": first.seed, "provenance": provenance(first, inputs),
            "controllers": {c: {**result_metrics(r), "faults": faults_raised(r)}
                            for c, r in results.items()}}


# Why a table cell holds no number: the note printed under the table, by key.
NOTES = {
    "from_start": "inside the band from the window's first sample (settled_from_start): "
                  "nothing settles, so there is no settling time to compare",
    "not_settled": "a controller did not settle (outside the band at the window's last "
                   "sample): no percentage",
    "no_step": "no overshoot (null): the window holds no step larger than its band",
    "zero_baseline": "the baseline is 0: no percentage",
    "ratio": "the ASMC's value is more than ten times the baseline's: shown as the ratio "
             "(x N), a percentage of a near-zero baseline says nothing",
}
NOTE_MARKS = {key: f"({chr(ord('a') + i)})" for i, key in enumerate(NOTES)}
RATIO_SHOWN = 10.0   # beyond this ratio to the baseline a cell shows the ratio, not a %
GAIN_LEGEND = ("vs X [%]: how much lower the ASMC's value is than X's, (X - ASMC) / X x 100: "
               "positive when the ASMC's value is lower, the better way for every metric here "
               "(errors, times, overshoot, effort, chattering)")
NOTE_WIDTH = 100   # the console table's notes are wrapped to this many columns
FAULT_MEANING = ("in these samples the controller detected a fault and commanded 0 V, its "
                 "safe state (closed centre); the metrics include them")


def improvement_percent(better: float, baseline: float) -> float:
    """How much lower ``better`` is than ``baseline`` (non-zero), in % of the baseline."""
    return (baseline - better) / baseline * 100.0


def comparable(m: dict, key: str) -> tuple[float | None, str | None]:
    """Metric ``key`` of one cylinder's metrics ``m`` as a number to compare, or None and the
    key of the note saying why there is none."""
    if key == "settling_time_s" and m["settled_from_start"]:
        return None, "from_start"
    if m[key] is None:
        return None, "not_settled" if key == "settling_time_s" else "no_step"
    return m[key], None


def value_cell(m: dict, key: str, spec: str = ".3f") -> tuple[str, str | None]:
    """Table text of one metric and the note key it refers to (None: none)."""
    value, why = comparable(m, key)
    if why == "from_start":             # exactly 0 s: no digits that look measured
        return f"0 {NOTE_MARKS[why]}", why
    if why == "not_settled":
        return "not settled", None
    if why:
        return f"- {NOTE_MARKS[why]}", why
    return f"{value:{spec}}", None


def gain_cell(better: dict, baseline: dict, key: str,
              spec: str = ".1f") -> tuple[str, str | None]:
    """Table text of how much lower metric ``key`` is in ``better`` than in ``baseline`` [%],
    or "-" and the note key saying why there is no percentage."""
    b, why_b = comparable(better, key)
    a, why_a = comparable(baseline, key)
    why = why_b or why_a or ("zero_baseline" if a == 0.0 else None)
    if why:
        return f"- {NOTE_MARKS[why]}", why
    if b > RATIO_SHOWN * a > 0.0:
        return f"x{b / a:.3g} {NOTE_MARKS['ratio']}", "ratio"
    return f"{improvement_percent(b, a):{spec}}", None


def note_lines(used) -> list[str]:
    """The notes of the note keys ``used``, in a fixed order."""
    return [f"{NOTE_MARKS[k]} {text}" for k, text in NOTES.items() if k in used]


def comparison_table(doc: dict, markdown: bool = False) -> str:
    """The paper-style table, one per cylinder: each metric, the controllers, and how much
    lower the ASMC's value is than each other's [%]; under them the sign convention and a
    note for every cell without a number (the console's wrapped to :data:`NOTE_WIDTH`)."""
    ctrls = list(doc["controllers"])
    others = [c for c in ctrls if c != "asmc"] if "asmc" in ctrls else []
    head = ["metric"] + [c.upper() for c in ctrls] + [f"vs {c.upper()} [%]" for c in others]
    blocks, used = [], set()
    for cyl in CYLINDERS:
        m = {c: doc["controllers"][c][cyl] for c in ctrls}
        rows = []
        for key, label in TABLE_ROWS:
            cells = ([value_cell(m[c], key) for c in ctrls]
                     + [gain_cell(m["asmc"], m[c], key) for c in others])
            rows.append([label] + [text for text, _ in cells])
            used |= {why for _, why in cells if why}
        blocks.append((f"{cyl} cylinder", rows))
    notes = ([GAIN_LEGEND] if others else []) + note_lines(used)
    if markdown:
        lines = []
        for title, rows in blocks:
            lines += [f"**{title}**", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(r) + " |" for r in rows] + [""]
        return "\n".join(lines + [f"- {n}" for n in notes])
    tables = [f"{title}\n{text_table(head, rows)}" for title, rows in blocks]
    return "\n\n".join(tables + ["\n".join(textwrap.fill(n, NOTE_WIDTH, subsequent_indent="    ")
                                           for n in notes)])


def open_loop_table(results: dict[str, Result]) -> str:
    """What a run of a scenario with open-loop segments did instead of tracking (its
    tracking metrics say nothing): per segment its span and, per cylinder, the rod's range
    over it and whether its safe stroke ended it early; under it the rods' ranges over the
    run. One table per controller holding the rods, titled when there are several."""
    from .identify.plan import segment_outcomes
    head = ["segment", "from [s]", "to [s]", "safe stroke [m]"] + [
        f"{cyl} {what}" for cyl in CYLINDERS for what in ("rod [m]", "played")]
    blocks = []
    for c, r in results.items():
        rows, early = [], 0
        for j, seg in enumerate(segment_outcomes(r), 1):
            lo, hi = seg["safe_stroke"]
            cells = [str(j), f"{seg['start']:g}", f"{seg['stop']:g}", f"{lo:g} .. {hi:g}"]
            early += any(m["ended_s"] is not None for m in seg["cylinders"].values())
            for cyl in CYLINDERS:
                m = seg["cylinders"].get(cyl)
                cells += (["-", "held (no commands)"] if m is None else
                          [f"{m['lowest']:.3f} .. {m['highest']:.3f}",
                           "to its end" if m["ended_s"] is None
                           else f"ended at {m['ended_s']:.3f} s"])
            rows.append(cells)
        ranges = ", ".join(f"{cyl} {r.x[:, i].min():.3f} .. {r.x[:, i].max():.3f} m"
                           for i, cyl in enumerate(CYLINDERS))
        title = [f"{c.upper()} holding the rods"] if len(results) > 1 else []
        blocks.append("\n".join(title + [
            text_table(head, rows),
            f"{early or 'no'} segment{'' if early == 1 else 's'} ended early (safe stroke left)",
            f"rods over the run: {ranges} (stroke 0 .. {r.params.cylinder.stroke:g} m)"]))
    return "\n\n".join(blocks)


def fault_lines(doc: dict) -> list[str]:
    """One line per controller, cylinder and fault code raised (none: an empty list)."""
    return [f"FAULT {c} {cyl}: {f['name']}, {f['first_s']:.3f}-{f['last_s']:.3f} s, "
            f"{100.0 * f['share']:.3g} % of samples"
            for c, m in doc["controllers"].items() for cyl in CYLINDERS
            for f in m["faults"][cyl]]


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
    """Columns and data of trajectories.csv; each name ends in its unit (s, m, V, Pa, deg,
    m/s; ``fault_code``: the controller's fault code, 0 none), docs/outputs.md."""
    first = next(iter(results.values()))
    cols, data = ["t_s"], [first.t]
    for c, r in results.items():
        for i, cyl in enumerate(CYLINDERS):
            for name, arr in (("ref_m", r.x_ref), ("x_m", r.x), ("x_meas_m", r.x_meas),
                              ("u_V", r.u), ("p1_Pa", r.p1), ("p2_Pa", r.p2),
                              ("fault_code", r.fault)):
                cols.append(f"{c}_{cyl}_{name}")
                data.append(arr[:, i])
        cols.append(f"{c}_pitch_deg")
        data.append(np.degrees(pitch_angle(r.x[:, 0], r.x[:, 1],
                                           r.params.platform.spacing)))
        if c == "asmc":
            for i, cyl in enumerate(CYLINDERS):
                cols.append(f"asmc_{cyl}_disturbance_estimate_m_per_s")
                data.append(r.disturbance_estimate[:, i])
    return cols, np.column_stack(data)


def make_folders(path: Path) -> list[Path]:
    """Make the folder ``path`` and its missing parents (an ``OSError`` as ``mkdir``'s);
    returns those made, innermost first, for :func:`remove_empty`."""
    made = [p for p in (path, *path.parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        remove_empty(made)
        raise
    return made


def remove_empty(made: list[Path]) -> None:
    """Remove the folders of ``made`` (:func:`make_folders`) that are empty, innermost first;
    a folder that holds anything, and so its parents, stays."""
    for folder in (f for f in made if f.is_dir()):
        try:
            folder.rmdir()
        except OSError:
            return


def writable_folder(folder: Path, out: Path) -> list[Path]:
    """Make ``folder`` (and its missing parents) for the option ``--out out`` and check that
    it can be written: a one-line InputError otherwise, with nothing made left behind.
    Returns the folders made, for :func:`remove_empty`."""
    try:
        made = make_folders(folder)
    except OSError as err:
        raise InputError(f"--out {out}: cannot create the folder {folder} "
                         f"({err.strerror})") from None
    if not os.access(folder, os.W_OK):
        remove_empty(made)
        raise InputError(f"--out {out}: the folder {folder} is not writable")
    return made


class OutputFolder:
    """Stage files, then move them into ``path`` together (see the module docstring).

    The folder is checked before any work is done, so a bad ``--out`` fails at once (made to
    check it, and removed again if new); it is made again to stage the results. A folder (or
    parent) made here that ends up empty is removed, so an interrupted or failed command
    leaves no new empty folder; one that existed before or holds anything never is. With
    ``overwrite`` the earlier results are replaced as a whole: files of the earlier run that
    the new one does not write are removed, so nothing stale remains.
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
        remove_empty(writable_folder(self.path, self.path))

    def _earlier(self) -> list[str]:
        return sorted(p.name for p in self.path.iterdir() if not p.name.startswith("."))


    def __enter__(self) -> Path:
        self._made = writable_folder(self.path, self.path)
        try:
            self._stage = Path(tempfile.mkdtemp(prefix=".partial-", dir=self.path))
        except OSError as err:
            remove_empty(self._made)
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
            remove_empty(self._made)


TRAJECTORY_FORMATS = ("csv", "parquet")


def check_trajectory_format(fmt: str) -> None:
    """Fail at once, before any run, if trajectories cannot be written as ``fmt``."""
    if fmt not in TRAJECTORY_FORMATS:
        raise InputError(f"--format {fmt!r}: allowed: {', '.join(TRAJECTORY_FORMATS)}")
    if fmt == "parquet":
        parquet("--format parquet")


def write_trajectories(folder: Path, results: dict[str, Result], fmt: str = "csv") -> str:
    """The trajectories of :func:`trajectories_table` as ``trajectories.csv`` (10 significant
    digits) or ``trajectories.parquet`` (the same column names, float64 at full precision,
    byte-stream-split encoded and zstd compressed: about 40 % of the CSV's size); returns the
    file name."""
    cols, data = trajectories_table(results)
    if fmt == "parquet":
        name = "trajectories.parquet"
        write_parquet(folder / name, {c: data[:, j] for j, c in enumerate(cols)})
        return name
    np.savetxt(folder / "trajectories.csv", data, delimiter=",", header=",".join(cols),
               comments="", fmt="%.10g")
    return "trajectories.csv"


def log_names(results: dict[str, Result], fmt: str = "csv") -> dict[str, str]:
    """The rig-log file of each controller's run: ``log.<fmt>`` for a single run (``dtaas
    run``), ``log-<controller>.<fmt>`` for several (``dtaas compare``)."""
    return {c: f"log.{fmt}" if len(results) == 1 else f"log-{c}.{fmt}" for c in results}


def write_scenario_files(folder: Path, scenario: Scenario, results: dict[str, Result],
                         doc: dict, fmt: str = "csv", logs: bool = False) -> list[str]:
    """metrics.json, the trajectories (``fmt``: csv or parquet), with ``logs`` each run as a
    rig log (:func:`log_names`, docs/logs.md) and the figures of one scenario into
    ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "metrics.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n",
                                         encoding="utf-8")
    trajectories = write_trajectories(folder, results, fmt)
    inputs = describe_inputs(doc["provenance"])
    save(tracking_figure(results, inputs), folder / "tracking.png")
    save(command_figure(results, inputs), folder / "command.png")
    written = ["metrics.json", trajectories, "tracking.png", "command.png"]
    if scenario.frame == "platform":
        save(platform_figure(results, inputs), folder / "platform.png")
        written.append("platform.png")
    if scenario.disturbances:
        shown = results.get("asmc", next(iter(results.values())))
        save(disturbance_figure(shown, inputs), folder / "disturbance.png")
        written.append("disturbance.png")
    if logs:
        for c, name in log_names(results, fmt).items():
            write_log(folder / name, log_from_result(results[c]))
            written.append(name)
    return written


def paper_results() -> dict:
    """The paper's reported numbers (docs/model.md sec. 14), by scenario, cylinder and metric."""
    text = resources.files("dtaas").joinpath("data", "paper_results.toml").read_text("utf-8")
    return tomllib.loads(text)
