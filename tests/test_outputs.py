"""What the result files say: metrics that mean what they say, faults and provenance in every
output, figures that show what the table ranks (docs/outputs.md)."""

from __future__ import annotations

import csv
import hashlib
import json
from importlib import resources
from importlib.metadata import version

import numpy as np
import pytest

from dtaas import load_gains, load_scenario, simulate
from dtaas.cli import main
from dtaas.control.layout import FAULT_NAMES, FAULT_NONFINITE
from dtaas.experiment import (CONTROLLERS, NOTE_MARKS, Inputs, comparison_table,
                              describe_inputs, metrics_document, run_controllers, value_cell)
from dtaas.metrics import result_metrics
from dtaas.params import Params, load_params
from dtaas.plant.layout import CYLINDERS, DISTURBANCE_CHANNELS
from dtaas.plotting import (CHANNEL_AXES, disturbance_figure, platform_figure,
                            tracking_figure)

PAPER = load_gains("paper")

# a 2 s hold whose front position sensor gives no value from 0.5 s to 0.6 s (samples 500-599)
DROPOUT = """
name = "dropout"
duration = 2.0
[reference]
front = { kind = "constant", value = 0.30 }
rear = { kind = "constant", value = 0.40 }
[[disturbance]]
channel = "sensor_dropout"
cylinder = "front"
shape = "pulse"
amplitude = 1.0
start = 0.5
stop = 0.6
[[window]]
name = "paper"
start = 0.0
band = 0.002
"""

# lift 0.30 -> 0.35 m and pitch 0 -> 0.02 rad at 1 s, a 5 kN load on the rear rod from 2 s
PLATFORM = """
name = "platform-step"
duration = 3.0
[reference]
frame = "platform"
lift = { kind = "step", initial = 0.30, final = 0.35, time = 1.0 }
pitch = { kind = "step", initial = 0.0, final = 0.02, time = 1.0 }
[[disturbance]]
channel = "force"
cylinder = "rear"
shape = "step"
amplitude = -5000.0
start = 2.0
[[window]]
name = "paper"
start = 1.0
band = 0.001
"""


@pytest.fixture(scope="module")
def runs():
    """Every controller on the built-in `sine`, `step` and `step-disturbance`, run by the
    library (scenario, results, metrics document)."""
    out = {}
    for name in ("sine", "step", "step-disturbance"):
        sc = load_scenario(name)
        results = run_controllers(sc, CONTROLLERS, params=Params(), gains=PAPER)
        out[name] = (sc, results, metrics_document(sc, results))
    return out


def test_overshoot_is_null_on_sine_and_a_number_on_a_real_step(runs):
    """`sine` holds no step larger than its band (the reference changes by far less than the
    2 mm band across the window): no overshoot; the 50 / 80 mm steps of `step` have one."""
    for c in CONTROLLERS:
        sine = result_metrics(runs["sine"][1][c])          # Results of `simulate`
        step = result_metrics(runs["step"][1][c])
        for cyl in CYLINDERS:
            assert sine[cyl]["overshoot_percent"] is None, (c, cyl)
            assert isinstance(step[cyl]["overshoot_percent"], float), (c, cyl)
            assert step[cyl]["overshoot_percent"] >= 0.0


def test_the_table_shows_a_null_overshoot_as_a_dash_with_its_reason(runs):
    _, _, doc = runs["sine"]
    table = comparison_table(doc)
    rows = [line.split() for line in table.splitlines() if line.startswith("overshoot [%]")]
    assert len(rows) == 2                                     # a table per cylinder
    for row in rows:
        assert "not settled" not in " ".join(row)
        assert row[2:] == ["-", NOTE_MARKS["no_step"]] * 5     # 3 values, 2 comparisons
    assert f"{NOTE_MARKS['no_step']} no overshoot (null)" in table


def _doc(values: dict) -> dict:
    """A metrics document whose only metric is given per controller (both cylinders)."""
    return {"controllers": {c: {cyl: m for cyl in CYLINDERS} for c, m in values.items()}}


def _metrics(settling, from_start=False, **other) -> dict:
    base = {"mean_abs_error_mm": 1.0, "max_abs_error_mm": 1.0, "rms_error_mm": 1.0,
            "iae_mm_s": 1.0, "overshoot_percent": 1.0, "control_effort_v": 1.0,
            "chattering_v": 1.0}
    return {**base, **other, "settling_time_s": settling, "settled_from_start": from_start}


def _settling_rows(table: str) -> list[list[str]]:
    return [line.split("  ") for line in table.splitlines() if line.startswith("settling time")]


def test_a_settling_inside_the_band_from_the_start_is_never_a_percentage():
    """ASMC inside the band from the window's first sample (0 s), PID settling in 2 s, SMC
    never: no "100 %" gain; each "-" has its note under the table."""
    doc = _doc({"pid": _metrics(2.0), "smc": _metrics(None), "asmc": _metrics(0.0, True)})
    table = comparison_table(doc)
    for row in _settling_rows(table):
        cells = [c.strip() for c in row if c.strip()]
        assert cells[1:] == ["2.000", "not settled", f"0 {NOTE_MARKS['from_start']}",
                             f"- {NOTE_MARKS['from_start']}", f"- {NOTE_MARKS['from_start']}"]
    assert "100.0" not in table
    assert f"{NOTE_MARKS['from_start']} inside the band from the window's first sample" in table


def test_a_baseline_of_zero_or_not_settled_gives_no_percentage_and_the_sign_is_stated():
    doc = _doc({"pid": _metrics(4.0, chattering_v=0.0), "smc": _metrics(None),
                "asmc": _metrics(1.0, chattering_v=0.5, mean_abs_error_mm=0.25)})
    table = comparison_table(doc)
    assert table.splitlines()[0] == "front cylinder"
    head = table.splitlines()[1]
    assert "vs PID [%]" in head and "vs SMC [%]" in head
    assert "vs X [%]: how much lower the ASMC's value is than X's" in table
    assert "positive when the ASMC's value is lower" in " ".join(table.split())
    front = table.split("\n\nrear cylinder\n")[0]
    rows = {tuple(c.strip() for c in line.split("  ") if c.strip())[0]: line
            for line in front.splitlines()[3:]}
    settling = [c.strip() for c in rows["settling time [s]"].split("  ") if c.strip()]
    assert settling[-2:] == ["75.0", f"- {NOTE_MARKS['not_settled']}"]   # (4 - 1) / 4
    mean = [c.strip() for c in rows["mean abs error [mm]"].split("  ") if c.strip()]
    assert mean[-2:] == ["75.0", "75.0"]                                  # lower: positive
    chatter = [c.strip() for c in rows["chattering [V/sample]"].split("  ") if c.strip()]
    assert chatter[-2:] == [f"- {NOTE_MARKS['zero_baseline']}", "50.0"]


def test_a_near_zero_baseline_gives_the_ratio_not_a_percentage():
    """An overshoot of 0.005 % against 1.1 % is not a "-20836 %" gain: beyond ten times the
    baseline the cell shows the ratio, with its note; within ten times, the percentage."""
    doc = _doc({"pid": _metrics(4.0, overshoot_percent=0.2),
                "smc": _metrics(4.0, overshoot_percent=0.005),
                "asmc": _metrics(1.0, overshoot_percent=1.1)})
    table = comparison_table(doc)
    row = next(line for line in table.splitlines() if line.startswith("overshoot"))  # front
    cells = [c.strip() for c in row.split("  ") if c.strip()]
    assert cells[-2:] == ["-450.0", f"x220 {NOTE_MARKS['ratio']}"]
    assert f"{NOTE_MARKS['ratio']} the ASMC's value is more than ten times" in table


def test_not_settled_is_said_only_of_a_settling_time():
    m = _metrics(None, overshoot_percent=None)
    assert value_cell(m, "settling_time_s") == ("not settled", None)
    assert value_cell(m, "overshoot_percent")[0] == f"- {NOTE_MARKS['no_step']}"


def _run_dropout(tmp_path, extra=()):
    scenario = tmp_path / "dropout.toml"
    scenario.write_text(DROPOUT)
    out = tmp_path / "out"
    code = main(["run", str(scenario), "--controller", "pid", "--out", str(out), *extra])
    return code, out


def test_faults_are_in_the_table_metrics_trajectories_and_exit_code(tmp_path, capsys):
    """The dropout makes every sample from 0.5 s to 0.6 s a non-finite measurement: 100 of the
    2000 samples; the run says so under its table, in metrics.json and trajectories.csv, and
    ends with exit code 3."""
    code, out = _run_dropout(tmp_path)
    captured = capsys.readouterr()
    assert code == 3
    name = FAULT_NAMES[FAULT_NONFINITE]
    assert f"FAULT pid front: {name}, 0.500-0.599 s, 5 % of samples" in captured.out
    assert "FAULT pid rear" not in captured.out
    assert "exit code 3" in captured.err
    faults = json.loads((out / "metrics.json").read_text())["controllers"]["pid"]["faults"]
    assert faults["rear"] == []
    (entry,) = faults["front"]
    assert entry["code"] == FAULT_NONFINITE and entry["name"] == name
    assert entry["first_s"] == pytest.approx(0.5) and entry["last_s"] == pytest.approx(0.599)
    assert entry["share"] == pytest.approx(0.05)
    with open(out / "trajectories.csv") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t_s"]) for r in rows])
    code_front = np.array([float(r["pid_front_fault_code"]) for r in rows])
    x_meas = np.array([float(r["pid_front_x_meas_m"]) for r in rows])
    dropped = (t >= 0.5 - 1e-9) & (t < 0.6 - 1e-9)
    assert np.all(code_front[dropped] == FAULT_NONFINITE) and np.all(code_front[~dropped] == 0)
    assert np.all(np.isnan(x_meas[dropped])) and np.all(np.isfinite(x_meas[~dropped]))


def test_a_run_without_faults_exits_0_and_prints_no_fault_line(tmp_path, capsys):
    assert main(["run", "step", "--controller", "pid", "--out", str(tmp_path / "s")]) == 0
    assert "FAULT" not in capsys.readouterr().out


def test_the_tracking_figure_marks_faults_and_names_the_params_file(tmp_path):
    params = tmp_path / "p.toml"
    params.write_text("[valve]\ndeadzone_upper = 1.0\n")
    scenario = tmp_path / "dropout.toml"
    scenario.write_text(DROPOUT)
    sc = load_scenario(scenario)
    results = {"pid": simulate(sc, "pid", params=load_params(params), gains=PAPER)}
    doc = metrics_document(sc, results, Inputs(str(scenario), params, "paper"))
    fig = tracking_figure(results, describe_inputs(doc["provenance"]))
    title = fig._suptitle.get_text()
    assert f"params '{params}'" in title and "FAULTS RAISED" in title
    front_error = fig.axes[1]
    labels = front_error.get_legend_handles_labels()[1]
    assert f"FAULT PID: {FAULT_NAMES[FAULT_NONFINITE]}" in labels
    rear_error = fig.axes[3]
    assert not any(lab.startswith("FAULT") for lab in rear_error.get_legend_handles_labels()[1])


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def test_metrics_json_records_what_produced_it(tmp_path, capsys):
    """Scenario file and hash, the parameter file, its hash and only the values it changes
    (a value equal to the default is no override), the built-in gain set's packaged file,
    seed, integrator and version; the console header names the parameter file."""
    params = tmp_path / "p.toml"
    params.write_text("[valve]\ndeadzone_upper = 1.0\ncommand_limit = 10.0\n"
                      "[simulation]\nseed = 7\n")
    code, out = _run_dropout(tmp_path, ["--params", str(params)])
    assert code == 3
    assert f"gains 'paper', params '{params}'" in capsys.readouterr().out.splitlines()[1]
    prov = json.loads((out / "metrics.json").read_text())["provenance"]
    scenario = tmp_path / "dropout.toml"
    assert prov["scenario"] == {"name": "dropout", "builtin": False, "path": str(scenario),
                                "sha256": _sha256(scenario.read_bytes())}
    assert prov["params"] == {"path": str(params), "sha256": _sha256(params.read_bytes()),
                              "overrides": {"valve": {"deadzone_upper": 1.0},
                                            "simulation": {"seed": 7}}}
    packaged = resources.files("dtaas").joinpath("data", "gains", "paper.toml").read_bytes()
    assert prov["gains"] == {"name": "paper", "builtin": True, "path": None,
                             "sha256": _sha256(packaged)}
    assert prov["seed"] == 7 and prov["dtaas_version"] == version("dtaas")
    nominal = Params().simulation
    assert prov["simulation"] == {"integrator": nominal.integrator, "rtol": nominal.rtol,
                                  "substeps": nominal.substeps,
                                  "sample_time_s": nominal.sample_time}


def test_a_builtin_scenario_records_the_hash_of_its_packaged_file(tmp_path):
    out = tmp_path / "s"
    assert main(["run", "step", "--controller", "pid", "--out", str(out)]) == 0
    prov = json.loads((out / "metrics.json").read_text())["provenance"]
    packaged = resources.files("dtaas").joinpath("data", "scenarios", "step.toml").read_bytes()
    assert prov["scenario"] == {"name": "step", "builtin": True, "path": None,
                                "sha256": _sha256(packaged)}
    assert prov["params"] == {"path": None, "sha256": None, "overrides": {}}


def test_outputs_are_bit_for_bit_reproducible(tmp_path):
    """The same inputs twice: every file the same, byte for byte (no time stamps)."""
    scenario = tmp_path / "dropout.toml"
    scenario.write_text(DROPOUT)
    folders = [tmp_path / "a", tmp_path / "b"]
    for folder in folders:
        assert main(["compare", str(scenario), "--out", str(folder)]) == 3
    names = sorted(p.name for p in folders[0].iterdir())
    assert names == sorted(p.name for p in folders[1].iterdir())
    assert {"metrics.json", "trajectories.csv", "tracking.png", "disturbance.png", "log-pid.csv",
            "log-smc.csv", "log-asmc.csv"} <= set(names)
    for name in names:
        assert (folders[0] / name).read_bytes() == (folders[1] / name).read_bytes(), name


def test_trajectory_columns_name_their_unit_and_hold_the_measured_position(tmp_path):
    out = tmp_path / "s"
    assert main(["run", "step", "--controller", "asmc", "--out", str(out)]) == 0
    data = np.genfromtxt(out / "trajectories.csv", delimiter=",", names=True)
    units = ("_s", "_m", "_V", "_Pa", "_deg", "_m_per_s", "_code")
    assert all(name.endswith(units) for name in data.dtype.names), data.dtype.names
    r = simulate(load_scenario("step"), "asmc", gains=PAPER)
    for i, cyl in enumerate(CYLINDERS):
        np.testing.assert_allclose(data[f"asmc_{cyl}_x_meas_m"], r.x_meas[:, i], rtol=1e-9)
        np.testing.assert_allclose(data[f"asmc_{cyl}_x_m"], r.x[:, i], rtol=1e-9)


def test_error_axes_show_what_the_window_ranks(runs):
    """`step-disturbance` ranks from 8 s, after the steps: its error axes hold every error
    from 8 s on, not the 50 / 80 mm step transients at 1 s. `step` starts with its step,
    whose transient is off the axis while what follows (from 3 s) is on it. The window is
    shaded and the disturbance onset marked."""
    for name in ("step-disturbance", "step"):
        sc, results, _ = runs[name]
        window = sc.paper_window()
        fig = tracking_figure(results, "gains 'paper'")
        t = results["pid"].t
        for i, cyl in enumerate(CYLINDERS):
            (ax,) = [a for a in fig.axes if a.get_ylabel() == f"{cyl} tracking error [mm]"]
            lo, hi = ax.get_ylim()
            error = lambda mask: np.concatenate([r.error[mask, i]            # noqa: E731
                                                 for r in results.values()]) * 1e3
            assert lo > error(t >= 0.0).min()           # the step transient is off the axis
            shown = error(t >= (window.start[i] if name == "step-disturbance" else 3.0))
            assert lo <= shown.min() and shown.max() <= hi
            labels = ax.get_legend_handles_labels()[1]
            assert f"metric window '{window.name}'" in labels
            onsets = [line.get_xdata()[0] for line in ax.get_lines()
                      if line.get_label() == "disturbance onset"]
            assert onsets == ([8.0] if name == "step-disturbance" else [])


def test_every_disturbance_channel_has_a_plotted_unit():
    assert set(CHANNEL_AXES) == set(DISTURBANCE_CHANNELS)


def test_the_disturbance_figure_shows_every_injected_channel_in_its_own_unit():
    """`target-disturbance` injects a 6 L/min leak (1e-4 m^3/s) on both cylinders and a
    -10 kN force on the front: each in its own panel and unit, then the leak as a rod speed
    beside the ASMC's estimate; the force has no speed equivalent and says so."""
    r = simulate(load_scenario("target-disturbance"), "asmc", gains=PAPER)
    fig = disturbance_figure(r, "gains 'paper'")
    panels = {ax.get_ylabel(): ax for ax in fig.axes if ax.get_ylabel()}
    assert set(panels) == {CHANNEL_AXES["force"][1], CHANNEL_AXES["leak"][1],
                           "rod-speed equivalent [mm/s]"}
    front = [ax for ax in fig.axes if ax.get_title().startswith("front")]
    rear = [ax for ax in fig.axes if ax.get_title().startswith("rear")]
    force_front, leak_front, speed_front = front
    assert force_front.get_lines()[0].get_ydata().min() == pytest.approx(-10.0)
    assert rear[0].get_lines()[0].get_ydata().min() == 0.0          # no force on the rear
    assert leak_front.get_lines()[0].get_ydata().max() == pytest.approx(6.0)
    area = r.params.cylinder.area_cap
    injected, estimate = speed_front.get_lines()[:2]
    assert injected.get_ydata().min() == pytest.approx(-1e-4 / area * 1e3)
    np.testing.assert_array_equal(estimate.get_ydata(), r.disturbance_estimate[:, 0] * 1e3)
    labels = fig.legends[0].get_texts()
    assert [t.get_text() for t in labels] == ["injected leak: -leak / cap-side area A1",
                                              "ASMC estimate of d",
                                              "force: no speed equivalent"]


def test_a_platform_scenario_is_plotted_in_lift_and_pitch(tmp_path):
    scenario = tmp_path / "platform.toml"
    scenario.write_text(PLATFORM)
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--controller", "pid", "--out", str(out)]) == 0
    assert (out / "platform.png").stat().st_size > 10_000
    assert (out / "disturbance.png").exists()           # a force is an injected channel
    r = simulate(load_scenario(scenario), "pid", gains=PAPER)
    fig = platform_figure({"pid": r}, "gains 'paper'")
    lift_ref = fig.axes[0].get_lines()[0].get_ydata()
    pitch_ref = fig.axes[2].get_lines()[0].get_ydata()
    assert lift_ref[0] == pytest.approx(300.0) and lift_ref[-1] == pytest.approx(350.0)
    assert pitch_ref[-1] == pytest.approx(np.degrees(0.02))
    assert fig.axes[0].get_ylabel() == "platform lift z [mm]"
    assert fig.axes[2].get_ylabel() == "platform pitch theta [deg]"


def test_trajectories_in_parquet_hold_the_csv_columns_in_less_space(tmp_path):
    """`--format parquet`: the same columns as the CSV, the same values (the CSV keeps 10
    significant digits, Parquet all of them), in well under the CSV's size on the 25 s
    `target` run."""
    import pyarrow.parquet as pq
    paths = {}
    for fmt in ("csv", "parquet"):
        out = tmp_path / fmt
        assert main(["run", "target", "--format", fmt, "--out", str(out)]) == 0
        paths[fmt] = out / f"trajectories.{fmt}"
    table = pq.read_table(paths["parquet"])
    with open(paths["csv"]) as f:
        header = f.readline().strip().split(",")
    values = np.loadtxt(paths["csv"], delimiter=",", skiprows=1)
    assert table.column_names == header and table.num_rows == len(values) == 25000
    for j, name in enumerate(header):
        np.testing.assert_allclose(table[name].to_numpy(), values[:, j], rtol=1e-9,
                                   atol=1e-300)
    assert paths["parquet"].stat().st_size < 0.5 * paths["csv"].stat().st_size


def test_parquet_without_pyarrow_says_what_to_install(tmp_path, monkeypatch, capsys):
    import builtins
    real = builtins.__import__

    def no_pyarrow(name, *args, **kwargs):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    assert main(["run", "step", "--format", "parquet", "--out", str(tmp_path / "o")]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("dtaas")]
    assert err == ["dtaas: error: --format parquet needs pyarrow: pip install 'dtaas[parquet]'"]
    assert not (tmp_path / "o").exists()
