"""The ``dtaas`` command: thin wrappers over the library.

Bad input (files, parameters, folders) ends with a one-line message and exit code 2; a
``run``, ``compare`` or ``report`` in which a controller raised faults writes its results and
ends with exit code 3; an ``identify`` whose fit did not converge writes its files and ends
with exit code 4; a ``tune`` whose tuned gains miss a constraint ends with exit code 5
(nothing written, or with ``--allow-violations`` the gain file marked so; docs/outputs.md);
an ``export`` whose exported code does not compute what the reference law computes ends with
exit code 6 (nothing written); Ctrl-C ends any command with one line and exit code 130.
"""

from __future__ import annotations

import functools
import math
import sys
import time
import warnings
from pathlib import Path

import click

from ._numba_cache import loop_is_compiled
from .control.gains import load_gains
from .control.layout import KINDS
from .control.plugins import PluginError, compiled_update, resolve, resolve_all
from .batch import DRAWS
from .errors import InputError, SimulationError
from .experiment import (CONTROLLERS, FAULT_MEANING, Inputs, OutputFolder,
                         check_trajectory_format, comparison_table, describe_inputs,
                         fault_lines, integrator_text, log_names, metrics_document,
                         open_loop_table, remove_empty, run_controllers, writable_folder,
                         write_scenario_files)
from .params import Params, PlausibilityWarning, load_params
from .scenario import builtin_names, load_scenario


def _progress(message: str) -> None:
    click.echo(message, err=True)


_plant_and_gains = [
    click.option("--params", "params_file", type=click.Path(dir_okay=False, path_type=Path),
                 default=None, help="TOML file overriding plant parameters (docs/parameters.md)."),
    click.option("--gains", default="paper", show_default=True,
                 help="Gain set: 'paper', 'tuned' or a gain TOML file."),
]
_overwrite = click.option("--overwrite", is_flag=True,
                          help="Replace results already in the --out folder.")
_scheduler = click.option("--scheduler", envvar="DTAAS_SCHEDULER", default=None,
                          help="Address of a dask.distributed scheduler (tcp://host:port) to "
                               "run on [env DTAAS_SCHEDULER; default: the local cores]; the "
                               "results are the same.")
_controllers = click.option("--controllers", "controller_names", default=",".join(CONTROLLERS),
                            show_default=True,
                            help=f"Comma-separated controllers: {', '.join(KINDS)} (names "
                                 f"in any case) or plugins (dtaas controllers).")
_design = click.option("--design-params", "design_file",
                       type=click.Path(dir_okay=False, path_type=Path), default=None,
                       help="TOML file of what the controllers believe, e.g. identified "
                            "(docs/identification.md) [default: the --params plant].")
_format = click.option("--format", "fmt", type=click.Choice(("csv", "parquet")), default="csv",
                       show_default=True,
                       help="Trajectories file: CSV, or Parquet (needs dtaas[parquet]).")


def plant_options(f):
    """--params and --gains."""
    for option in reversed(_plant_and_gains):
        f = option(f)
    return f


def common_options(f):
    """--params, --gains and --overwrite (commands that write an --out folder)."""
    return plant_options(_overwrite(f))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="dtaas")
@click.pass_context
def cli(ctx: click.Context) -> None:
    """Simulate and control the drilling-tool attitude adjustment system (PID, SMC, ASMC)."""
    if ctx.invoked_subcommand not in ("scenarios", "export") and not loop_is_compiled():
        _progress("compiling the simulator once for this installation (20-30 s) ...")


@cli.command()
def scenarios() -> None:
    """List the built-in scenarios (the paper's, then the fault scenarios)."""
    for group in ("scenarios", "faults"):
        for name in builtin_names(group):
            sc = load_scenario(name)
            click.echo(f"{name:22s} {sc.paper_figure:22s} {sc.duration:5.1f} s  "
                       f"{sc.description}")


FAULTS_RAISED = 3   # exit code: the results are written, but a controller raised faults
INTERRUPTED = 130   # exit code: Ctrl-C (128 + SIGINT, as a shell reports it)


def _faults_exit_code(lines: list[str]) -> int:
    """Print the faults raised (``fault_lines``) and say so on stderr; the exit code."""
    if not lines:
        return 0
    click.echo("\n" + "\n".join(lines) + f"\n({FAULT_MEANING})")
    _progress(f"dtaas: controllers raised faults ({len(lines)} listed with the results); "
              f"exit code {FAULTS_RAISED}")
    return FAULTS_RAISED


def _compare(scenario: str, controllers, out, params_file, gains: str,
             overwrite: bool, fmt: str, design_file: Path | None = None,
             plant_file: Path | None = None, plant_map: Path | None = None) -> int:
    """Run ``controllers`` (None: the scenario file's, else the ASMC) on ``scenario`` and
    write the results into ``out``: a folder, or a function of the controllers run that
    gives the default one."""
    from .plant.fmu import fmu_plant
    check_trajectory_format(fmt)
    params = load_params(params_file)
    design = load_params(design_file) if design_file else None
    gain_set = load_gains(gains)
    sc = load_scenario(scenario, params)
    controllers = tuple(c or sc.controller or "asmc" for c in controllers)
    out = out(controllers) if callable(out) else out
    plant = fmu_plant(plant_file, plant_map, params, sc)   # a no-op context: built-in plant
    folder = OutputFolder(out, overwrite)
    with plant as fmu:
        results = run_controllers(sc, controllers, params=params, gains=gain_set,
                                  design_params=design, progress=_progress, plant=fmu)
    doc = metrics_document(sc, results, Inputs(scenario, params_file, gains, design_file,
                                               plant=fmu.files if fmu else None))
    with folder as stage:
        written = write_scenario_files(stage, sc, results, doc, fmt, logs=True)
    figure = f" ({sc.paper_figure})" if sc.paper_figure else ""
    inputs = describe_inputs(doc["provenance"])
    if sc.open_loop:                 # an experiment (dtaas experiment-plan): nothing tracked
        click.echo(f"\n{sc.name}{figure}, {inputs}: {len(sc.open_loop)} open-loop segments, "
                   f"the rods held closed loop by {', '.join(controllers)} around them\n")
        click.echo(open_loop_table(results))
    else:
        window = sc.paper_window()
        click.echo(f"\n{sc.name}{figure}, {inputs}, metrics over window '{window.name}' from "
                   f"{min(window.start):g} s to {window.stop:g} s\n")
        click.echo(comparison_table(doc))
    code = _faults_exit_code(fault_lines(doc))
    click.echo(f"\nwrote {', '.join(written)} to {out}")
    if sc.open_loop:
        logs = [str(out / name) for name in log_names(results, fmt).values()]
        click.echo(f"rig log{'s' if len(logs) > 1 else ''} for dtaas identify "
                   f"(docs/identification.md): {', '.join(logs)}")
    return code


def _fmu_plant_options(f):
    """--plant FILE.fmu and --plant-map MAP.toml (docs/fmu-plant.md)."""
    f = click.option("--plant-map", "plant_map", default=None,
                     type=click.Path(dir_okay=False, path_type=Path),
                     help="Map of the --plant FMU's variables [default: FILE.toml beside "
                          "FILE.fmu].")(f)
    return click.option("--plant", "plant_file", default=None,
                        type=click.Path(dir_okay=False, path_type=Path),
                        help="FMI 2.0 co-simulation FMU of the hydraulics to run instead of "
                             "the built-in plant (docs/fmu-plant.md).")(f)


@cli.command()
@click.argument("scenario")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder [default: results/SCENARIO].")
@_controllers
@_format
@_design
@_fmu_plant_options
@common_options
def compare(scenario: str, out: Path | None, controller_names: str, fmt: str, design_file,
            plant_file, plant_map, params_file, gains: str, overwrite: bool) -> int:
    """Run PID, SMC and ASMC (or --controllers) on SCENARIO (a built-in name or a scenario
    file).

    Exit code 3 if a controller raised faults (listed under the table; docs/outputs.md).
    """
    return _compare(scenario, _controller_list(controller_names),
                    out or Path("results") / Path(scenario).stem,
                    params_file, gains, overwrite, fmt, design_file, plant_file, plant_map)


@cli.command()
@click.argument("scenario")
@click.option("--controller", default=None,
              help="A built-in controller (in any case) or a plugin (dtaas controllers) "
                   "[default: the one the scenario file names, else asmc]")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder [default: results/SCENARIO-CONTROLLER].")
@_format
@_design
@_fmu_plant_options
@common_options
def run(scenario: str, controller: str, out: Path | None, fmt: str, design_file, plant_file,
        plant_map, params_file, gains: str, overwrite: bool) -> int:
    """Run one controller on SCENARIO (exit code 3 if it raised faults)."""
    controller = _controller_list(controller, option="--controller")[0] if controller else None
    return _compare(scenario, (controller,), out or (
        lambda run: Path("results") / f"{Path(scenario).stem}-{run[0]}"), params_file, gains,
        overwrite, fmt, design_file, plant_file, plant_map)


def _gain_line(name: str, value: str, unit: str, doc: str, bounds: str) -> str:
    """One declared gain in ``dtaas controllers``: value and unit, meaning, tuning bounds."""
    shown = value if unit in ("", "-") else f"{value} {unit}"
    return f"{'':16s}   {name} = {shown}: {doc or '-'}; {bounds}"


def _tuned(low: float, high: float, log: bool) -> str:
    """A tuning's search interval, as listed."""
    return f"in [{low:g}, {high:g}]{' (log)' if log else ''}"


def _plugin_gain_lines(spec) -> list[str]:
    """A plugin's declared gains: default, unit, doc and its declared bounds."""
    return [_gain_line(g.name, f"{g.default:g}", g.unit, g.doc,
                       f"tuned {_tuned(g.low, g.high, g.log)}" if g.tune
                       else f"fixed, allowed [{g.low:g}, {g.high:g}]") for g in spec.gains]


def _builtin_gain_lines(name: str) -> list[str]:
    """A built-in law's gains (dtaas.control.gains.SCHEMA): the paper set's value, unit and
    meaning, and the bounds ``dtaas tune`` searches (a tied pair: their sum's), else the
    values a gain file may give."""
    from .control.gains import SCHEMA
    from .tuning.setup import FIXED, SEARCH_SPACE, TIED
    searched = {}
    for key, low, high, log in SEARCH_SPACE[name]:
        for k in TIED.get(key, (key,)):
            searched[k] = (f"tuned as {' + '.join(TIED[key])} {_tuned(low, high, log)}, "
                           f"{' = '.join(TIED[key])}" if key in TIED
                           else f"tuned {_tuned(low, high, log)}")
    paper, lines = load_gains("paper").values[name], []
    for key, g in SCHEMA[name].items():
        held = f" at {FIXED[name][key]:g} by the tuning" if key in FIXED.get(name, {}) else ""
        interval = (f"{'[' if g.lo_closed else '('}{g.lo:g}, {g.hi:g}"
                    f"{']' if math.isfinite(g.hi) else ')'}")
        bounds = searched.get(key) or (f"fixed{held}, allowed true or false" if g.boolean
                                       else f"fixed{held}, allowed {interval}")
        value = str(paper[key]).lower() if g.boolean else f"{paper[key]:g}"
        lines.append(_gain_line(key, value, g.unit, g.doc, bounds))
    return lines


@cli.command()
@click.argument("refs", nargs=-1)
def controllers(refs: tuple[str, ...]) -> int:
    """List the controllers: the built-ins, the plugins installed (entry points of
    dtaas.controllers) and any REFS given (module:attribute or file.py:attribute), with their
    declared gains (a built-in's: the paper set's values and the tuning's bounds)."""
    from .control.plugins import available
    resolve_all(list(refs))
    rows = available()
    for name, spec, problem in rows:
        if spec is None:
            click.echo(f"{name:16s} BROKEN   {problem}")
            continue
        joint = "joint policy of both cylinders (update(observation)): " if spec.joint else ""
        click.echo(f"{name:16s} {spec.form:9s}{joint}{spec.summary}  [{spec.origin}]")
        for line in (_builtin_gain_lines(name) if spec.form == "built-in"
                     else _plugin_gain_lines(spec)):
            click.echo(line)
    return 1 if any(spec is None for _, spec, _ in rows) else 0


@cli.command()
@_controllers
@plant_options
def faults(controller_names: str, params_file, gains: str) -> int:
    """Run the built-in fault scenarios and print the table of outcomes.

    Exit code 1 if any run is neither "in spec" nor "fault detected and safe".
    """
    from .faults import judge, outcome_table
    names = _controller_list(controller_names)
    params = load_params(params_file)
    gain_set = load_gains(gains)
    outcomes = []
    for name in builtin_names("faults"):
        sc = load_scenario(name, params)
        for result in run_controllers(sc, names, params=params,
                                      gains=gain_set, progress=_progress).values():
            outcomes.append(judge(result))
    click.echo(f"\nfault scenarios, gains '{gain_set.name}', plant "
               f"{params_file or 'nominal'}, {_integrator(params)}\n")
    click.echo(outcome_table(outcomes))
    return 0 if all(o.acceptable for o in outcomes) else 1


class _RunCounter:
    """``progress(done, total)`` of a batch: a tqdm bar on a terminal, a line at every tenth
    of the runs otherwise. Used as a context: a batch that ends early (Ctrl-C) leaves its bar
    as drawn, not drawn again under the message that follows."""

    def __init__(self, unit: str) -> None:
        self.unit, self.bar, self.shown = unit, None, -1

    def __enter__(self) -> _RunCounter:
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.disable = True         # tqdm's close (at exit) no longer draws it

    def __call__(self, done: int, total: int) -> None:
        if sys.stderr.isatty():
            from tqdm import tqdm
            if self.bar is None:
                self.bar = tqdm(total=total, unit=self.unit, file=sys.stderr)
            self.bar.update(done - self.bar.n)
            if done == total:
                self.bar.close()
        elif 10 * done // total > self.shown:
            self.shown = 10 * done // total
            _progress(f"{done}/{total} {self.unit}")


def _integrator(params: Params) -> str:
    sim = params.simulation
    return integrator_text(sim.integrator, sim.rtol, sim.substeps)


@cli.command()
@click.argument("scenario")
@click.option("--runs", type=click.IntRange(1, 100_000), default=50, show_default=True,
              help="Number of perturbed plants.")
@click.option("--seed", type=click.IntRange(0, 2 ** 63 - 1), default=0, show_default=True,
              help="Seed of the plant draws and the sensor noise.")
@click.option("--workers", type=click.IntRange(1, 256), default=None,
              help="Worker processes [default: every core].")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder [default: results/robustness-SCENARIO].")
@click.option("--draw", type=click.Choice(tuple(DRAWS)), default="model", show_default=True,
              help="The ranges drawn: docs/model.md's, or heavier drill units on softer oil "
                   "and a weaker supply (heavy-soft).")
@_scheduler
@_controllers
@_design
@common_options
def robustness(scenario: str, runs: int, seed: int, draw: str, workers, out: Path | None,
               scheduler, controller_names: str, design_file, params_file, gains: str,
               overwrite: bool) -> None:
    """Monte Carlo study: PID, SMC and ASMC on the same plants drawn around the --params plant
    (ranges relative to it, dtaas.batch.DRAWS)."""
    import json

    from .experiment import study_provenance, text_table
    from .limit_cycle import RULE
    from .plotting import robustness_figure, save
    from .robustness import robustness_study, runs_table
    names = _controller_list(controller_names)
    base = load_params(params_file)
    gain_set = load_gains(gains)
    sc = load_scenario(scenario, base)
    out = out or Path("results") / f"robustness-{Path(scenario).stem}"
    folder = OutputFolder(out, overwrite)
    click.echo(f"{runs} plants x {len(names)} controllers on {sc.name}", err=True)
    with _RunCounter("runs") as counter:
        study = robustness_study(sc, names, runs=runs, seed=seed, gains=gain_set, base=base,
                                 design=load_params(design_file) if design_file else None,
                                 draw=draw, workers=workers, scheduler=scheduler,
                                 progress=counter)
    fmt = lambda v: "-" if v is None else f"{v:.4g}"  # noqa: E731
    rows = [[c, cyl, str(m["limit_cycles"])] + [fmt(m[k]) for k in (
             "median", "p90", "max", "median_all", "p90_all", "max_all")]
            + [str(m["without_value"]), f"{100 * m['best_share']:.0f} %"]
            for c, per in study["summary"].items() for cyl, m in per.items()]
    ranges = [[r["parameter"], r["kind"], f"{r['low']:.4g}", f"{r['high']:.4g}",
               f"{r['base']:.4g}", f"{r['from']:.4g} .. {r['to']:.4g}", r["unit"]]
              for r in study["ranges"]]
    plant = str(params_file) if params_file else "nominal"
    rule = (f"{RULE}; median, p90, max: over the healthy runs (no limit cycle on either rod); "
            f"'all': over every run")
    with folder as stage:
        cols, data = runs_table(study)
        (stage / "runs.csv").write_text("\n".join(",".join(map(str, r)) for r in [cols] + data)
                                        + "\n", encoding="utf-8")
        summary = {k: study[k] for k in ("scenario", "metric", "runs", "seed", "gains", "draw")}
        summary.update(base_plant=plant, design_model=str(design_file or plant), ranges=study["ranges"], limit_cycle_rule=rule,
                       summary=study["summary"], errors=study["errors"],
                       provenance=study_provenance(base, Inputs(scenario, params_file, gains,
                                                                design_file),
                                                   scenario=sc.name, gains=gain_set.name,
                                                   seed=seed))
        (stage / "summary.json").write_text(json.dumps(summary, indent=2) + "\n",
                                            encoding="utf-8")
        save(robustness_figure(study, plant), stage / "robustness.png")
    click.echo(f"\n{sc.name}: {study['metric']} over {runs} plants (seed {seed}, draw {draw}) "
               f"drawn around the base plant {plant}, design model {design_file or 'the base plant'}, "
               f"gains '{gain_set.name}', {_integrator(base)}\n")
    click.echo(text_table(["parameter", "kind", "low", "high", "base", "drawn", "unit"], ranges))
    click.echo("(scale: base x factor in [low, high]; offset: base + [low, high]; the relief "
               "pressure keeps its ratio to the supply)\n")
    click.echo(rule + "\n")
    click.echo(text_table(["controller", "cylinder", "limit cycles", "median", "p90", "max",
                           "median all", "p90 all", "max all", "no value",
                           "best on the same plant"], rows))
    if study["errors"]:
        click.echo(f"\n{len(study['errors'])} runs failed; first: {study['errors'][0]}")
    click.echo(f"\nwrote runs.csv, summary.json, robustness.png to {out}")


@cli.command()
@click.option("--out", type=click.Path(file_okay=False, path_type=Path),
              default=Path("results/report"), show_default=True)
@_controllers
@_format
@_design
@common_options
def report(out: Path, controller_names: str, fmt: str, design_file, params_file, gains: str,
           overwrite: bool) -> int:
    """All built-in scenarios in one Markdown report, beside the paper's numbers (exit code 3
    if a controller raised faults)."""
    from .report import write_report
    check_trajectory_format(fmt)
    names = tuple(_controller_list(controller_names))
    params = load_params(params_file)
    with _RunCounter("scenarios") as counter:
        path, faults = write_report(out, params=params, gains=load_gains(gains),
                                    design=load_params(design_file) if design_file else None,
                                    controllers=names,
                                    inputs=Inputs(params_file=params_file, gains=gains,
                                                  design_file=design_file),
                                    overwrite=overwrite, progress=counter, fmt=fmt)
    click.echo(f"wrote {path}")
    return _faults_exit_code(faults)


def _command_line(*words: str) -> str:
    """The command that regenerates a file, for its header: the words given, empty ones
    (options not used) left out."""
    return " ".join(w for w in words if w)


def _check_out_file(out: Path, overwrite: bool, *beside: Path) -> list[Path]:
    """An ``--out`` file (and the files written ``beside`` it) may be written: none exists
    unless ``overwrite``, none is a folder, and its folder is writable (created if missing,
    as ``run`` creates its ``--out`` folder). Returns the folders made, to remove if nothing
    gets written (:func:`dtaas.experiment.remove_empty`)."""
    for target in (out, *beside):
        what = "" if target == out else f" {target}"
        if target.is_dir():
            raise InputError(f"--out {out}:{what} is a folder; give a file name")
        if target.exists() and not overwrite:
            raise InputError(f"--out {out}:{what} exists; choose another file or pass "
                             f"--overwrite")
    return writable_folder(out.parent, out)


def _controller_list(text: str, built_in_only: str | None = None,
                     option: str = "--controllers") -> list[str]:
    """``--controllers`` as a list of names: comma-separated built-in names, plugin names
    (entry points) or plugin references (``module:attribute``, ``file.py:attribute``), each
    resolved (:func:`dtaas.control.plugins.resolve`) and named once. ``built_in_only``: the
    command that linearises the laws (no Python plugin), for the message; ``option``: the
    option the text came from."""
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise InputError(f"{option} {text!r}: no controller; allowed: "
                         f"{', '.join(KINDS)} or a plugin (dtaas controllers)")
    try:
        specs = resolve_all(names)
        for spec in specs:
            if spec.form == "compiled":
                compiled_update(spec)          # a law numba cannot compile fails here
    except PluginError as err:
        raise PluginError(f"{option} {text!r}: {err}") from None
    python = [s.name for s in specs if s.form == "python"]
    if built_in_only and python:
        raise InputError(f"{option} {text!r}: {python[0]!r} is a Python plugin; "
                         f"{built_in_only} linearises the law, which needs a built-in or a "
                         f"compiled one")
    return [s.name for s in specs]


class _TuningProgress:
    """A progress bar per controller on a terminal (tqdm), one line per generation
    otherwise; remembers how far the tuning got (``where``: "before the first generation",
    then "at pid generation 3/59")."""

    def __init__(self) -> None:
        self.where = "before the first generation"
        self.bar = None
        self.tty = sys.stderr.isatty()

    def generation(self, controller: str, gen: int, total: int, cost: float) -> None:
        self.where = f"at {controller} generation {gen}/{total}"
        if not self.tty:
            return
        from tqdm import tqdm
        if self.bar is None or self.bar.desc != controller:
            self.close()
            self.bar = tqdm(total=total, desc=controller, unit="gen", file=sys.stderr)
        self.bar.set_postfix_str(f"cost {cost:.4f}")
        self.bar.update(gen - self.bar.n)

    def line(self, text: str) -> None:
        """A progress line of the tuner; on a terminal the bar shows the generations."""
        if self.tty and " generation " in text:
            return
        self.close()
        _progress(text)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


CONSTRAINTS_NOT_MET = 5   # exit code: a tuned controller's gains miss a constraint; nothing
                          # written (with --allow-violations: the gain file, marked so)


@cli.command()
@click.option("--controllers", default=",".join(KINDS), show_default=True,
              help="Comma-separated controllers to tune (the others keep the paper gains).")
@click.option("--budget", type=click.IntRange(24, 10 ** 7), default=1440, show_default=True,
              help="Cost evaluations per controller, spent in whole generations of the "
                   "population (24): rounded down to a multiple of it.")
@click.option("--seed", type=click.IntRange(0, 2 ** 32 - 1), default=1, show_default=True)
@click.option("--workers", type=click.IntRange(1, 256), default=None,
              help="Worker processes [default: every core]; the result does not depend on it.")
@_design
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Gain file to write.")
@_scheduler
@_plant_and_gains[0]
@click.option("--overwrite", is_flag=True, help="Replace the --out file if it exists.")
@click.option("--allow-violations", is_flag=True,
              help="Write the gain file even if a tuned controller misses a constraint, "
                   "marked so (dtaas export then refuses it without --accept-violations).")
def tune(controllers: str, budget: int, seed: int, workers, design_file, out: Path, scheduler,
         params_file, overwrite: bool, allow_violations: bool) -> int:
    """Tune the controllers by one method, budget and constraints (docs/tuning.md) and write
    a gain file; the controllers not tuned keep the paper gains. Ctrl-C stops it and writes
    nothing. Exit code 5 if a tuned controller misses a constraint: nothing written (with
    --allow-violations: the file, marked so)."""
    import os

    from .tuning import (ConstraintsNotMet, constraints_not_met, evaluations, setup,
                         tune_all, violation_text, write_tuned_set)
    names = _controller_list(controllers)
    made = _check_out_file(out, overwrite)
    plant = load_params(params_file)
    design = load_params(design_file) if design_file else None
    command = _command_line("dtaas tune", f"--controllers {','.join(names)}" if names != list(
        KINDS) else "", f"--budget {budget} --seed {seed}",
        f"--params {params_file}" if params_file else "",
        f"--design-params {design_file}" if design_file else "", f"--out {out} --overwrite",
        "--allow-violations" if allow_violations else "")
    if evaluations(budget) != budget:
        _progress(f"dtaas: --budget {budget} is spent in whole generations of "
                  f"{setup.POPULATION}: {evaluations(budget)} cost evaluations per controller")
    progress = _TuningProgress()
    t0 = time.monotonic()
    try:
        values = tune_all(budget, seed, progress.line, workers or os.cpu_count() or 1,
                          tuple(names), params=plant, design=design,
                          on_generation=progress.generation, scheduler=scheduler)
        write_tuned_set(out, values, budget=budget, seed=seed, command=command, params=plant,
                        design=design, overwrite=overwrite, tuned=tuple(names),
                        allow_violations=allow_violations)
    except KeyboardInterrupt:
        progress.close()
        remove_empty(made)
        click.echo(f"dtaas: tuning interrupted {progress.where}, after "
                   f"{time.monotonic() - t0:.0f} s; nothing written to {out}", err=True)
        return INTERRUPTED
    except ConstraintsNotMet as err:
        progress.close()
        remove_empty(made)
        _progress(f"dtaas: error: the tuned gains miss constraints: "
                  f"{violation_text(err.violated, 4)}; nothing written to {out}; allowed: gains "
                  f"that meet every constraint (try a larger --budget), or --allow-violations "
                  f"to write them marked so; exit code {CONSTRAINTS_NOT_MET}")
        return CONSTRAINTS_NOT_MET
    progress.close()
    click.echo(f"wrote {out} ({time.monotonic() - t0:.0f} s)")
    marked = constraints_not_met(out)
    if not marked:
        return 0
    _progress(f"dtaas: warning: the tuned gains in {out} miss constraints: "
              f"{violation_text(marked, 4)}; marked so in its header and method (dtaas export "
              f"refuses them without --accept-violations); exit code {CONSTRAINTS_NOT_MET}")
    return CONSTRAINTS_NOT_MET


@cli.command()
@click.option("--controllers", default=",".join(CONTROLLERS), show_default=True,
              help="Comma-separated controllers.")
@_design
@click.option("--out", type=click.Path(file_okay=False, path_type=Path),
              default=Path("results/margins"), show_default=True)
@common_options
def margins(controllers: str, design_file, out: Path, params_file, gains: str,
            overwrite: bool) -> None:
    """Stability margins of each controller's loops on the linearised truth model, per
    operating point (the tuning's constraints; docs/tuning.md sec. 2), with Bode and Nyquist
    figures."""
    import json

    from .experiment import study_provenance, user_file
    from .margins import bode_figure, drawn_loops, margin_rows, margins_table, nyquist_figure
    from .plotting import save
    from .tuning import GM_MIN_DB, PM_MIN_DEG
    names = _controller_list(controllers, "margins")
    plant = load_params(params_file)
    design = load_params(design_file) if design_file else None
    gain_set = load_gains(gains)
    folder = OutputFolder(out, overwrite)
    described = (f"gains '{gain_set.name}', plant {params_file or 'nominal'}, design model "
                 f"{design_file or 'the plant'}")
    doc = {"provenance": study_provenance(plant, Inputs(None, params_file, gains), scenario=None,
                                          gains=gain_set.name, seed=None),
           "gains": gain_set.name, "plant": str(params_file or "nominal"),
           "design": str(design_file or "the plant"),
           "design_sha256": user_file(design_file, "parameter")["sha256"] if design_file
           else None,
           "constraints": {"phase_margin_deg": PM_MIN_DEG, "gain_margin_db": GM_MIN_DB},
           "controllers": {}}
    with folder as stage:
        for c in names:
            _progress(f"linearising the {c.upper()} loops ...")
            values = gain_set.values.get(c) or resolve(c).defaults()
            rows = margin_rows(c, values, plant, design)
            doc["controllers"][c] = rows
            click.echo(f"\n{c.upper()}, {described}\n")
            click.echo(margins_table(rows))
            loops, title = drawn_loops(c, values, plant, design), f" ({described})"
            save(bode_figure(c, loops, title), stage / f"bode-{c}.png")
            save(nyquist_figure(c, loops, title), stage / f"nyquist-{c}.png")
        (stage / "margins.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    click.echo(f"\n(PM >= {PM_MIN_DEG:g} deg at the first crossover, GM >= {GM_MIN_DB:g} dB at "
               f"every phase crossover, worst over the reaching terms' slopes and the dead-zone "
               f"composite's gains; docs/tuning.md sec. 2)")
    click.echo(f"wrote margins.json, bode-*.png, nyquist-*.png to {out}")


@cli.command(name="export")
@click.argument("target", type=click.Choice(("plc", "c", "fmu")))
@click.option("--controller", type=click.Choice(tuple(KINDS), case_sensitive=False),
              required=True,
              help="The controller of one cylinder (the rig runs two instances; any case).")
@click.option("--dialect", type=click.Choice(("iec", "scl")), default="iec", show_default=True,
              help="plc only: IEC 61131-3 ST (CODESYS, TwinCAT) or a TIA Portal external "
                   "source.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Folder to write into.")
@click.option("--accept-violations", is_flag=True,
              help="Export gains that dtaas tune --allow-violations marked as missing the "
                   "tuning's constraints (with a warning) instead of refusing them.")
@click.option("--cpu", type=click.Choice(("1511", "1513", "1515", "1516")), default=None,
              help="S7-1500 CPU the worst-case update is priced on (docs/deployment.md sec. "
                   "3) [default: 1511 for plc; c and fmu are priced only when it is given].")
@click.option("--cycle-share", type=click.FloatRange(0.0, 100.0, min_open=True), default=50.0,
              show_default=True,
              help="Percent of the task's cycle (the sample time) that the two cylinders' "
                   "worst-case updates together may take; more is refused.")
@click.option("--over-budget", is_flag=True,
              help="Write an export over the --cycle-share anyway (with a warning).")
@click.option("--no-verify", is_flag=True,
              help="Write without running the exported code against the reference law "
                   "(the files then say they are not verified).")
@_design
@common_options
def export(target: str, controller: str, dialect: str, out: Path, accept_violations: bool,
           cpu: str | None, cycle_share: float, over_budget: bool, no_verify: bool,
           design_file, params_file, gains: str, overwrite: bool) -> int:
    """Export a controller for the rig: PLC code (.st / .scl, a calling example and a test
    bench), C99 (.h/.c) or an FMI 2.0 co-simulation FMU; the design model is --design-params
    (e.g. identified rig values), else --params; --gains the gains (docs/deployment.md).
    Before writing, the exported code runs against the reference law on a recorded sequence
    with these gains and design model (exit code 6 if it differs, nothing written), and the
    worst case is priced on an S7-1500 (refused over --cycle-share without --over-budget).
    Gains marked as missing the tuning's constraints are refused without
    --accept-violations."""
    from .export import VerificationError, check_gain_file, write_checked
    design_file = design_file or params_file
    design = load_params(design_file)
    gain_set = load_gains(gains)
    check_gain_file(gains, controller, accept_violations)
    folder = OutputFolder(out, overwrite)      # a new folder left empty is removed again
    if target == "fmu":
        _progress("building the FMU (CMake and the C compiler) ...")
    try:
        with folder as stage:
            done = write_checked(target, controller, gain_set, design, stage, dialect,
                                 design=str(design_file or "nominal"), verify=not no_verify,
                                 cpu=cpu, cycle_share=cycle_share / 100.0,
                                 over_budget=over_budget, progress=_progress)
    except VerificationError as err:
        click.echo(f"dtaas: error: {err}; exit code {EXPORT_NOT_VERIFIED}", err=True)
        return EXPORT_NOT_VERIFIED
    if done.price is not None:
        click.echo(f"priced: {done.price.text()}")
    click.echo(f"verified: {done.verified}" if done.verified else
               "not verified (--no-verify): the files say so")
    if done.bench is not None:
        b = done.bench
        click.echo(f"test bench: {controller}-testbench{'.st' if dialect == 'iec' else '.scl'} "
                   f"run by st_runner: {b['samples_run']} samples, largest command difference "
                   f"{b['max_command_difference']:g} V, {b['fault_mismatches']} fault and "
                   f"{b['node_mismatches']} node mismatches")
    names = ", ".join(p.name for p in done.files)
    click.echo(f"wrote {names} to {out} ({controller.upper()}, gains '{gain_set.name}', "
               f"design model {design_file or 'nominal'})")
    return 0


EXPORT_NOT_VERIFIED = 6   # exit code: an exported form differs from the reference law (a
#                           defect of dtaas, not of the input); nothing written


@cli.command(name="experiment-plan")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Folder for the plan's scenario files and command CSVs.")
@click.option("--check-plants", type=click.IntRange(0, 1000), default=20, show_default=True,
              help="Plants drawn around --params (docs/model.md sec. 13) the plan is run on "
                   "to check the strokes (0: nominal only).")
@_plant_and_gains[0]
@_overwrite
def experiment_plan(out: Path, check_plants: int, params_file, overwrite: bool) -> None:
    """Write the identification experiments (docs/identification.md): scenario files that
    `dtaas run FILE` plays as they are, and the same commands as CSVs for a PLC; each is
    run on the --params plant and on drawn plants to check that the rods stay in stroke."""
    from .experiment import text_table
    from .identify.plan import (command_csv, experiments, scenario_text, stroke_check,
                                validation_experiment)
    from .robustness import draw_plants
    prior = load_params(params_file)
    folder = OutputFolder(out, overwrite)
    exps = experiments(prior) + [validation_experiment(prior)]
    with folder as stage:
        files = []
        for e in exps:
            (stage / f"{e.name}.toml").write_text(scenario_text(e), encoding="utf-8")
            (stage / f"{e.name}-commands.csv").write_text(
                command_csv(e, prior.simulation.sample_time), encoding="utf-8")
            files.append(stage / f"{e.name}.toml")
        plants = [prior] + draw_plants(prior, check_plants, 0)
        _progress(f"running {len(files)} plan files on {len(plants)} plants ...")
        with _RunCounter("runs") as counter:
            rows = stroke_check(files, plants, counter)
    click.echo(text_table(["file", "duration [s]", "lowest rod [m]", "highest rod [m]",
                           "plants with a segment ended early"],
                          [[r["file"], f"{e.duration:g}", f"{r['lowest']:.3f}",
                            f"{r['highest']:.3f}", f"{r['ended_early']}/{len(plants)}"]
                           for r, e in zip(rows, exps)]))
    click.echo(f"(stroke 0 .. {prior.cylinder.stroke:g} m; a segment ends early where its "
               f"safe stroke is left, and the hold controller takes the rod back)")
    click.echo(f"wrote {len(exps)} scenario files and their -commands.csv to {out}; "
               f"'validation' is a log to hold back from the fit")


def _read_logs(paths, params: Params) -> list:
    """The logs at ``paths``, read and checked for identify and replay on the model
    ``params`` (:func:`dtaas.identify.checks.check_logs`)."""
    from .identify.checks import check_logs
    from .logs import read_log
    logs = [read_log(p) for p in paths]
    check_logs(logs, params)
    return logs


FIT_NOT_CONVERGED = 4   # exit code: the --out file and its report written, but the fit did
                        # not converge (residuals far above the sensor noise): not to be used


@cli.command()
@click.argument("logs", nargs=-1, required=True,
                type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Parameter file to write (its folder is created if missing); FILE.toml's "
                   "report FILE-report.md and figures FILE-<log>.png go beside it.")
@click.option("--params", "params_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Prior plant: the start of the fit and the values not fitted.")
@click.option("--overwrite", is_flag=True,
              help="Replace the --out file, its report and figures if they exist.")
def identify(logs, out: Path, params_file, overwrite: bool) -> int:
    """Fit the plant parameters to rig logs (docs/identification.md) and write them as a
    --params file with their standard errors, plus a report with figures (fit.toml:
    fit-report.md). Exit code 4: written, but the fit did not converge (its residuals stay
    far above the sensor noise)."""
    from .identify.fit import identify as fit_logs
    from .identify.report import params_text, report_files, write_fit_report
    prior = load_params(params_file)
    rigs = _read_logs(logs, prior)
    names = [p.name for p in logs]            # logs/<run>/log.csv: name them by their folder
    if len(set(names)) < len(names):
        names = [f"{p.parent.name}/{p.name}" for p in logs]
    if len(set(names)) < len(names):
        names = [p.as_posix() for p in logs]
    _check_out_file(out, overwrite, *report_files(out, names))
    command = _command_line("dtaas identify", *map(str, logs),
                            f"--params {params_file}" if params_file else "", f"--out {out}")
    fit = fit_logs(rigs, prior, progress=_progress)
    out.write_text(params_text(fit, prior, command), encoding="utf-8")
    written = write_fit_report(out, fit, prior, rigs, names, command)
    load_params(out)
    for e in fit.estimates:
        shown = f"{e.value:.6g} +/- {e.std_error:.2g} {e.unit}" if e.fitted else \
            f"not identifiable ({e.reason}); prior {e.value:.6g} {e.unit} kept"
        click.echo(f"{e.name:28s} {shown}")
    click.echo(f"wrote {out}, {', '.join(written)} to {out.parent} ({fit.seconds:.0f} s)")
    if fit.converged:
        return 0
    banner = "!" * 78
    click.echo(f"\n{banner}\nWARNING: {fit.warning()}.\n{banner}")
    _progress(f"dtaas: the fit did not converge (residual RMS {fit.rms:.3g} noise levels); "
              f"{out} is written but not to be used; exit code {FIT_NOT_CONVERGED}")
    return FIT_NOT_CONVERGED


@cli.command()
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder.")
@click.option("--interval", type=click.FloatRange(0.1, 1e6), default=2.0, show_default=True,
              help="Re-initialise the model from the measured state at the first steady state "
                   "after every this many seconds [s].")
@_plant_and_gains[0]
@_overwrite
def replay(log: Path, out: Path, interval: float, params_file, overwrite: bool) -> None:
    """Drive the model (--params, e.g. an identified file) with a log's commands: NRMSE per
    channel and figures of measured against simulated signals (docs/identification.md)."""
    import json

    from .experiment import text_table
    from .identify.replay import comparison_figure, nrmse_rows, replay as run_replay
    from .plotting import save
    params = load_params(params_file)
    rig = _read_logs([log], params)[0]
    folder = OutputFolder(out, overwrite)
    rp = run_replay(rig, params, interval)
    how = (f"the model ({params_file or 'nominal'}) driven by the logged commands, "
           f"re-initialised from the measured state {len(rp.windows.start)} times (at the first "
           f"steady state after every {interval:g} s); NRMSE = RMSE / range of the measured "
           f"signal")
    with folder as stage:
        (stage / "replay.json").write_text(json.dumps(
            {"log": str(log), "params": str(params_file or "nominal"), "interval_s": interval,
             "reinitialised_at_s": [float(rig.t[s]) for s in rp.windows.start],
             "nrmse": rp.nrmse, "method": how}, indent=2) + "\n", encoding="utf-8")
        save(comparison_figure(rig.t, rp.simulated, rp.measured, rp.windows.start,
                               f"{log.name}: {params_file or 'nominal'} model replayed"),
             stage / "replay.png")
    click.echo(how + "\n")
    click.echo(text_table(["cylinder", "position", "cap pressure", "rod pressure"],
                          nrmse_rows(rp.nrmse)))
    click.echo(f"wrote replay.json, replay.png to {out}")


def _warnings_as_lines(entry):
    """Run ``entry`` with dtaas's warnings (:class:`PlausibilityWarning`) shown as one line
    ``dtaas: warning: ...`` on stderr; other warnings as before."""
    @functools.wraps(entry)
    def run(*args, **kwargs):
        with warnings.catch_warnings():
            previous = warnings.showwarning

            def show(message, category, *rest, **kw):
                if issubclass(category, PlausibilityWarning):
                    click.echo(f"dtaas: warning: {message}", err=True)
                else:
                    previous(message, category, *rest, **kw)
            warnings.showwarning = show
            return entry(*args, **kwargs)
    return run


@_warnings_as_lines
def main(argv: list[str] | None = None) -> int:
    """Entry point: bad input -> one line on stderr and exit code 2; a run that cannot go on
    (a plant that cannot be integrated) -> one line and exit code 1; Ctrl-C -> one line and
    exit code 130."""
    try:
        code = cli.main(args=argv, prog_name="dtaas", standalone_mode=False)
    except InputError as err:
        click.echo(f"dtaas: error: {err}", err=True)
        return 2
    except SimulationError as err:
        click.echo(f"dtaas: error: {err}", err=True)
        return 1
    except click.exceptions.Abort:           # Ctrl-C: click has ended the terminal's line
        click.echo("dtaas: interrupted", err=True)
        return INTERRUPTED
    except click.ClickException as err:      # a bad option or argument: one line too
        command = f" {err.ctx.command_path.removeprefix('dtaas').strip()}" if getattr(
            err, "ctx", None) else ""
        click.echo(f"dtaas{command}: error: {err.format_message()}".replace(" :", ":"),
                   err=True)
        return 2
    return code if isinstance(code, int) else 0


if __name__ == "__main__":
    sys.exit(main())
