"""Outputs that keep their word (issue 21, items 2 and 6): `dtaas tune` refuses to write gains
that miss a constraint (exit code 5) unless told to, and then marks the file so that
`dtaas export` refuses it unless told to; the file's counts agree with the search's; `dtaas
identify` names its report after --out and creates the folder of --out."""

from __future__ import annotations

import contextlib
import copy
import functools
import io
import tomllib
from pathlib import Path

import pytest

from dtaas import tuning as T
from dtaas.cli import CONSTRAINTS_NOT_MET, main
from dtaas.control.gains import load_gains
from dtaas.errors import InputError
from dtaas.export import ConstraintsWarning, write_export
from dtaas.logs import log_from_result, write_log
from dtaas.scenario import load_scenario
from dtaas.simulate import simulate


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines()
            if not line.startswith("compiling the simulator")]


# --- tune and export -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def violating(tmp_path_factory):
    """The issue's case, tuned for real: the ASMC on a budget of 30, which buys the initial
    population only (24 cost evaluations), none of whose members meets every constraint;
    written with --allow-violations into a folder that does not exist yet. (exit code,
    stderr lines, the gain file)"""
    out = tmp_path_factory.mktemp("tune") / "new" / "g.toml"
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["tune", "--controllers", "asmc", "--budget", "30", "--workers", "1",
                     "--out", str(out), "--allow-violations"])
    return code, _lines(err.getvalue()), out


def test_tune_writes_nothing_and_exits_5_when_the_tuned_gains_miss_a_constraint(
        violating, tmp_path, monkeypatch, capsys):
    """The search's result of the fixture, without --allow-violations: one line naming the
    controller, the constraints and what is allowed; nothing written."""
    values = load_gains(violating[2]).values
    monkeypatch.setattr(T, "tune_all", lambda *args, **kwargs: values)
    out = tmp_path / "g.toml"
    assert main(["tune", "--controllers", "asmc", "--budget", "30", "--out", str(out)]) \
        == CONSTRAINTS_NOT_MET == 5
    assert not out.exists()
    last = _lines(capsys.readouterr().err)[-1]
    missed = T.constraints_not_met(violating[2])["asmc"]
    assert last.startswith("dtaas: error: the tuned gains miss constraints: asmc [")
    assert missed[0] in last
    for needle in ("nothing written to", "--budget", "--allow-violations", "exit code 5"):
        assert needle in last, needle


def test_a_file_written_with_allow_violations_says_so_and_its_counts_agree(violating):
    code, err, out = violating
    assert code == CONSTRAINTS_NOT_MET and out.parent.name == "new"
    assert err[-1].startswith(f"dtaas: warning: the tuned gains in {out} miss constraints: "
                              f"asmc [") and err[-1].endswith("exit code 5")
    text = out.read_text(encoding="utf-8")
    header = "\n".join(line[2:] for line in text.splitlines() if line.startswith("# "))
    data = tomllib.loads(text)
    missed = T.constraints_not_met(out)                         # the machine-readable mark
    assert list(missed) == ["asmc"] and missed["asmc"]
    assert data["method"].endswith(f"; {T.NOT_MET}{T.violation_text(missed)}")
    assert "do NOT meet their constraints (asmc;" in data["description"]
    assert "WARNING: the tuned asmc gains do NOT meet every constraint" in header
    assert "Constraints, NOT MET by asmc (written with --allow-violations): stable" in header
    assert "Constraints met" not in header
    assert f"constraints NOT MET: {', '.join(missed['asmc'])}" in header
    assert "smc: PM" in header and "not tuned (the paper set's gains)" in header
    assert "--overwrite --allow-violations" in header       # the command that writes it again
    # one count: what the search spent, the header and the method line
    assert "dtaas: --budget 30 is spent in whole generations of 24: 24 cost evaluations per " \
           "controller" in err
    assert any(line.startswith("asmc: 24 evaluations, best cost") for line in err)
    note = "(budget 30, spent in whole generations of 24)"
    assert f"seed 1), 24 cost\nevaluations per controller {note};" in header
    assert data["method"].startswith(f"differential evolution, 24 evaluations per controller "
                                     f"{note}, seed 1,")
    load_gains(out)                                             # still a valid gain file


def test_export_refuses_marked_gains_in_one_line_unless_told(violating, tmp_path, capsys):
    gains = violating[2]
    missed = T.constraints_not_met(gains)["asmc"]
    out = tmp_path / "plc"
    args = ["export", "plc", "--controller", "asmc", "--gains", str(gains), "--cpu", "1516",
            "--out", str(out)]            # 25 nodes: within the cycle share on a 1516 only
    assert main(args) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith(f"dtaas: error: gain file {gains}: ")
    for needle in ("asmc [", missed[0], "--allow-violations", "--accept-violations"):
        assert needle in err[0], needle
    assert not out.exists()
    assert main(args + ["--accept-violations"]) == 0
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith(f"dtaas: warning: gain file {gains}: ")
    assert missed[0] in err[0] and err[0].endswith("exported anyway")
    assert (out / "asmc.st").is_file()
    with pytest.raises(InputError, match="accept_violations=True"):        # the library too
        write_export("c", "asmc", str(gains), out=tmp_path)
    with pytest.warns(ConstraintsWarning, match="exported anyway"):
        write_export("c", "asmc", str(gains), out=tmp_path, accept_violations=True)
    # its PID is the paper set's, not tuned and not marked: exported without a word
    assert main(["export", "c", "--controller", "pid", "--gains", str(gains), "--out",
                 str(tmp_path / "c")]) == 0
    assert _lines(capsys.readouterr().err) == []


def test_tuned_gains_that_meet_every_constraint_are_written_and_exported_as_before(
        tmp_path, monkeypatch, capsys):
    """The gate is not shut for good gains: the shipped tuned PID as the search's result."""
    values = copy.deepcopy(load_gains("paper").values)
    values["pid"] = load_gains("tuned").values["pid"]
    monkeypatch.setattr(T, "tune_all", lambda *args, **kwargs: values)
    out = tmp_path / "g.toml"
    assert main(["tune", "--controllers", "pid", "--out", str(out)]) == 0
    assert _lines(capsys.readouterr().err) == []
    text = out.read_text(encoding="utf-8")
    assert "# Constraints met by the tuned pid: stable, PM >= 45 deg" in text
    assert "1440 cost\n# evaluations per controller; cost" in text     # no budget note
    assert T.NOT_MET not in text and "NOT MET" not in text and T.constraints_not_met(out) == {}
    lines = {line.split(":")[0].strip("# "): line for line in text.splitlines()
             if line.startswith("#   ")}
    assert lines["pid"].endswith(", constraints met")
    assert lines["asmc"].endswith("not tuned (the paper set's gains), constraints not met")
    assert main(["export", "c", "--controller", "pid", "--gains", str(out), "--out",
                 str(tmp_path / "c")]) == 0
    assert _lines(capsys.readouterr().err) == []


def test_the_budget_is_spent_in_whole_generations(monkeypatch):
    assert [T.evaluations(b) for b in (24, 30, 47, 48, 1440)] == [24, 24, 24, 48, 1440]
    assert T.generations(1440) == 59
    monkeypatch.setattr(T.setup, "POPULATION", 5)              # read when called
    assert T.evaluations(24) == 20 and T.evaluations(3) == 5


# --- identify ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def step_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("logs") / "step.csv"
    write_log(path, log_from_result(simulate(load_scenario("step"), "pid")))
    return path


@pytest.fixture
def quick_fit(monkeypatch):
    """identify fits the upper breakpoint only (the files written are the same)."""
    import dtaas.identify.fit as fit
    monkeypatch.setattr(fit, "identify", functools.partial(fit.identify,
                                                           names=["valve.deadzone_upper"]))


def test_identify_names_its_report_after_out_and_creates_its_folder(step_log, tmp_path,
                                                                    quick_fit, capsys):
    folder = tmp_path / "not" / "yet"
    assert main(["identify", str(step_log), "--out", str(folder / "fit.toml")]) in (0, 4)
    assert sorted(p.name for p in folder.iterdir()) == ["fit-report.md", "fit-step.png",
                                                         "fit.toml"]
    report = (folder / "fit-report.md").read_bytes()
    assert main(["identify", str(step_log), "--out", str(folder / "x.toml")]) in (0, 4)
    assert sorted(p.name for p in folder.iterdir()) == [
        "fit-report.md", "fit-step.png", "fit.toml", "x-report.md", "x-step.png", "x.toml"]
    assert (folder / "fit-report.md").read_bytes() == report          # not overwritten
    text = (folder / "x-report.md").read_text(encoding="utf-8")
    assert text.startswith("# Identification: x.toml") and "![step.csv](x-step.png)" in text
    assert "wrote " + str(folder / "x.toml") + ", x-report.md, x-step.png to " in \
        capsys.readouterr().out


@pytest.mark.parametrize("existing", ["x.toml", "x-report.md", "x-step.png"])
def test_identify_refuses_before_the_fit_to_replace_any_file_it_would_write(
        step_log, tmp_path, capsys, existing):
    (tmp_path / existing).write_text("keep me")
    out = tmp_path / "x.toml"
    assert main(["identify", str(step_log), "--out", str(out)]) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and f"--out {out}:" in err[0] and "exists" in err[0]
    assert "--overwrite" in err[0] and existing in err[0]
    assert (tmp_path / existing).read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == [existing]


def test_a_report_that_is_a_folder_or_an_out_under_a_file_gets_one_line(step_log, tmp_path,
                                                                         capsys):
    (tmp_path / "fit-report.md").mkdir()
    (tmp_path / "plain").write_text("a file")
    for out, needle in ((tmp_path / "fit.toml", "fit-report.md is a folder; give a file name"),
                        (tmp_path / "plain" / "fit.toml", "cannot create the folder")):
        assert main(["identify", str(step_log), "--out", str(out)]) == 2
        err = _lines(capsys.readouterr().err)
        assert len(err) == 1 and needle in err[0], err
