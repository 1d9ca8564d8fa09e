"""The minor items of a commissioning review (issue 21): the built-ins' gains listed, names in
any case, five-controller tables within 120 columns, what an open-loop run prints, Ctrl-C in
one line without worker lines or a new empty folder, and plan CSVs of numbers only."""

from __future__ import annotations

import gc
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from dtaas import Params, cli, load_gains, load_scenario
from dtaas import robustness as R
from dtaas import tuning as T
from dtaas.cli import _controller_list, main
from dtaas.control.gains import SCHEMA
from dtaas.control.layout import KINDS
from dtaas.control.plugins import BUILTINS, PluginError, resolve
from dtaas.experiment import OutputFolder, comparison_table, metrics_document, run_controllers
from dtaas.identify.plan import (command_csv, command_table, experiments, scenario_text,
                                 segment_outcomes, validation_experiment)
from dtaas.scenario import builtin_names
from dtaas.simulate import simulate
from dtaas.tuning.setup import SEARCH_SPACE, TIED

PRESSURE_PID = Path(__file__).parents[1] / "examples" / "plugins" / "pressure_pid.py"
FIVE = ("pid", "smc", "asmc", "adrc", "arc")
INDENT = " " * 19                     # a gain line of `dtaas controllers`


def _err_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines()
            if not line.startswith("compiling the simulator")]


# --- 1. `dtaas controllers` lists the built-ins' gains ---------------------------------------

def _blocks(listing: str) -> dict[str, list[str]]:
    """The gain lines of each controller of a `dtaas controllers` listing."""
    blocks: dict[str, list[str]] = {}
    name = ""
    for line in listing.splitlines():
        if line.startswith(INDENT):
            blocks[name].append(line[len(INDENT):])
        else:
            name = line.split()[0]
            blocks[name] = []
    return blocks


def test_controllers_lists_each_builtins_gains_with_units_and_tuning_bounds(capsys):
    assert main(["controllers", f"{PRESSURE_PID}:LAW"]) == 0
    blocks = _blocks(capsys.readouterr().out)
    for name in KINDS:
        keys = [line.split(" = ")[0] for line in blocks[name]]
        assert keys == list(SCHEMA[name]), name            # every declared gain, in order
        lines = dict(zip(keys, blocks[name]))
        for key, low, high, log in SEARCH_SPACE[name]:
            for k in TIED.get(key, (key,)):
                assert f"[{low:g}, {high:g}]{' (log)' if log else ''}" in lines[k], (name, k)
        searched = {k for key, *_ in SEARCH_SPACE[name] for k in TIED.get(key, (key,))}
        assert all(("; tuned " in line) == (k in searched) and
                   ("; tuned " in line or "; fixed" in line) for k, line in lines.items())
    pid, smc, asmc = ({line.split(" = ")[0]: line for line in blocks[c]}
                      for c in ("pid", "smc", "asmc"))
    assert pid["kp"] == "kp = 0.19 V/mm: proportional gain; tuned in [0.02, 20] (log)"
    assert smc["k2"] == ("k2 = 5 1/s: reaching-law gain; tuned as k2 + k3 in [0.5, 300] "
                         "(log), k2 = k3")
    assert smc["damping_gain"].endswith("; fixed at 0.15 by the tuning, allowed [0, inf)")
    assert asmc["alpha"] == "alpha = 0.6: exponent of the switching term; fixed, allowed (0, 1]"
    assert asmc["observer"] == ("observer = true: use the RBF observer; fixed, allowed true "
                                "or false")
    # a plugin's declared gains, printed by the same line as before
    assert blocks["pressure-pid"][0] == ("kp = 0.19 V/mm: proportional gain; tuned in "
                                         "[0.02, 20] (log)")
    assert blocks["pressure-pid"][3] == ("derivative_filter = 0.01 s: time constant of the "
                                         "derivative filter; fixed, allowed [0.001, 0.1]")


# --- 2. names in any case, references as given -----------------------------------------------

def test_builtin_names_are_taken_in_any_case():
    assert _controller_list("SMC, Asmc,pid") == ["smc", "asmc", "pid"]
    assert resolve(" ADRC ") is BUILTINS["adrc"]
    assert _controller_list("ARC", option="--controller") == ["arc"]


def test_a_reference_keeps_its_case():
    assert resolve(f"{PRESSURE_PID}:LAW").name == "pressure-pid"
    with pytest.raises(PluginError, match="has no attribute 'law'"):
        resolve(f"{PRESSURE_PID}:law")
    upper = PRESSURE_PID.with_name("Pressure_PID.py")
    with pytest.raises(PluginError, match=f"no file {upper}"):
        resolve(f"{upper}:LAW")


def test_run_and_compare_take_upper_case_names(tmp_path):
    assert main(["run", "step", "--controller", "SMC", "--out", str(tmp_path / "r")]) == 0
    assert list(json.loads((tmp_path / "r" / "metrics.json").read_text())["controllers"]) == [
        "smc"]
    assert main(["compare", "step", "--controllers", "PID,Asmc", "--out",
                 str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "log-asmc.csv").is_file()


def test_export_takes_an_upper_case_name(tmp_path):
    assert main(["export", "c", "--controller", "PID", "--out", str(tmp_path / "x")]) == 0
    assert (tmp_path / "x" / "dtaas_pid.c").is_file()


def test_an_unknown_name_says_names_are_taken_in_any_case(tmp_path, capsys):
    assert main(["compare", "step", "--controllers", "pid,LQR", "--out",
                 str(tmp_path / "c")]) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and err[0].startswith(
        "dtaas: error: --controllers 'pid,LQR': unknown controller 'lqr'; allowed: pid, smc, "
        "asmc, adrc, arc")
    assert "(in any case), or a plugin as module:attribute or file.py:attribute" in err[0]


# --- 3. five controllers within 120 columns on every built-in scenario -----------------------

@pytest.mark.parametrize("scenario", builtin_names())
def test_five_controller_tables_fit_in_120_columns(scenario):
    sc = load_scenario(scenario)
    doc = metrics_document(sc, run_controllers(sc, FIVE, params=Params(),
                                               gains=load_gains("paper")))
    table = comparison_table(doc)
    assert max(len(line) for line in table.splitlines()) <= 120, scenario


# --- 4. an open-loop run prints what it played -------------------------------------------------

def _plan_file(folder: Path, safe: tuple[float, float] | None = None) -> Path:
    """plan-dynamics-low (two segments of pulses, 10.2 s), with another safe stroke."""
    text = scenario_text(experiments()[2])
    if safe:
        text = text.replace("safe_stroke = [0.1, 0.7]", f"safe_stroke = [{safe[0]}, {safe[1]}]")
    path = folder / "plan-dynamics-low.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_an_open_loop_run_prints_its_segments_not_tracking_metrics(tmp_path, capsys):
    out = tmp_path / "logs" / "low"
    assert main(["run", str(_plan_file(tmp_path)), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "mean abs error" not in printed and "vs PID" not in printed
    lines = printed.splitlines()
    assert ("plan-dynamics-low, gains 'paper': 2 open-loop segments, the rods held closed loop "
            "by pid around them") in lines
    rows = [line.split("  ") for line in lines if line[:2] in ("1 ", "2 ")]
    cells = [[c.strip() for c in row if c.strip()] for row in rows]
    assert [c[0] for c in cells] == ["1", "2"]
    assert all(c[3] == "0.1 .. 0.7" and c[5] == c[7] == "to its end" for c in cells)
    assert "no segments ended early (safe stroke left)" in lines
    ranges = next(line for line in lines if line.startswith("rods over the run: "))
    assert ranges.endswith("(stroke 0 .. 0.8 m)")
    assert lines[-1] == f"rig log for dtaas identify (docs/identification.md): {out / 'log.csv'}"
    assert (out / "log.csv").is_file()


def test_a_segment_ended_by_its_safe_stroke_is_named_with_its_time(tmp_path, capsys):
    path = _plan_file(tmp_path, safe=(0.235, 0.25))          # the pulses leave it
    sc = load_scenario(path)
    r = simulate(sc, sc.controller)
    outcomes = segment_outcomes(r)
    ends = [m["ended_s"] for seg in outcomes for m in seg["cylinders"].values()]
    assert all(e is not None for e in ends)
    ts = Params().simulation.sample_time
    _, command, _ = sc.open_loop_samples(r.t)
    for seg in outcomes:                 # the command played up to there, then the controller's
        for i, m in enumerate(seg["cylinders"].values()):
            k = round(m["ended_s"] / ts)
            assert r.u[k, i] == command[k - 1, i] and r.u[k + 1, i] != command[k, i]
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 0
    printed = capsys.readouterr().out
    for e in ends:
        assert f"ended at {e:.3f} s" in printed
    assert "2 segments ended early (safe stroke left)" in printed.splitlines()


# --- 5. Ctrl-C: one grammatical line, no worker lines -----------------------------------------

def test_a_tuning_interrupted_before_its_first_generation_says_so(tmp_path, monkeypatch,
                                                                  capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(T, "tune_all", interrupted)
    out = tmp_path / "new" / "g.toml"
    assert main(["tune", "--out", str(out)]) == 130
    assert _err_lines(capsys) == [(f"dtaas: tuning interrupted before the first generation, "
                                   f"after 0 s; nothing written to {out}")]
    assert not (tmp_path / "new").exists()                    # the folder it made is gone


def _interrupt_study(monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(R, "robustness_study", interrupted)


def test_an_interrupted_command_ends_with_one_line_and_exit_code_130(tmp_path, monkeypatch,
                                                                    capsys):
    _interrupt_study(monkeypatch)
    assert main(["robustness", "step", "--runs", "2", "--out", str(tmp_path / "r")]) == 130
    err = [line for line in _err_lines(capsys) if line]
    assert err == ["2 plants x 3 controllers on step", "dtaas: interrupted"]


def test_an_interrupted_progress_bar_is_not_drawn_again_under_the_message(tmp_path,
                                                                          monkeypatch, capsys):
    """On a terminal the bar stops where Ctrl-C found it; tqdm's close at exit drew it once
    more under `dtaas: interrupted` (a stray line)."""
    def interrupted(*args, progress, **kwargs):
        progress(3, 6)
        raise KeyboardInterrupt
    monkeypatch.setattr(R, "robustness_study", interrupted)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert main(["robustness", "step", "--runs", "2", "--out", str(tmp_path / "r")]) == 130
    gc.collect()                                       # the bar is gone: nothing drawn at exit
    err = capsys.readouterr().err
    assert "/6 [" in err and err.endswith("]\ndtaas: interrupted\n")     # the bar, then one line


WORKERS = textwrap.dedent("""
    import dataclasses, signal, sys, time
    signal.signal(signal.SIGINT, signal.default_int_handler)     # whatever the test runner's
    from dtaas import load_scenario
    from dtaas.batch import Job, run_batch
    from dtaas.tuning.search import _PoolMap

    def started(done, total):
        print("started", file=sys.stderr, flush=True)

    try:
        if sys.argv[1] == "batch":
            sc = dataclasses.replace(load_scenario("step"), duration=0.5)
            run_batch([Job(sc, "pid", seed=i) for i in range(3000)], 2, chunksize=1,
                      progress=started)
        else:
            pool = _PoolMap(2)
            try:
                print("started", file=sys.stderr, flush=True)
                pool(time.sleep, [30.0] * 4)
            finally:
                pool.pool.terminate()
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr, flush=True)
        sys.exit(130)
""")


@pytest.mark.parametrize("pool", ["batch", "tuning"])
def test_ctrl_c_stops_the_workers_at_once_and_they_print_nothing(pool):
    """The terminal's Ctrl-C reaches every process of the group: the workers ignore it, the
    parent stops them; no worker line or traceback, and no wait for their runs."""
    proc = subprocess.Popen([sys.executable, "-c", WORKERS, pool], stderr=subprocess.PIPE,
                            text=True, start_new_session=True)        # its own group
    before = list(iter(proc.stderr.readline, "started\n"))
    time.sleep(0.5)                                   # the workers are running
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=20) == 130
    assert time.monotonic() - t0 < 5.0
    after = [line for line in proc.stderr.read().splitlines() if line != "started"]
    assert before == [] and after == ["interrupted"]


# --- 6. no new empty folder after an interrupt -------------------------------------------------

def test_an_interrupted_study_leaves_no_new_folder(tmp_path, monkeypatch):
    _interrupt_study(monkeypatch)
    out = tmp_path / "a" / "b"
    assert main(["robustness", "step", "--runs", "2", "--out", str(out)]) == 130
    assert not (tmp_path / "a").exists()


def test_an_interrupt_keeps_a_folder_that_existed_or_holds_anything(tmp_path, monkeypatch):
    _interrupt_study(monkeypatch)
    empty, full = tmp_path / "empty", tmp_path / "full"
    empty.mkdir()
    full.mkdir()
    (full / "notes.txt").write_text("mine")
    assert main(["robustness", "step", "--runs", "2", "--out", str(empty)]) == 130
    assert main(["robustness", "step", "--runs", "2", "--out", str(full), "--overwrite"]) == 130
    assert empty.is_dir() and (full / "notes.txt").read_text() == "mine"


def test_an_interrupt_while_the_results_are_staged_leaves_no_new_folder(tmp_path):
    out = tmp_path / "x" / "y"
    folder = OutputFolder(out)
    assert not (tmp_path / "x").exists()                      # checked, not left behind
    with pytest.raises(KeyboardInterrupt), folder as stage:
        (stage / "metrics.json").write_text("{}")
        raise KeyboardInterrupt
    assert not (tmp_path / "x").exists()
    with OutputFolder(out) as stage:
        (stage / "metrics.json").write_text("{}")
    assert (out / "metrics.json").read_text() == "{}"


def test_an_interrupted_compare_leaves_no_new_folder(tmp_path, monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "run_controllers", interrupted)
    assert main(["compare", "step", "--out", str(tmp_path / "c")]) == 130
    assert _err_lines(capsys)[-1] == "dtaas: interrupted"
    assert not (tmp_path / "c").exists()


# --- 7. the plan's command CSVs hold numbers only ----------------------------------------------

def test_every_plan_csv_is_numbers_only_with_a_hold_flag():
    for exp in experiments() + [validation_experiment()]:
        text = command_csv(exp, 1e-3)
        assert text.splitlines()[0] == ("t,front_u,front_closed_loop,front_hold,rear_u,"
                                        "rear_closed_loop,rear_hold")
        cells = np.loadtxt(text.splitlines()[1:], delimiter=",")       # fails on text
        _, u = command_table(exp, 1e-3)
        held = np.isnan(u)
        assert np.array_equal(cells[:, 2] == 1.0, held) and np.all(cells[held, 1] == 0.0)
        assert np.array_equal(cells[:, 2], cells[:, 5]) and np.array_equal(cells[:, 1],
                                                                           cells[:, 4])
