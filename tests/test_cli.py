"""The dtaas command on built-in scenarios (kept quick)."""

import csv
import importlib
import json

import pytest

from dtaas.cli import main


def test_compare_writes_table_metrics_csv_and_figures(tmp_path, capsys):
    out = tmp_path / "step"
    assert main(["compare", "step", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "mean abs error [mm]" in printed and "vs PID [%]" in printed
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["scenario"] == "step"
    for c in ("pid", "smc", "asmc"):
        for cyl in ("front", "rear"):
            m = doc["controllers"][c][cyl]
            for key in ("mean_abs_error_mm", "max_abs_error_mm", "rms_error_mm",
                        "settling_time_s"):
                assert key in m
    with open(out / "trajectories.csv") as f:
        header = next(csv.reader(f))
    for c in ("pid", "smc", "asmc"):
        for k in ("front", "rear"):
            for q in ("ref_m", "x_m", "x_meas_m", "u_V", "p1_Pa", "p2_Pa", "fault_code"):
                assert f"{c}_{k}_{q}" in header
    assert header[0] == "t_s" and "asmc_front_disturbance_estimate_m_per_s" in header
    assert (out / "tracking.png").stat().st_size > 10_000
    assert sorted(p.name for p in out.iterdir()) == ["command.png", "log-asmc.csv", "log-pid.csv",
                                                     "log-smc.csv", "metrics.json",
                                                     "tracking.png", "trajectories.csv"]


def test_compare_refuses_to_overwrite_earlier_results(tmp_path, capsys):
    out = tmp_path / "r"
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    assert main(["compare", "step", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds earlier results" in err and err.count("\n") == 1
    assert (out / "metrics.json").read_text() == "{}"
    assert main(["compare", "step", "--out", str(out), "--overwrite"]) == 0
    assert json.loads((out / "metrics.json").read_text())["scenario"] == "step"


def test_run_one_controller(tmp_path):
    out = tmp_path / "one"
    assert main(["run", "step-disturbance", "--controller", "asmc", "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["asmc"]
    assert "step" in doc["controllers"]["asmc"]["windows"]
    assert sorted(p.name for p in out.iterdir()) == ["command.png", "disturbance.png", "log.csv",
                                                     "metrics.json", "tracking.png",
                                                     "trajectories.csv"]


def test_scenarios_lists_the_six_paper_scenarios_then_the_faults(capsys):
    assert main(["scenarios"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert names[:6] == ["step", "step-large", "sine", "step-disturbance", "target",
                         "target-disturbance"]
    assert len(names) > 6 and all(n.startswith("fault-") for n in names[6:])


@pytest.mark.parametrize("args, message", [
    (["compare", "nosuch"], "not a built-in scenario"),
    (["compare", "step", "--params", "/nonexistent.toml"], "not found"),
    (["compare", "step", "--gains", "/nonexistent.toml"], "not found"),
])
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys, args, message):
    assert main(args + ["--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_params_file_changes_the_plant(tmp_path):
    params = tmp_path / "p.toml"
    params.write_text("[valve]\ndeadzone_upper = 0.5\ndeadzone_lower = -0.5\n")
    out = tmp_path / "narrow"
    assert main(["run", "step", "--controller", "pid", "--params", str(params),
                 "--out", str(out)]) == 0
    narrow = json.loads((out / "metrics.json").read_text())
    assert main(["run", "step", "--controller", "pid", "--out", str(tmp_path / "nom")]) == 0
    nominal = json.loads((tmp_path / "nom" / "metrics.json").read_text())
    assert (narrow["controllers"]["pid"]["front"]["mean_abs_error_mm"]
            != nominal["controllers"]["pid"]["front"]["mean_abs_error_mm"])


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The folder of one `dtaas report` run (checked to exit with 0)."""
    out = tmp_path_factory.mktemp("report") / "rep"
    assert main(["report", "--out", str(out)]) == 0
    return out


def test_report_covers_every_scenario_beside_the_paper(report):
    out = report
    text = (out / "report.md").read_text()
    for name in ("step", "step-large", "sine", "step-disturbance", "target",
                 "target-disturbance"):
        assert f"## {name} " in text
        assert (out / name / "tracking.png").exists()
        assert not list((out / name).glob("log*")), name        # no rig logs in a report
    assert "28.34 / 18.67 / 13.38" in text          # the paper's step numbers, front
    assert text.startswith("# DTAAS controller comparison\n\nProduced by dtaas ")
    assert "| paper: ASMC vs PID [% lower] | here: ASMC vs PID [% lower] |" in text


def _cells(row: str) -> list[str]:
    return [c.strip() for c in row.strip().strip("|").split("|")]


def test_report_never_turns_a_settling_inside_the_band_into_a_gain(report):
    """Wherever a controller's error is inside the band from the window's start, the report's
    comparison columns say "- (a)" instead of a percentage (both tables)."""
    out = report
    text = (out / "report.md").read_text()
    judged = 0
    for name in ("step", "step-large", "sine", "step-disturbance", "target",
                 "target-disturbance"):
        ctrl = json.loads((out / name / "metrics.json").read_text())["controllers"]
        section = text.split(f"## {name} ")[1].split("\n## ")[0]
        for cyl in ("front", "rear"):
            start = {c: ctrl[c][cyl]["settled_from_start"] for c in ("pid", "smc", "asmc")}
            table = section.split(f"**{cyl} cylinder**\n\n")[1].split("\n\n")[0]
            for row in section.splitlines():
                if row.startswith("| settling time [s] |") and row in table.splitlines():
                    cells = _cells(row)                      # PID SMC ASMC, vs PID, vs SMC
                    pairs = [(cells[4], "pid"), (cells[5], "smc")]
                elif row.startswith(f"| settling time [s] | {cyl} |"):
                    pairs = [(_cells(row)[5], "pid")]        # beside the paper: vs PID
                else:
                    continue
                for cell, other in pairs:
                    if start["asmc"] or start[other]:
                        assert cell == "- (a)", (name, row)
                        judged += 1
    assert judged > 0          # the paper ASMC settles from the start on step-disturbance


def test_overwrite_replaces_earlier_results_as_a_whole(tmp_path):
    out = tmp_path / "r"
    assert main(["run", "step-disturbance", "--out", str(out)]) == 0
    assert (out / "disturbance.png").exists()
    assert main(["run", "step", "--out", str(out), "--overwrite"]) == 0
    assert not (out / "disturbance.png").exists()          # nothing stale remains
    assert json.loads((out / "metrics.json").read_text())["scenario"] == "step"


def test_unusable_out_fails_at_once_with_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["compare", "step", "--out", str(blocker / "sub")]) == 2
    err = [line for line in capsys.readouterr().err.splitlines()
           if not line.startswith("compiling the simulator")]   # a first run's note
    assert len(err) == 1 and "cannot create the folder" in err[0]
    assert "running" not in "".join(err)                     # failed before any simulation


def test_report_does_not_rank_step_large(report):
    section = (report / "report.md").read_text().split("## step-large ")[1].split("## ")[0]
    assert "not ranked" in section and "ranking ASMC" not in section


def test_report_progress_off_a_terminal_is_one_line_per_scenario(report, tmp_path, capsys):
    """Not on a terminal: a plain line as each scenario's runs and files are done, no bar
    (no carriage return), and the same report as without watching it."""
    out = tmp_path / "rep"
    assert main(["report", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("compiling the simulator")]
    assert "\r" not in err and lines == [f"{i}/6 scenarios" for i in range(1, 7)]
    assert (out / "report.md").read_bytes() == (report / "report.md").read_bytes()


def test_failed_integration_is_one_line_exit_code_1_and_writes_nothing(tmp_path, capsys,
                                                                       monkeypatch):
    """A plant whose integration fails mid-run (here the loop reports a failure in sample 5)
    gives one line naming the time, exit code 1, and no file: not even the new output
    folder."""
    loop_module = importlib.import_module("dtaas.simulate")   # the package exports simulate()
    monkeypatch.setattr(loop_module, "closed_loop", lambda *args: 5)
    out = tmp_path / "failed"
    assert main(["run", "step", "--controller", "pid", "--out", str(out)]) == 1
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(errors) == 1 and "could not be integrated past t = 0.0050 s" in errors[0]
    assert not out.exists()


def test_a_first_run_says_it_is_compiling(tmp_path, capsys, monkeypatch):
    """With no compiled loop in the cache, a simulating command says so before the 20-30 s
    compile; listing the scenarios does not."""
    import dtaas.cli
    monkeypatch.setattr(dtaas.cli, "loop_is_compiled", lambda: False)
    assert main(["scenarios"]) == 0
    assert "compiling" not in capsys.readouterr().err
    assert main(["run", "step", "--controller", "pid", "--out", str(tmp_path / "r")]) == 0
    assert "compiling the simulator once" in capsys.readouterr().err.splitlines()[0]


@pytest.mark.parametrize("argv", [["run", "step", "--params", "."], ["compare"],
                                  ["run", "step", "--controller", "lqr"]])
def test_bad_options_and_a_folder_as_params_file_end_in_one_line(argv, capsys):
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines()
           if not line.startswith("compiling the simulator")]
    assert len(err) == 1 and err[0].startswith("dtaas") and "error:" in err[0]
