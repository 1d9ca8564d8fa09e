"""The exit codes of docs/outputs.md, asserted exactly: 3 when `report` wrote its results but a
controller raised faults, and 2 (one line, before any simulation, nothing touched) when an
``--out`` folder holds earlier results and ``--overwrite`` was not given."""

from __future__ import annotations

import importlib
import json
import re
from pathlib import Path

import pytest

from dtaas.cli import main

SCENARIOS = ("step", "step-large", "sine", "step-disturbance", "target", "target-disturbance")


def _messages(err: str) -> list[str]:
    """stderr without the note of a first run's compile."""
    return [line for line in err.splitlines()
            if not line.startswith("compiling the simulator")]


# --- 3: results written, but a controller raised faults ------------------------------------

def test_report_with_a_faulting_controller_writes_everything_and_ends_with_exit_code_3(
        tmp_path, capsys):
    """A PID whose valve stays closed (kp 1e-9 V/mm, no integral or derivative action) never
    follows a move: the tracking supervision trips on both rods in every scenario (each
    moves its rods by more than 20 mm). The paper SMC and ASMC raise none (the report of the
    paper gains ends with 0, tests/test_cli.py)."""
    gains = tmp_path / "closed.toml"
    gains.write_text("[pid]\nkp = 1e-9\nki = 0.0\nkd = 0.0\n", encoding="utf-8")
    out = tmp_path / "report"
    assert main(["report", "--gains", str(gains), "--out", str(out)]) == 3
    captured = capsys.readouterr()
    text = (out / "report.md").read_text()
    listed = 0
    for name in SCENARIOS:
        ctrl = json.loads((out / name / "metrics.json").read_text())["controllers"]
        assert (out / name / "tracking.png").is_file() and (out / name /
                                                            "trajectories.csv").is_file()
        for cyl in ("front", "rear"):
            assert [f["name"] for f in ctrl["pid"]["faults"][cyl]] == [
                "tracking error not decreasing"], (name, cyl)
            assert ctrl["smc"]["faults"][cyl] == [] and ctrl["asmc"]["faults"][cyl] == []
            listed += 1
        section = text.split(f"## {name} ")[1].split("\n## ")[0]
        assert "- FAULT pid front: tracking error not decreasing" in section, name
        assert "- FAULT pid rear: tracking error not decreasing" in section, name
    # the faults under the results on stdout, and one line on stderr with their count
    assert len(re.findall(r"^\S+: FAULT pid (front|rear): ", captured.out, re.M)) == listed
    assert "FAULT smc" not in captured.out and "FAULT asmc" not in captured.out
    assert _messages(captured.err)[-1] == (f"dtaas: controllers raised faults ({listed} listed "
                                           f"with the results); exit code 3")


# --- 2: --overwrite refused ----------------------------------------------------------------

# each command with an --out folder holding one of the files it writes (and, for report, a
# scenario folder of an earlier report)
REFUSED = {
    "run": (["run", "step", "--controller", "pid"], ["metrics.json"]),
    "report": (["report"], ["report.md", "step/metrics.json"]),
    "robustness": (["robustness", "step", "--runs", "2", "--workers", "1"], ["summary.json"]),
    "margins": (["margins", "--controllers", "pid"], ["margins.json"]),
}


@pytest.fixture
def no_simulation(monkeypatch):
    """A run started in this process fails the test (the refusal comes before any)."""
    def refuse(*args):
        raise AssertionError("a simulation ran before the --out folder was checked")
    monkeypatch.setattr(importlib.import_module("dtaas.simulate"), "closed_loop", refuse)


def _snapshot(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder``, hidden ones included: its bytes (None for a folder)."""
    return {str(p.relative_to(folder)): None if p.is_dir() else p.read_bytes()
            for p in sorted(folder.rglob("*"))}


@pytest.mark.parametrize("command", sorted(REFUSED))
def test_an_out_folder_with_earlier_results_is_refused_without_overwrite(command, tmp_path,
                                                                         no_simulation, capsys):
    """docs/reliability.md sec. 2: exit code 2, one line naming the folder, what it holds and
    --overwrite, and the earlier files byte for byte as they were (nothing added)."""
    argv, earlier = REFUSED[command]
    out = tmp_path / "earlier"
    for i, name in enumerate(earlier):
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_bytes(f"earlier result {i}\n".encode())
    before = _snapshot(out)
    assert main([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    shown = ", ".join(sorted(Path(name).parts[0] for name in earlier))
    assert _messages(captured.err) == [f"dtaas: error: --out {out}: holds earlier results "
                                       f"({shown}); choose another folder or pass --overwrite"]
    assert "Traceback" not in captured.err and captured.out == ""
    assert _snapshot(out) == before
