"""``dtaas report``: every built-in scenario in one Markdown report, beside the paper."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from .control.gains import GainSet
from .errors import InputError
from .experiment import (CONTROLLERS, FAULT_MEANING, Inputs, OutputFolder, comparison_table,
                         fault_lines, gain_cell, improvement_percent, integrator_text,
                         metrics_document, note_lines, paper_results, ranking_holds,
                         run_controllers, value_cell, write_scenario_files)
from .metrics import PRIMARY_KEYS
from .params import Params
from .plant.layout import CYLINDERS
from .scenario import builtin_names, load_scenario

_LABELS = {"mean_abs_error_mm": "mean abs error [mm]", "max_abs_error_mm": "max abs error [mm]",
           "settling_time_s": "settling time [s]"}


def _paper_rows(name: str, doc: dict, paper: dict) -> tuple[list[str], set[str]]:
    """Rows 'metric | cylinder | paper PID/SMC/ASMC | here PID/SMC/ASMC | how much lower the
    ASMC's value is than the PID's [%], paper and here' for one scenario, and the keys of the
    notes they refer to."""
    rows, used = [], set()
    for cyl in CYLINDERS:
        for key, values in paper.get(name, {}).get(cyl, {}).items():
            ours = [doc["controllers"][c][cyl] for c in CONTROLLERS]
            cells = [value_cell(m, key, ".3g") for m in ours] + [gain_cell(ours[2], ours[0],
                                                                           key, ".0f")]
            used |= {why for _, why in cells if why}
            rows.append(f"| {_LABELS[key]} | {cyl} | {' / '.join(f'{v:g}' for v in values)} | "
                        f"{' / '.join(text for text, _ in cells[:3])} | "
                        f"{improvement_percent(values[2], values[0]):.0f} | {cells[3][0]} |")
    return rows, used


def _header(prov: dict) -> list[str]:
    """The report's first lines: what produced it (the provenance of its runs)."""
    params, sim = prov["params"], prov["simulation"]
    changed = ", ".join(f"`{table}.{key} = {value!r}`"
                        for table, values in params["overrides"].items()
                        for key, value in values.items())
    plant = ("the built-in truth model" + (f" with the parameter file `{params['path']}` "
                                           f"(SHA-256 `{params['sha256']}`)" if params["path"]
                                           else "")
             + (f", changed from nominal: {changed}" if changed else ", nominal"))
    design = prov["design_params"]
    if design["path"] is not None:
        plant += (f"; the controllers' design model: `{design['path']}` (SHA-256 "
                  f"`{design['sha256']}`)")
    gains = prov["gains"]
    source = "" if gains["path"] is None else f" from `{gains['path']}`"
    integrator = integrator_text(sim["integrator"], sim["rtol"], sim["substeps"])
    return [f"Produced by dtaas {prov['dtaas_version']}: gains `{gains['name']}`{source} "
            f"(SHA-256 `{gains['sha256']}`); plant: {plant}; integrator {integrator}, "
            f"sample time {sim['sample_time_s']:g} s; noise seed {prov['seed']}. "
            f"Each scenario's `metrics.json` records its own provenance (docs/outputs.md).", ""]


def write_report(out: Path, *, params: Params, gains: GainSet, design: Params | None = None,
                 controllers: tuple[str, ...] = CONTROLLERS, inputs: Inputs = Inputs(),
                 overwrite: bool = False, progress: Callable[[int, int], None] | None = None,
                 fmt: str = "csv") -> tuple[Path, list[str]]:
    """Run all built-in scenarios; write ``out/report.md`` and one folder per scenario.

    ``controllers`` must hold the paper's three (its tables compare them), and may add others.
    ``design`` is what the controllers believe (default: the plant ``params``); ``inputs``
    names the parameter files and gain set behind ``params``, ``design`` and ``gains``.
    ``progress(done, total)`` is called as each scenario's runs and files are done. Returns
    the report's path and a line per fault raised (see ``experiment.fault_lines``).
    """
    missing = [c for c in CONTROLLERS if c not in controllers]
    if missing:
        raise InputError(f"--controllers: the report compares with the paper, which needs "
                         f"{', '.join(CONTROLLERS)}; {missing[0]} is missing (others may be "
                         f"added)")
    folder = OutputFolder(out, overwrite)
    paper = paper_results()
    names = builtin_names()
    faults, sections, provenance = [], [], None
    with folder as stage:
        for done, name in enumerate(names, 1):
            sc = load_scenario(name, params)
            results = run_controllers(sc, controllers, params=params, gains=gains,
                                      design_params=design)
            doc = metrics_document(sc, results, dataclasses.replace(inputs, scenario=name))
            provenance = provenance or doc["provenance"]
            written = write_scenario_files(stage / sc.name, sc, results, doc, fmt)
            window = sc.paper_window()
            key = PRIMARY_KEYS[window.primary]
            holds = ("ranking ASMC < SMC < PID " + ", ".join(
                f"{cyl}: {'holds' if ranking_holds(doc, cyl) else 'does not hold'}"
                for cyl in CYLINDERS) if sc.ranked else "not ranked (the scenario checks "
                "saturation and anti-windup)")
            sections += [f"## {sc.name} ({sc.paper_figure})", "", sc.description, "",
                         f"Window `{window.name}` from {min(window.start):g} s to "
                         f"{window.stop:g} s; paper's metric `{key}`; {holds}.", "",
                         comparison_table(doc, markdown=True), ""]
            raised = fault_lines(doc)
            faults += [f"{sc.name}: {line}" for line in raised]
            if raised:
                sections += [f"**Faults raised** ({FAULT_MEANING}):", "",
                             *[f"- {line}" for line in raised], ""]
            rows, used = _paper_rows(sc.name, doc, paper)
            if rows:
                sections += ["Beside the paper (PID / SMC / ASMC):", "",
                             "| metric | cylinder | paper | here | paper: ASMC vs PID "
                             "[% lower] | here: ASMC vs PID [% lower] |",
                             "|---|---|---|---|---|---|", *rows,
                             "", *[f"- {n}" for n in note_lines(used)], ""]
            sections += [f"![{sc.name}]({sc.name}/{f})" for f in written
                         if f.endswith(".png")]
            sections.append("")
            if progress:
                progress(done, len(names))
        lines = ["# DTAAS controller comparison", "", *_header(provenance),
                 "Errors e = x - x_ref; metrics over the window of the paper's metric "
                 "(docs/scenarios.md).", "",
                 "The paper's absolute numbers come from its own rig and tuning; the claim "
                 "under test is the ranking ASMC < SMC < PID on the paper's metric.", "",
                 *sections]
        (stage / "report.md").write_text("\n".join(lines), encoding="utf-8")
    return out / "report.md", faults
