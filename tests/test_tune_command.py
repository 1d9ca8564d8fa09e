"""`dtaas tune`: the tuning as a command (progress, no overwrite without asking, Ctrl-C)."""

from __future__ import annotations

import pytest

from dtaas import tuning as T
from dtaas.cli import main
from dtaas.control.gains import load_gains


def _stderr_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines()
            if not line.startswith("compiling the simulator")]


def test_tune_writes_a_gain_file_that_says_how_to_regenerate_it(tmp_path, monkeypatch, capsys):
    """A tiny population and budget: a complete gain file whose tuned section differs from
    the paper's, whose header holds the command, and one progress line per generation. So
    small a budget misses constraints: the file is written only with --allow-violations
    (exit code 5; tests/test_outputs_keep_word.py)."""
    monkeypatch.setattr(T.setup, "POPULATION", 5)
    out = tmp_path / "g.toml"
    assert main(["tune", "--controllers", "pid", "--budget", "24", "--seed", "3",
                 "--out", str(out), "--allow-violations"]) == 5
    gains, paper = load_gains(out), load_gains("paper")
    assert gains.values["smc"] == paper.values["smc"]            # not tuned: the paper set
    assert any(gains.values["pid"][k] != paper.values["pid"][k] for k in T.file_keys("pid"))
    header = out.read_text().splitlines()
    assert (f"# Regenerate: dtaas tune --controllers pid --budget 24 --seed 3 --out {out} "
            "--overwrite --allow-violations") in header
    err = _stderr_lines(capsys)
    assert sum(" generation " in line for line in err) == 24 // 5 - 1


def test_tune_refuses_to_replace_a_file_before_any_work(tmp_path, capsys):
    out = tmp_path / "g.toml"
    out.write_text("keep me")
    assert main(["tune", "--out", str(out)]) == 2
    err = _stderr_lines(capsys)
    assert len(err) == 1 and "--overwrite" in err[0]
    assert out.read_text() == "keep me"


def test_an_interrupted_tuning_writes_nothing_and_says_how_far_it_got(tmp_path, monkeypatch,
                                                                     capsys):
    def interrupted(*args, on_generation=None, **kwargs):
        on_generation("smc", 7, 59, -0.9)
        raise KeyboardInterrupt
    monkeypatch.setattr(T, "tune_all", interrupted)
    out = tmp_path / "g.toml"
    assert main(["tune", "--out", str(out)]) == 130
    err = _stderr_lines(capsys)
    assert len(err) == 1 and "interrupted at smc generation 7/59" in err[0]
    assert "nothing written" in err[0] and not out.exists()


@pytest.mark.parametrize("bad", [["--controllers", "pid,lqr"], ["--budget", "3"]])
def test_tune_rejects_bad_options_in_one_line(tmp_path, capsys, bad):
    assert main(["tune", *bad, "--out", str(tmp_path / "g.toml")]) == 2
    assert not (tmp_path / "g.toml").exists()
