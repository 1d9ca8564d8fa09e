"""Compiled and uncompiled closed loops agree: the same source run with numba and with
``NUMBA_DISABLE_JIT=1`` (plain Python, in a subprocess) gives the same positions, velocities,
pressures, spool positions, commands, measurements and controller diagnostics, within 1e-12
relative (in practice bit for bit), on every built-in scenario and controller.

The uncompiled loop takes about 0.4 ms per sample, so the default suite runs the first 1.2 s
of each scenario (the references start moving at 1 s) plus a short scenario that drives every
disturbance channel; ``-m slow`` runs every scenario at full length.

Run as a script (``python tests/test_parity.py CASES.json OUT.npz``) the file is the
subprocess's side: it simulates the cases and saves the arrays.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dtaas
from dtaas.params import Params

CONTROLLERS = ("pid", "smc", "asmc")
FIELDS = ("x", "v", "p1", "p2", "spool", "u", "x_meas", "surface", "disturbance_estimate",
          "nodes", "fault")
RTOL = 1e-12
SHORT_S = 1.2

# Every disturbance and fault channel, on and off within one second, after steps at 0.1 s.
DISTURBANCE_TOML = """
name = "parity-disturbances"
duration = 1.0
[reference]
frame = "cylinders"
front = { kind = "step", initial = 0.30, final = 0.34, time = 0.1 }
rear = { kind = "step", initial = 0.30, final = 0.26, time = 0.1 }
[[disturbance]]
channel = "force"
cylinder = "front"
shape = "pulse"
amplitude = -8000.0
start = 0.3
stop = 0.6
[[disturbance]]
channel = "command_offset"
cylinder = "rear"
shape = "pulse"
amplitude = 0.8
start = 0.2
stop = 0.5
[[disturbance]]
channel = "spool_offset"
cylinder = "both"
shape = "sine"
amplitude = 0.05
frequency = 4.0
start = 0.4
stop = 0.8
[[disturbance]]
channel = "leak"
cylinder = "both"
shape = "pulse"
amplitude = 5.0e-5
start = 0.5
stop = 0.9
[[disturbance]]
channel = "sensor_offset"
cylinder = "front"
shape = "step"
amplitude = 2.0e-4
start = 0.7
[[disturbance]]
channel = "sensor_noise"
cylinder = "rear"
shape = "pulse"
amplitude = 3.0
start = 0.6
stop = 0.7
[[disturbance]]
channel = "sensor_dropout"
cylinder = "rear"
shape = "pulse"
amplitude = 1.0
start = 0.75
stop = 0.78
[[disturbance]]
channel = "sensor_stuck"
cylinder = "front"
shape = "pulse"
amplitude = 1.0
start = 0.85
stop = 0.88
[[window]]
name = "all"
start = 0.0
band = 0.002
"""


def _scenario(case: dict):
    sc = dtaas.load_scenario(case["scenario"])
    if case.get("duration") is not None:
        sc = dataclasses.replace(sc, duration=case["duration"])
    return sc


def run_cases(cases: list[dict]) -> dict[str, np.ndarray]:
    """Simulate each case ``{scenario, duration, controller[, integrator]}``; arrays keyed
    ``i/field``."""
    from numba.core.registry import CPUDispatcher
    from dtaas.simulate import closed_loop
    out = {"compiled": np.array(isinstance(closed_loop, CPUDispatcher))}
    for i, case in enumerate(cases):
        params = Params().replace(simulation={"integrator": case.get("integrator", "dopri5")})
        r = dtaas.simulate(_scenario(case), case["controller"], params=params)
        for f in FIELDS:
            out[f"{i}/{f}"] = getattr(r, f)
    return out


def _uncompiled(cases: list[dict], tmp_path: Path) -> dict[str, np.ndarray]:
    case_file, out_file = tmp_path / "cases.json", tmp_path / "python.npz"
    case_file.write_text(json.dumps(cases))
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, __file__, str(case_file), str(out_file)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(out_file) as data:
        return {k: data[k] for k in data.files}


def _assert_parity(cases: list[dict], tmp_path: Path) -> dict[str, np.ndarray]:
    compiled = run_cases(cases)
    python = _uncompiled(cases, tmp_path)
    assert bool(compiled.pop("compiled")), "the loop under test is not numba-compiled"
    assert not bool(python.pop("compiled")), "NUMBA_DISABLE_JIT=1 did not disable numba"
    for key, ref in python.items():
        got = compiled[key]
        assert got.shape == ref.shape, key
        nan = np.isnan(ref)             # a sensor dropout measures NaN: in the same samples
        assert np.array_equal(np.isnan(got), nan), f"{key}: NaN in different samples"
        got, ref = got[~nan], ref[~nan]
        scale = max(float(np.max(np.abs(ref))), 1e-300)
        err = float(np.max(np.abs(got - ref))) / scale
        assert err <= RTOL, (f"{key}: compiled and uncompiled differ by {err:.3g} of the "
                             f"largest value (case {cases[int(key.split('/')[0])]})")
    # the cases must have exercised the loop: the rods moved
    assert max(float(np.ptp(v)) for k, v in python.items() if k.endswith("/x")) > 1e-3
    return python


def _short_cases(duration: float | None) -> list[dict]:
    return [{"scenario": name, "duration": duration, "controller": c}
            for name in dtaas.builtin_names() for c in CONTROLLERS]


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT", "0") != "0",
                    reason="needs the compiled loop in this process")
def test_compiled_matches_uncompiled_on_builtin_scenarios(tmp_path):
    """Every built-in scenario x PID, SMC, ASMC, first 1.2 s, default plant and sensors
    (noise and quantisation on: a one-ulp difference would flip a quantisation step)."""
    _assert_parity(_short_cases(SHORT_S), tmp_path)


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT", "0") != "0",
                    reason="needs the compiled loop in this process")
def test_compiled_matches_uncompiled_under_every_disturbance(tmp_path):
    """Every disturbance and sensor-fault channel (force, command and spool offsets, leak,
    sensor offset, noise burst, dropout, stuck sensor), each switching on and off; with both
    plant integrators (the adaptive default and fixed-step RK4)."""
    path = tmp_path / "parity-disturbances.toml"
    path.write_text(DISTURBANCE_TOML)
    cases = [{"scenario": str(path), "duration": None, "controller": c, "integrator": m}
             for c in CONTROLLERS for m in ("dopri5", "rk4")]
    runs = _assert_parity(cases, tmp_path)
    for i in range(len(cases)):     # the dropout reached the controllers' fault path
        assert np.isnan(runs[f"{i}/x_meas"]).any() and runs[f"{i}/fault"].max() == 1.0


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT", "0") != "0",
                    reason="needs the compiled loop in this process")
def test_compiled_matches_uncompiled_full_length(tmp_path):
    """Every built-in scenario at full length (about 2 minutes uncompiled)."""
    _assert_parity(_short_cases(None), tmp_path)


if __name__ == "__main__":
    cases_path, out_path = sys.argv[1], sys.argv[2]
    np.savez(out_path, **run_cases(json.loads(Path(cases_path).read_text())))
