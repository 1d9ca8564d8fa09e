"""`dtaas margins`: the tuning's margins per operating point, as a table, JSON and figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dtaas import Params
from dtaas import linear as L
from dtaas.cli import main
from dtaas.control.gains import load_gains
from dtaas.margins import margin_rows
from dtaas.tuning import GM_MIN_DB, design_margins


def test_margins_command_writes_what_the_tuning_checks(tmp_path, capsys):
    """The paper PID misses the 6 dB gain margin at the front cylinder's load resonance
    (5.2 dB): the command says so, and its JSON holds the tuning's own numbers."""
    out = tmp_path / "m"
    assert main(["margins", "--controllers", "pid", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "margins.json").read_text())
    rows = doc["controllers"]["pid"]
    assert len(rows) == len(L.operating_points()) == 8
    worst, _ = design_margins("pid", load_gains("paper").values["pid"])
    assert min(r["gain_margin_db"] for r in rows) == pytest.approx(worst.gain_margin_db)
    assert worst.gain_margin_db < GM_MIN_DB
    failing = [r for r in rows if not r["meets"]]
    assert failing and all(r["operating_point"].startswith("front") for r in failing)
    for r in rows:
        line = next(ln for ln in printed.splitlines() if ln.startswith(r["operating_point"]))
        assert line.rstrip().endswith("yes") is r["meets"], line
        assert (f"NO: GM {r['gain_margin_db']:.1f} < 6 dB" in line) is (not r["meets"]), line
    for name in ("bode-pid.png", "nyquist-pid.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_design_params_change_what_the_laws_believe(tmp_path):
    """A design model whose valve flows 1.5 times less than the plant's: the SMC divides by
    a smaller g, so its loop gain on the plant rises by 1.5 and its gain margin falls by
    about 3.5 dB."""
    design = tmp_path / "design.toml"
    plant = Params()
    design.write_text(f"[valve]\nport_area = {plant.valve.port_area / 1.5!r}\n")
    values = load_gains("paper").values["smc"]
    own = margin_rows("smc", values, plant)
    believed = margin_rows("smc", values, plant, Params().replace(
        valve={"port_area": plant.valve.port_area / 1.5}))
    for a, b in zip(own, believed):
        assert a["gain_margin_db"] - b["gain_margin_db"] == pytest.approx(3.52, abs=0.3)
    assert main(["margins", "--controllers", "smc", "--design-params", str(design),
                 "--out", str(tmp_path / "o")]) == 0
    doc = json.loads((tmp_path / "o" / "margins.json").read_text())
    assert [r["gain_margin_db"] for r in doc["controllers"]["smc"]] == pytest.approx(
        [r["gain_margin_db"] for r in believed])


def test_margins_command_rejects_an_unknown_controller(tmp_path, capsys):
    assert main(["margins", "--controllers", "pid,lqr", "--out", str(tmp_path / "x")]) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines()
           if not line.startswith("compiling the simulator")]
    assert len(err) == 1 and "'lqr'" in err[0] and "pid, smc, asmc" in err[0]
    assert not (tmp_path / "x" / "margins.json").exists()


def test_the_frequency_grid_resolves_the_resonance():
    """The 2000-point grid the margins use gives the margins of a ten times finer one."""
    params = Params()
    values = load_gains("tuned").values["asmc"]
    op = L.operating_points(params)[0]
    coarse = L.fast_margins("asmc", values, params, op)
    omega = L.frequency_grid(params.simulation.sample_time, 20 * L.FREQUENCY_POINTS)
    loop = L.loop_transfer("asmc", values, params, op)
    z = np.exp(1j * omega * params.simulation.sample_time)
    pm, gm, _, _ = L.margins_from_response(loop(z), omega)
    assert coarse.gain_margin_db == pytest.approx(gm, abs=0.01)
    assert coarse.phase_margin_deg == pytest.approx(pm, abs=0.01)
