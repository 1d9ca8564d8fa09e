"""Identification: the plan, the fit's recovery on drawn plants, the replay, the commands."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dtaas.cli import main
from dtaas.identify.fit import identify, parameter, prior_value
from dtaas.identify.plan import (command_csv, command_table, experiments, scenario_text,
                                 stroke_check, validation_experiment)
from dtaas.identify.replay import nrmse, replay
from dtaas.identify.report import params_text
from dtaas.logs import RigLog, log_from_result, write_log
from dtaas.metrics import PRIMARY_KEYS, result_metrics
from dtaas.params import Params, load_params
from dtaas.robustness import draw_plants
from dtaas.scenario import load_scenario
from dtaas.simulate import simulate

# recovery tolerances: 3 x the largest error achieved on the two drawn plants of `drawn_fit`
# (measured 2026-12-24; docs/identification.md's targets of issue 11 are 3-300 x wider):
# (absolute [V] or relative, value)
TOLERANCE = {"valve.deadzone_lower": ("abs", 9.8e-4), "valve.deadzone_upper": ("abs", 3.8e-4),
             "friction.coulomb": ("rel", 8.3e-3), "friction.viscous": ("rel", 1.7e-2),
             "fluid.bulk_modulus": ("rel", 1.5e-2), "platform.mass": ("rel", 4.2e-3),
             "valve.spool_frequency": ("rel", 4.7e-2)}
FLOW_GAIN_TOLERANCE = 9.4e-4


def plan_files(folder: Path, params: Params | None = None) -> list[Path]:
    files = []
    for e in experiments(params) + [validation_experiment(params)]:
        path = folder / f"{e.name}.toml"
        path.write_text(scenario_text(e), encoding="utf-8")
        files.append(path)
    return files


def run_log(path: Path, plant: Params, seed: int) -> RigLog:
    sc = load_scenario(path, plant)
    return log_from_result(simulate(sc, sc.controller, params=plant, seed=seed))


def recovery_errors(fit, truth: Params) -> dict[str, float]:
    """Error of each fitted target parameter (V for the breakpoints, relative otherwise) and
    of the flow gain; None where it was reported not identifiable."""
    out = {}
    for e in fit.estimates:
        if e.name not in TOLERANCE:
            continue
        true = prior_value(truth, parameter(e.name))
        kind = TOLERANCE[e.name][0]
        out[e.name] = None if not e.fitted else (
            e.value - true if kind == "abs" else e.value / true - 1.0)
    gain = fit.params.valve.flow_gain(fit.params.fluid)
    out["flow_gain"] = gain / truth.valve.flow_gain(truth.fluid) - 1.0
    return out


@pytest.fixture(scope="module")
def plan(tmp_path_factory) -> list[Path]:
    return plan_files(tmp_path_factory.mktemp("plan"))


@pytest.fixture(scope="module", params=[0, 5])
def drawn_fit(request, plan):
    """A drawn plant (seed 11, plants 0 and 5: plant 5's lower breakpoint is -0.665 V, 0.84 V
    from the prior's, where a fit from the prior stayed in a local minimum), its plan logs,
    the fit from the nominal prior and a held-back validation log."""
    truth = draw_plants(Params(), 6, 11)[request.param]
    logs = [run_log(f, truth, seed=10 * request.param + j) for j, f in enumerate(plan[:-1])]
    held_back = run_log(plan[-1], truth, seed=99)
    return truth, logs, identify(logs, Params()), held_back


def test_plan_files_play_and_keep_the_rods_in_stroke(plan, tmp_path):
    rows = stroke_check(plan, [Params()])
    for row, exp in zip(rows, experiments() + [validation_experiment()]):
        lo, hi = exp.safe_stroke
        assert lo <= row["lowest"] and row["highest"] <= hi, row
        assert row["ended_early"] == 0, row
    rows = stroke_check(plan[:1], draw_plants(Params(), 3, 5))
    assert 0.0 < rows[0]["lowest"] and rows[0]["highest"] < Params().cylinder.stroke
    exp = experiments()[1]
    text = command_csv(exp, 1e-3).splitlines()
    assert text[0] == ("t,front_u,front_closed_loop,front_hold,rear_u,rear_closed_loop,"
                       "rear_hold")
    cells = np.array([[float(c) for c in line.split(",")] for line in text[1:]])   # numbers
    assert len(cells) == round(exp.duration / 1e-3)
    t, u = command_table(exp, 1e-3)
    held = np.isnan(u)                                   # the closed-loop holds
    assert held[0] and not held.all() and np.allclose(cells[:, 0], t, rtol=0, atol=1e-9)
    for first in (1, 4):                                 # front, rear: u, closed_loop, hold
        u_cell, closed, hold = cells[:, first], cells[:, first + 1], cells[:, first + 2]
        assert set(closed) == {0.0, 1.0} and np.array_equal(closed == 1.0, held)
        assert np.all(u_cell[held] == 0.0)               # the held value
        assert np.allclose(u_cell[~held], u[~held], rtol=1e-6, atol=0)
        assert np.all(hold == exp.hold)


def test_recovery_on_drawn_plants(drawn_fit):
    truth, _, fit, _ = drawn_fit
    errors = recovery_errors(fit, truth)
    for name, err in errors.items():
        if name == "flow_gain":
            assert abs(err) <= FLOW_GAIN_TOLERANCE, (name, err)
            continue
        if err is None:          # only the spool frequency may be reported instead
            assert name == "valve.spool_frequency", name
            continue
        kind, tol = TOLERANCE[name]
        assert abs(err) <= tol, (name, err, tol)


def test_data_driven_start_is_near_the_plant(drawn_fit):
    """The start values from steady speeds and static loads (dtaas.identify.start) are near
    the truth: the breakpoints within half a staircase step, the rest within 10 %."""
    truth, _, fit, _ = drawn_fit
    assert fit.converged, fit.rounds
    for name in ("valve.deadzone_lower", "valve.deadzone_upper"):
        assert abs(fit.start[name] - prior_value(truth, parameter(name))) <= 0.1, name
    for name in ("valve.port_area", "supply.supply_pressure", "platform.mass"):
        assert fit.start[name] / prior_value(truth, parameter(name)) == pytest.approx(
            1.0, abs=0.1), name


def test_standard_errors_and_not_fitted_values_are_honest(drawn_fit):
    _, _, fit, _ = drawn_fit
    for e in fit.estimates:
        if e.fitted:
            assert e.std_error is not None and e.std_error > 0.0 and math.isfinite(e.std_error)
        else:
            assert e.value == e.prior and e.reason


def test_validation_on_a_held_back_log(drawn_fit):
    _, _, fit, held_back = drawn_fit
    rp = replay(held_back, fit.params)
    for cyl, values in rp.nrmse.items():      # 3 x the 7.0e-4 achieved; pressures 2.2e-2
        assert values["x"] <= 2.1e-3, (cyl, values)
        assert values["p1"] <= 0.05 and values["p2"] <= 0.05, (cyl, values)
    # the nominal plant does worse on the same log: the test can fail
    worse = replay(held_back, Params()).nrmse
    assert max(v["x"] for v in worse.values()) > max(v["x"] for v in rp.nrmse.values())


def test_fit_file_loads_with_its_values(drawn_fit, tmp_path):
    _, _, fit, _ = drawn_fit
    path = tmp_path / "fit.toml"
    path.write_text(params_text(fit, Params(), "test"), encoding="utf-8")
    loaded = load_params(path)
    for e in fit.estimates:
        assert prior_value(loaded, parameter(e.name)) == pytest.approx(e.value, rel=1e-9)
    assert "NOT FITTED" in path.read_text() or all(e.fitted for e in fit.estimates)


def test_a_parameter_the_log_does_not_excite_is_not_identifiable(plan):
    """Holds only (the friction plan's first 2 s, before any open-loop command): the dead
    zone is never crossed, so its upper breakpoint is reported, with the prior kept."""
    log = run_log(plan[1], Params(), seed=3)
    n = int(1.9 / log.sample_time)
    hold = RigLog(log.t[:n], log.u[:n], log.x[:n], log.p1[:n], log.p2[:n], None, "hold")
    fit = identify([hold], Params(), names=["valve.deadzone_upper", "platform.mass"])
    by = {e.name: e for e in fit.estimates}
    assert not by["valve.deadzone_upper"].fitted
    assert by["valve.deadzone_upper"].value == Params().valve.deadzone_upper
    assert "do not excite" in by["valve.deadzone_upper"].reason
    assert by["platform.mass"].fitted
    again = identify([hold], Params(), names=["valve.deadzone_upper", "platform.mass"])
    assert again.params == fit.params       # same inputs, same result, bit for bit


def test_a_fit_that_does_not_converge_says_so(plan, tmp_path, capsys):
    """A log the model cannot explain (a 1 mm, 3 Hz wobble added to the measured positions
    of a hold): `dtaas identify` writes its files, marks them NOT CONVERGED, says so on the
    console and ends with exit code 4; no parameter is judged identifiable or not from it."""
    log = run_log(plan[1], Params(), seed=3)
    n = int(1.9 / log.sample_time)
    wobble = 1e-3 * np.sin(2 * np.pi * 3.0 * log.t[:n])[:, None]
    bad = RigLog(log.t[:n], log.u[:n], log.x[:n] + wobble, log.p1[:n], log.p2[:n], None,
                 "wobble")
    fit = identify([bad], Params(), names=["platform.mass", "valve.deadzone_upper"])
    assert not fit.converged and fit.rms > 3.0 and len(fit.rounds) == 1
    assert all(e.fitted for e in fit.estimates)
    write_log(tmp_path / "wobble.csv", bad)
    out = tmp_path / "fit.toml"
    assert main(["identify", str(tmp_path / "wobble.csv"), "--out", str(out)]) == 4
    captured = capsys.readouterr()
    assert "NOT CONVERGED" in captured.out and "exit code 4" in captured.err
    assert "NOT CONVERGED" in out.read_text()
    assert "NOT CONVERGED" in (tmp_path / "fit-report.md").read_text()
    load_params(out)


def test_nrmse_is_rmse_over_the_range():
    meas = np.zeros((4, 2, 3))
    meas[:, :, 0] = np.array([0.0, 1.0, 2.0, 3.0])[:, None]
    meas[:, :, 1:] = 5.0 + np.arange(4.0)[:, None, None]
    sim = meas + 0.3
    out = nrmse(sim, meas)
    assert out["front"]["x"] == pytest.approx(0.1)
    assert out["rear"]["p2"] == pytest.approx(0.1)


def test_identify_and_replay_commands(plan, tmp_path, capsys):
    log = tmp_path / "friction.csv"
    write_log(log, run_log(plan[1], Params(), seed=4))
    out = tmp_path / "fit" / "fit.toml"
    out.parent.mkdir()
    assert main(["identify", str(log), "--out", str(out)]) == 0
    loaded = load_params(out)
    assert (out.parent / "fit-report.md").exists() and (out.parent / "fit-friction.png").exists()
    assert abs(loaded.platform.mass / 2000.0 - 1.0) <= 0.05
    assert main(["identify", str(log), "--out", str(out)]) == 2          # exists
    held = tmp_path / "validation.csv"
    write_log(held, run_log(plan[-1], Params(), seed=5))
    assert main(["replay", str(held), "--params", str(out), "--out",
                 str(tmp_path / "replay")]) == 0
    assert (tmp_path / "replay" / "replay.png").exists()
    assert "re-initialised" in capsys.readouterr().out


DEAD_ZONE_SHIFT = 0.5      # V: the design-model target's plant is this far from the nominal


def dead_zone_plant() -> Params:
    """Issue 11's design-model target plant: a drawn plant (seed 3, plant 0) whose
    breakpoints are the nominal ones moved :data:`DEAD_ZONE_SHIFT` outward."""
    nominal = Params().valve
    return draw_plants(Params(), 1, 3)[0].replace(valve={
        "deadzone_lower": nominal.deadzone_lower - DEAD_ZONE_SHIFT,
        "deadzone_upper": nominal.deadzone_upper + DEAD_ZONE_SHIFT})


def target_error(plant: Params, design: Params) -> float:
    """The ASMC's primary metric of ``target`` (paper window, the worse cylinder) on
    ``plant`` with the design model ``design``."""
    sc = load_scenario("target", plant)
    result = simulate(sc, "asmc", params=plant, design_params=design, seed=0)
    doc = result_metrics(result)
    key = PRIMARY_KEYS[doc["primary"]]
    return max(doc[c][key] for c in ("front", "rear"))


@pytest.mark.slow
def test_identified_design_model_does_as_well_as_the_truth(plan):
    """Issue 11: with the identified design model the ASMC on a plant whose dead zone is
    0.5 V from the nominal does at least as well on ``target`` as with the true parameters,
    within 10 %; the nominal design model (the dead zone 0.5 V off) is shown for contrast."""
    plant = dead_zone_plant()
    logs = [run_log(f, plant, seed=50 + j) for j, f in enumerate(plan[:-1])]
    fit = identify(logs, Params())
    assert fit.converged, fit.rounds
    identified = target_error(plant, fit.params)
    true = target_error(plant, plant)
    nominal = target_error(plant, Params())
    print(f"target, ASMC: identified {identified:.4g}, true {true:.4g}, nominal {nominal:.4g}")
    assert identified <= 1.1 * true, (identified, true, nominal)


@pytest.mark.parametrize("args", [
    ["identify", "missing.csv", "--out", "fit.toml"],
    ["identify", "bad.csv", "--out", "fit.toml"],
    ["identify", "short.csv", "--out", "fit.toml"],
    ["identify", "short.csv", "--out", "nowhere/fit.toml"],
    ["replay", "short.csv", "--out", "r"],
    ["replay", "bad.csv", "--out", "r", "--interval", "0"],
    ["experiment-plan", "--out", "bad.csv"],
    ["experiment-plan"],
])
def test_bad_logs_and_options_end_with_one_line(args, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("bad.csv").write_text("t,front_u\n0,1\n", encoding="utf-8")
    n = 100
    t = np.arange(n) * 1e-3
    z = np.zeros((n, 2))
    write_log(Path("short.csv"), RigLog(t, z, z + 0.4, z + 8e6, z + 8e6, None, "short"))
    assert main(args) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines()
           if not line.startswith("compiling the simulator")]    # a first run's note
    assert len(err) == 1 and "error" in err[0], err
