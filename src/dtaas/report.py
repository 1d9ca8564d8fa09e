"""``dtaas report``: every built-in scenario in one Markdown report, beside the paper."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from .control.gains import GainSet
from .experiment import (CONTROLLERS, OutputFolder, comparison_table, improvement_percent,
                         metrics_document, paper_results, ranking_holds, run_controllers,
                         write_scenario_files)
from .metrics import PRIMARY_KEYS
from .params import Params
from .plant.layout import CYLINDERS
from .scenario import builtin_names, load_scenario

_LABELS = {"mean_abs_error_mm": "mean abs error [mm]", "max_abs_error_mm": "max abs error [mm]",
           "settling_time_s": "settling time [s]"}


def _paper_rows(name: str, doc: dict, paper: dict) -> list[str]:
    """Rows 'metric | cylinder | paper PID/SMC/ASMC | here PID/SMC/ASMC' for one scenario."""
    rows = []
    for cyl in CYLINDERS:
        for key, values in paper.get(name, {}).get(cyl, {}).items():
            ours = [doc["controllers"][c][cyl][key] for c in CONTROLLERS]
            here = " / ".join("not settled" if v is None else f"{v:.3g}" for v in ours)
            paper_gain = improvement_percent(values[2], values[0])
            our_gain = improvement_percent(ours[2], ours[0])
            rows.append(f"| {_LABELS[key]} | {cyl} | {' / '.join(f'{v:g}' for v in values)} | "
                        f"{here} | {paper_gain:.0f} % | "
                        f"{'-' if our_gain is None else f'{our_gain:.0f} %'} |")
    return rows


def write_report(out: Path, *, params: Params, gains: GainSet, overwrite: bool = False,
                 progress: Callable[[str], None] | None = None) -> Path:
    """Run all built-in scenarios; write ``out/report.md`` and one folder per scenario."""
    folder = OutputFolder(out, overwrite)
    paper = paper_results()
    runs = []
    for name in builtin_names():
        sc = load_scenario(name, params)
        results = run_controllers(sc, CONTROLLERS, params=params, gains=gains,
                                  progress=progress)
        runs.append((sc, results, metrics_document(sc, results)))
    lines = ["# DTAAS controller comparison", "",
             f"Gains: `{gains.name}`. Plant: built-in truth model"
             f"{'' if params == Params() else ' with user parameters'}. Errors e = x - x_ref; "
             "metrics over the window of the paper's metric (docs/scenarios.md).", "",
             "The paper's absolute numbers come from its own rig and tuning; the claim under "
             "test is the ranking ASMC < SMC < PID on the paper's metric.", ""]
    with folder as stage:
        for sc, results, doc in runs:
            written = write_scenario_files(stage / sc.name, sc, results, doc)
            window = sc.paper_window()
            key = PRIMARY_KEYS[window.primary]
            holds = ("ranking ASMC < SMC < PID " + ", ".join(
                f"{cyl}: {'holds' if ranking_holds(doc, cyl) else 'does not hold'}"
                for cyl in CYLINDERS) if sc.ranked else "not ranked (the scenario checks "
                "saturation and anti-windup)")
            lines += [f"## {sc.name} ({sc.paper_figure})", "", sc.description, "",
                      f"Window `{window.name}` from {min(window.start):g} s to {window.stop:g} s;"
                      f" paper's metric `{key}`; {holds}.", "",
                      comparison_table(doc, markdown=True), ""]
            rows = _paper_rows(sc.name, doc, paper)
            if rows:
                lines += ["Beside the paper (PID / SMC / ASMC; improvement of ASMC over PID):",
                          "", "| metric | cylinder | paper | here | paper gain | gain here |",
                          "|---|---|---|---|---|---|", *rows, ""]
            lines += [f"![{sc.name}]({sc.name}/{f})" for f in written if f.endswith(".png")]
            lines.append("")
        (stage / "report.md").write_text("\n".join(lines), encoding="utf-8")
    return out / "report.md"
