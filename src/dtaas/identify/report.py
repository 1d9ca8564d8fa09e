"""What ``dtaas identify`` writes: the ``--params`` file of the fitted plant and the fit
report with its figures (docs/identification.md sec. 3)."""

from __future__ import annotations

from pathlib import Path

from ..params import Params
from .fit import CONVERGED_RMS, LONGEST_WINDOW, PARAMETERS, Fit, noise_levels, parameter, prior_value
from .replay import comparison_figure, nrmse, nrmse_rows
from .shooting import windows


def _interval(e) -> str:
    return f"+/- {e.std_error:.4g} {e.unit} (1 standard error; 95 % interval " \
           f"{e.value - 1.96 * e.std_error:.6g} .. {e.value + 1.96 * e.std_error:.6g})"


def params_text(fit: Fit, prior: Params, command: str) -> str:
    """The fitted plant as a ``--params`` TOML file: fitted values under their tables with
    their standard errors as comments, the others at the prior value marked not fitted."""
    lines = ["# Plant parameters identified by dtaas identify (docs/identification.md).",
             f"# command: {command}",
             "# Fitted values carry their standard error (clustered by shooting window) and",
             "# 95 % interval; 'NOT FITTED' values are the prior's, kept because the logs",
             "# cannot determine them (the reason follows). Load with --params.", ""]
    if not fit.converged:
        lines[-1:-1] = ["#", "# " + "!" * 78,
                        *(f"# {line}" for line in _wrap(f"WARNING: {fit.warning()}.")),
                        "# " + "!" * 78]
    by_table: dict[str, list[str]] = {}
    for e in fit.estimates:
        table, key = e.name.split(".")
        if e.fitted:
            note = f"{e.unit}, {_interval(e)}"
            if key == "port_area":
                v, f = prior.valve, prior.fluid
                note += (f"; at the prior discharge_coefficient {v.discharge_coefficient:g} "
                         f"and density {f.density:g} kg/m^3 (the flow gain is their product)")
        else:
            note = f"{e.unit}, NOT FITTED (prior value): {e.reason}"
        by_table.setdefault(table, []).append(f"{key} = {e.value:.10g}   # {note}")
    if "supply.supply_pressure" in {e.name for e in fit.estimates if e.fitted}:
        by_table["supply"].append(
            f"relief_pressure = {fit.params.supply.relief_pressure:.10g}   # Pa, NOT FITTED: "
            f"kept at the prior's ratio to the supply pressure")
    for table in dict.fromkeys(p.table for p in PARAMETERS):
        if table in by_table:
            lines += [f"[{table}]", *by_table[table], ""]
    return "\n".join(lines)


def _wrap(text: str) -> list[str]:
    import textwrap
    return textwrap.wrap(text, 78)


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(r) + " |" for r in rows)]


def report_files(out: Path, names: list[str]) -> list[Path]:
    """The files written beside the fitted ``--params`` file ``out``: its report
    ``<stem>-report.md``, then ``<stem>-<log>.png`` per log name (``fit.toml``:
    ``fit-report.md``, ``fit-<log>.png``)."""
    figures = [f"{out.stem}-" + Path(name).with_suffix("").as_posix().strip("/.")
               .replace("/", "-") + ".png" for name in names]
    return [out.with_name(name) for name in [f"{out.stem}-report.md", *figures]]


def write_fit_report(out: Path, fit: Fit, prior: Params, logs, names: list[str],
                     command: str) -> list[str]:
    """Write the report and figures of :func:`report_files` beside the fitted ``--params``
    file ``out``, with a section per log named by ``names``; the file names."""
    from ..plotting import save
    report, *figures = report_files(out, names)
    rows = []
    for e in fit.estimates:
        p = parameter(e.name)
        base = prior_value(prior, p)
        start = f"{fit.start[e.name]:.6g}" if e.name in fit.start else "(prior)"
        if e.fitted:
            rel = f"{100 * e.std_error / abs(e.value):.3g} %" if e.value else "-"
            rows.append([f"`{e.name}`", e.unit, f"{base:.6g}", start, f"{e.value:.6g}",
                         f"{e.std_error:.3g}", rel,
                         "fitted" if fit.converged else "NOT CONVERGED"])
        else:
            rows.append([f"`{e.name}`", e.unit, f"{base:.6g}", start, f"{base:.6g} (prior)",
                         "-", "-", f"not identifiable: {e.reason}"])
    sx, sp = noise_levels(prior)
    warning = [f"**WARNING: {fit.warning()}.**", ""] if not fit.converged else []
    lines = [f"# Identification: {out.name}", "", *warning, f"Command: `{command}`", "",
             f"{len(logs)} log(s), {sum(len(lg.t) for lg in logs)} samples; shooting windows "
             f"of {fit.window:g} s at least (up to {LONGEST_WINDOW:g} s), each started from the "
             f"measured state; residuals weighted by the sensor noise ({sx * 1e6:.3g} um, "
             f"{sp / 1e3:.3g} kPa); {fit.evaluations} model runs, {fit.seconds:.1f} s.", "",
             "## Parameters", "",
             *_table(["parameter", "unit", "prior", "start", "fitted", "standard error",
                      "relative", "status"], rows), "",
             "Start: the fit's data-driven start value (static loads, steady speeds at held "
             "commands; docs/identification.md sec. 2), else the prior's.", "",
             "Standard errors from the Jacobian at the solution, clustered by shooting window "
             "(docs/identification.md sec. 3). The port area is fitted at the prior discharge "
             "coefficient and density: only the flow gain `Cd port_area sqrt(2/rho)` = "
             f"{fit.params.valve.flow_gain(fit.params.fluid):.6g} m^3/(s Pa^0.5) is determined.",
             "", "## Fit rounds", "", *(f"{i + 1}. {r}" for i, r in enumerate(fit.rounds)), "",
             "## Fit quality per channel", "",
             f"Residual RMS over all logs, in noise standard deviations (1.0: the model explains "
             f"everything but the sensor noise): position {fit.residual_rms['x']:.3g}, cap "
             f"pressure {fit.residual_rms['p1']:.3g}, rod pressure {fit.residual_rms['p2']:.3g}; all "
             f"{fit.rms:.3g} ({'converged' if fit.converged else 'NOT CONVERGED'}: at most "
             f"{CONVERGED_RMS:g}).",
             "", "NRMSE (RMSE over the range of the measured signal) per log:", ""]
    for log, name, sim, meas, png in zip(logs, names, fit.simulated, fit.measured, figures):
        lines += [f"### {name}", "", *_table(["cylinder", "position", "cap pressure",
                                              "rod pressure"], nrmse_rows(nrmse(sim, meas))),
                  ""]
        win = windows(log, fit.window, LONGEST_WINDOW, sx, sp)
        save(comparison_figure(log.t, sim, meas, win.start,
                               f"{name}: measured and fitted model (re-initialised at the grey "
                               f"lines)"), png)
        lines += [f"![{name}]({png.name})", ""]
    report.write_text("\n".join(lines), encoding="utf-8")
    return [report.name, *(png.name for png in figures)]

