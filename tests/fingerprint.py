"""The regression fingerprint: what the compiled model and the shipped runs give, stored.

Two parts, both in ``tests/data/fingerprint.json`` and checked by ``tests/test_fingerprint.py``:

- the **plant probe**: the compiled truth-model derivative (:func:`dtaas.plant.model.rhs`) at
  ``PROBES`` seeded states, commands and disturbances spread over every branch of the model
  (end stops, relief, cavitation, Stribeck friction, valve saturation and dead zone, leaks,
  supply drop, stuck spool), at full precision: any change of a parameter's effect moves it;
- the **runs**: every built-in scenario (the paper's and the fault scenarios) with every
  built-in law and both shipped gain sets on the nominal plant (sensor noise on, its default
  seed): a SHA-256 of the trajectories (bit for bit) and the metrics at full precision.

A change that moves them must update them on purpose, with the reason in the commit:
``python tests/fingerprint.py --update`` (docs/testing.md).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

import dtaas
from dtaas.control.layout import KINDS
from dtaas.experiment import metrics_document
from dtaas.params import Params
from dtaas.plant.layout import (D_CMD_OFFSET, D_FORCE, D_LEAK, D_LEAK_SCALE, D_SPOOL_OFFSET,
                                D_SPOOL_STUCK, D_SUPPLY_DROP, N_CYL_STATE, N_DIST, N_STATE,
                                P1, P2, V, X, XV, XVD, pack)
from dtaas.plant.model import rhs

STORE = Path(__file__).parent / "data" / "fingerprint.json"
GAIN_SETS = ("paper", "tuned")
LAWS = tuple(KINDS)
PROBES = 128
PROBE_SEED = 20261224
RUN_ARRAYS = ("t", "x", "v", "p1", "p2", "spool", "u", "x_meas", "p1_meas", "p2_meas",
              "surface", "disturbance_estimate", "nodes", "fault")


def scenarios() -> list[str]:
    """Every built-in scenario: the paper's, then the fault scenarios."""
    return dtaas.builtin_names() + dtaas.builtin_names("faults")


def probe_inputs(params: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded states (P, 12), commands (P, 2) [V] and disturbances (P, 2, N_DIST) covering the
    model's branches: rods beyond both end stops, pressures from below cavitation to above
    relief, speeds around the Stribeck velocity, spool beyond full opening, commands beyond
    saturation, and each disturbance channel on in about a third of the probes."""
    rng = np.random.default_rng(PROBE_SEED)
    stroke, relief = params.cylinder.stroke, params.supply.relief_pressure
    v_st = params.friction.stribeck_velocity
    y = np.empty((PROBES, N_STATE))
    for i in range(2):
        o = i * N_CYL_STATE
        y[:, o + X] = rng.uniform(-0.01, stroke + 0.01, PROBES)
        y[:, o + V] = np.where(rng.random(PROBES) < 0.5, rng.uniform(-3, 3, PROBES) * v_st,
                               rng.uniform(-0.3, 0.3, PROBES))
        y[:, o + P1] = rng.uniform(-0.2e6, 1.1 * relief, PROBES)
        y[:, o + P2] = rng.uniform(-0.2e6, 1.1 * relief, PROBES)
        y[:, o + XV] = rng.uniform(-1.2, 1.2, PROBES)
        y[:, o + XVD] = rng.uniform(-60.0, 60.0, PROBES)
    u = rng.uniform(-12.0, 12.0, (PROBES, 2))
    dist = np.zeros((PROBES, 2, N_DIST))
    ranges = {D_FORCE: (-2e4, 2e4), D_CMD_OFFSET: (-1.0, 1.0), D_SPOOL_OFFSET: (-0.2, 0.2),
              D_LEAK: (0.0, 1e-4), D_SUPPLY_DROP: (0.0, 0.6), D_LEAK_SCALE: (0.0, 20.0)}
    for channel, (lo, hi) in ranges.items():
        on = rng.random((PROBES, 2)) < 1.0 / 3.0
        dist[:, :, channel] = np.where(on, rng.uniform(lo, hi, (PROBES, 2)), 0.0)
    dist[:, :, D_SPOOL_STUCK] = rng.random((PROBES, 2)) < 0.1
    return y, u, dist


def plant_probe(params: Params | None = None) -> np.ndarray:
    """The compiled derivative (P, 12) at :func:`probe_inputs` (SI units per state)."""
    params = params or Params()
    k = pack(params)
    y, u, dist = probe_inputs(params)
    out = np.zeros((PROBES, N_STATE))
    for j in range(PROBES):
        rhs(y[j].copy(), u[j].copy(), np.ascontiguousarray(dist[j]), k, out[j])
    return out


def run_digest(result) -> str:
    """SHA-256 of a run's trajectories, as float64 bytes in a fixed order."""
    digest = hashlib.sha256()
    for name in RUN_ARRAYS:
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(getattr(result, name), dtype="<f8").tobytes())
    return digest.hexdigest()


def _numbers(tree: dict, prefix: str = "") -> dict:
    """The numeric leaves of a metrics tree, by their path ("windows/step/front/iae_mm_s")."""
    out = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_numbers(value, path + "/"))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[path] = float(value)
    return out


def runs(gain_sets=GAIN_SETS, laws=LAWS, names=None) -> dict:
    """``{"gains/scenario/law": {"sha256": ..., "metrics": {...}}}`` for the shipped runs."""
    params = Params()
    out = {}
    for gains in gain_sets:
        gain_set = dtaas.load_gains(gains)
        for name in names or scenarios():
            sc = dtaas.load_scenario(name)
            results = {law: dtaas.simulate(sc, law, params=params, gains=gain_set)
                       for law in laws}
            doc = metrics_document(sc, results)
            for law, r in results.items():
                out[f"{gains}/{name}/{law}"] = {"sha256": run_digest(r),
                                                "metrics": _numbers(doc["controllers"][law])}
    return out


def compute() -> dict:
    return {"plant_probe": plant_probe().tolist(), "runs": runs()}


def load() -> dict:
    return json.loads(STORE.read_text())


def main(argv: list[str]) -> int:
    if argv != ["--update"]:
        print("usage: python tests/fingerprint.py --update   (rewrites "
              f"{STORE.relative_to(Path.cwd()) if STORE.is_relative_to(Path.cwd()) else STORE})",
              file=sys.stderr)
        return 2
    new = compute()
    if STORE.exists():
        old = load()
        moved = [key for key, run in new["runs"].items()
                 if old["runs"].get(key, {}).get("sha256") != run["sha256"]]
        probe = not np.array_equal(np.array(old["plant_probe"]), np.array(new["plant_probe"]))
        print(f"plant probe {'changed' if probe else 'unchanged'}; {len(moved)} of "
              f"{len(new['runs'])} runs changed" + (": " + ", ".join(moved) if moved else ""))
    STORE.write_text(json.dumps(new, indent=1, sort_keys=True) + "\n")
    print(f"wrote {STORE.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
