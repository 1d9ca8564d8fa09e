"""The batch runner: the same numbers whatever the number of workers, the same as a single
``simulate`` call, jobs in order, bad jobs reported without stopping the batch; and the
Monte Carlo parameter draws stay within the ranges of docs/model.md sec. 13."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

import dtaas
from dtaas.batch import (ARRAY_FIELDS, PERTURBATIONS, Job, perturbation_table,
                         perturbed_params, run_batch)
from dtaas.errors import InputError
from dtaas.limit_cycle import result_limit_cycle
from dtaas.metrics import result_metrics
from dtaas.params import Params


def _short(name: str, duration: float) -> dtaas.Scenario:
    """The first ``duration`` s of a built-in scenario, its metric windows clipped to it."""
    sc = dtaas.load_scenario(name)
    windows = tuple(dataclasses.replace(w, stop=min(w.stop, duration)) for w in sc.windows
                    if max(w.start) < duration)
    assert windows and windows[0].paper
    return dataclasses.replace(sc, duration=duration, windows=windows)


@pytest.fixture(scope="module")
def jobs() -> list[Job]:
    """Eight different jobs: scenarios, controllers, gains, seeds and perturbed plants."""
    rng = np.random.default_rng(2024)
    nominal = Params()
    target, step = _short("target", 2.0), _short("step", 1.5)
    return [
        Job(target, "asmc", perturbed_params(nominal, rng), "paper", 1, nominal),
        Job(target, "asmc", perturbed_params(nominal, rng), "paper", 2, nominal),
        Job(step, "pid", None, "paper", 3),
        Job(step, "smc", perturbed_params(nominal, rng), "tuned", 4),
        Job(target, "smc", None, "paper", None),
        Job(step, "asmc", perturbed_params(nominal, rng), "tuned", 5, nominal),
        Job(target, "pid", perturbed_params(nominal, rng), "paper", 6),
        Job(step, "asmc", None, "paper", 7),
    ]


def _same(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra["error"] is None and rb["error"] is None, (ra["error"], rb["error"])
        assert ra["metrics"] == rb["metrics"]          # every float exactly equal
        for f in ARRAY_FIELDS:
            assert np.array_equal(ra["arrays"][f], rb["arrays"][f]), f


def test_one_and_two_workers_give_identical_results(jobs):
    one = run_batch(jobs, workers=1, arrays=True)
    two = run_batch(jobs, workers=2, arrays=True, chunksize=1)
    _same(one, two)
    assert [r["index"] for r in two] == list(range(len(jobs)))
    # the jobs really differ: different plants, seeds and laws give different errors
    maes = {round(r["metrics"]["front"]["mean_abs_error_mm"], 9) for r in one}
    assert len(maes) == len(jobs)


def test_batch_equals_a_single_simulate_call(jobs):
    job = jobs[0]
    direct = dtaas.simulate(job.scenario, job.controller, params=job.params, gains=job.gains,
                            seed=job.seed, design_params=job.design_params)
    (res,) = run_batch([job], workers=1, arrays=True)
    assert res["metrics"] == result_metrics(direct)
    assert np.array_equal(res["arrays"]["x"], direct.x)
    assert np.array_equal(res["arrays"]["u"], direct.u)
    assert res["seed"] == 1 and res["gains"] == "paper" and res["controller"] == "asmc"


def test_batch_gives_the_limit_cycle_verdict_of_the_run():
    job = Job("step", "pid", None, "paper", 1)                  # holds from 2 s to 15 s
    direct = dtaas.simulate(dtaas.load_scenario(job.scenario), job.controller,
                            gains=job.gains, seed=job.seed)
    lc = result_limit_cycle(direct)
    (res,) = run_batch([job], workers=1)
    for i, cyl in enumerate(("front", "rear")):
        assert res["limit_cycle"][cyl] == {"oscillation_mm_s": lc.speed[i] * 1e3,
                                           "limit_cycle": bool(lc.cycling[i])}
        assert res["limit_cycle"][cyl]["oscillation_mm_s"] is not None


def test_chunking_does_not_change_results(jobs):
    a = run_batch(jobs[:4], workers=2, chunksize=3, arrays=True)
    b = run_batch(jobs[:4], workers=1, chunksize=1, arrays=True)
    _same(a, b)


def test_a_bad_job_is_reported_and_the_others_run():
    good = Job(_short("step", 1.2), "pid")
    seen = []
    out = run_batch([good, Job("no-such-scenario", "pid"), Job(good.scenario, "lqr"), good],
                    workers=1, progress=lambda done, total: seen.append((done, total)))
    assert out[0]["error"] is None and out[3]["error"] is None
    assert out[0]["metrics"] == out[3]["metrics"]
    assert "no-such-scenario" in out[1]["error"] and out[1]["metrics"] is None
    assert out[1]["limit_cycle"] is None and out[0]["limit_cycle"] is not None
    assert "lqr" in out[2]["error"] and out[2]["metrics"] is None
    assert seen[-1] == (4, 4)


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="workers"):
        run_batch([Job()], workers=0)


# the robustness ranges of docs/model.md sec. 13 around the nominal plant (absolute values)
NOMINAL_RANGES = {
    "fluid.density": (850.0, 900.0), "fluid.bulk_modulus": (0.7e9, 1.7e9),
    "supply.supply_pressure": (10.0e6, 21.0e6), "cylinder.dead_volume_cap": (1.0e-4, 5.0e-4),
    "cylinder.dead_volume_rod": (1.0e-4, 5.0e-4), "cylinder.internal_leakage": (0.0, 1.0e-12),
    "valve.discharge_coefficient": (0.6, 0.7), "valve.gradient_ratio": (0.5, 1.0),
    "valve.deadzone_lower": (-2.0, -0.5), "valve.deadzone_upper": (0.5, 2.0),
    "valve.spool_frequency": (10.0, 60.0), "platform.mass": (1500.0, 3000.0),
    "platform.cg_offset": (0.0, 0.3), "friction.coulomb": (300.0, 2000.0),
    "valve.port_area": (0.5 * Params().valve.port_area, 2.0 * Params().valve.port_area),
}


def _drawn(draws: list[Params], parameter: str) -> np.ndarray:
    table, key = parameter.split(".")
    return np.array([getattr(getattr(p, table), key) for p in draws])


def test_perturbed_params_stay_within_the_design_ranges():
    base = Params()
    draws = [perturbed_params(base, seed) for seed in range(200)]
    table = perturbation_table(base)
    assert [r["parameter"] for r in table] == list(NOMINAL_RANGES)
    for row in table:
        lo, hi = NOMINAL_RANGES[row["parameter"]]
        assert (row["from"], row["to"]) == pytest.approx((lo, hi), rel=1e-12, abs=1e-30)
        values = _drawn(draws, row["parameter"])
        span = 1e-12 * max(abs(lo), abs(hi))
        assert np.all(values >= lo - span) and np.all(values <= hi + span), row["parameter"]
        # the draws fill the range rather than sitting at one value
        assert values.max() - values.min() > 0.8 * (hi - lo), row["parameter"]
    for p in draws:     # the relief keeps its nominal margin above the supply
        assert p.supply.relief_pressure == pytest.approx(
            p.supply.supply_pressure * base.supply.relief_pressure / base.supply.supply_pressure)
        assert p.sensors == base.sensors and p.simulation == base.simulation
        assert p.cylinder.bore == base.cylinder.bore


def test_perturbed_params_are_drawn_around_the_base_plant():
    """Scale factors multiply the base value, offsets add to it; the rest is the base's."""
    base = Params().replace(platform={"mass": 2500.0, "cg_offset": -0.1},
                            fluid={"bulk_modulus": 0.9e9},
                            cylinder={"internal_leakage": 0.0, "bore": 0.09})
    draws = [perturbed_params(base, seed) for seed in range(200)]
    nominal = [perturbed_params(None, seed) for seed in range(200)]
    for p in PERTURBATIONS:
        name = f"{p.table}.{p.key}"
        b = getattr(getattr(base, p.table), p.key)
        lo, hi = sorted((b * p.low, b * p.high) if p.kind == "scale"
                        else (b + p.low, b + p.high))
        values = _drawn(draws, name)
        span = 1e-12 * max(abs(lo), abs(hi))
        assert np.all(values >= lo - span) and np.all(values <= hi + span), name
    mass = _drawn(draws, "platform.mass")
    assert mass.min() >= 2500.0 * 0.75 and mass.max() <= 2500.0 * 1.5
    assert mass.max() > 3000.0                               # beyond the nominal study's range
    assert not np.array_equal(mass, _drawn(nominal, "platform.mass"))
    assert np.all(_drawn(draws, "cylinder.internal_leakage") == 0.0)     # 0 scaled stays 0
    cg = _drawn(draws, "platform.cg_offset")
    assert cg.min() >= -0.3 and cg.max() <= 0.0 and cg.min() < -0.25     # offset, not scale
    assert all(p.cylinder.bore == 0.09 for p in draws)
    # the same seed gives the same factors on any base
    np.testing.assert_allclose(mass / 2500.0, _drawn(nominal, "platform.mass") / 2000.0,
                               rtol=1e-12)


def test_the_heavy_soft_draw_reaches_the_heavier_and_softer_plants():
    draws = [perturbed_params(None, seed, "heavy-soft") for seed in range(200)]
    expected = {"platform.mass": (2000.0, 3500.0), "platform.cg_offset": (0.2, 0.4),
                "fluid.bulk_modulus": (0.7e9, 1.0e9), "supply.supply_pressure": (14e6, 16e6)}
    for name, (lo, hi) in expected.items():
        values = _drawn(draws, name)
        assert values.min() >= lo * (1 - 1e-12) and values.max() <= hi * (1 + 1e-12), name
        assert values.max() - values.min() > 0.8 * (hi - lo), name
    rows = {r["parameter"]: r for r in perturbation_table(None, "heavy-soft")}
    assert (rows["platform.mass"]["from"], rows["platform.mass"]["to"]) == pytest.approx(
        (2000.0, 3500.0))
    # the other parameters are drawn as in the model's ranges, from the same stream
    same = _drawn(draws, "friction.coulomb")
    assert np.array_equal(same, _drawn([perturbed_params(None, s) for s in range(200)],
                                       "friction.coulomb"))
    with pytest.raises(InputError, match="draw 'soft' is not known; expected one of model"):
        perturbed_params(None, 0, "soft")


def test_a_draw_that_is_not_a_valid_plant_names_the_parameter():
    base = Params().replace(valve={"discharge_coefficient": 0.97})   # x 1.077 passes 1
    with pytest.raises(InputError, match=r"drawn around the base plant.*discharge_coefficient"):
        for seed in range(50):
            perturbed_params(base, seed)


def test_perturbed_params_are_reproducible_from_the_seed():
    assert perturbed_params(None, 5) == perturbed_params(Params(), np.random.default_rng(5))
    assert perturbed_params(None, 5) != perturbed_params(None, 6)


def test_a_scenario_by_name_by_file_or_as_object_gives_the_same_run(tmp_path):
    from importlib import resources
    text = resources.files("dtaas").joinpath("data", "scenarios", "step.toml").read_text("utf-8")
    path = tmp_path / "my-step.toml"
    path.write_text(text)
    jobs = [Job("step", "pid", seed=3), Job(str(path), "pid", seed=3),
            Job(dtaas.load_scenario("step"), "pid", seed=3), Job("step", "pid", seed=4)]
    out = run_batch(jobs, workers=1)
    assert all(r["error"] is None for r in out)
    assert out[0]["metrics"] == out[1]["metrics"] == out[2]["metrics"]
    assert out[3]["metrics"] != out[0]["metrics"]          # another noise seed


_PAGE_FAULTS_OF_THREE_RUNS = """
import resource, sys
from dtaas.batch import Job, _reuse_freed_memory, run_job
took = _reuse_freed_memory() if sys.argv[1] == "reuse" else None
run_job(Job("target", "asmc"))          # the first run: its pages are new anyway
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):
    run_job(Job("target", "asmc"))
print(took, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_workers_reuse_freed_memory_instead_of_faulting_in_new_pages():
    """A worker's next run reuses the freed arrays of the last: with glibc's default the
    12 MB of a 25 s run come back as fresh pages, about 2000 page faults per run."""
    def faults(mode: str) -> tuple[str, int]:
        out = subprocess.run([sys.executable, "-c", _PAGE_FAULTS_OF_THREE_RUNS, mode],
                             check=True, capture_output=True, text=True).stdout.split()
        return out[0], int(out[1])
    if not os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc"):
        pytest.skip("the memory-reuse setting is glibc's (mallopt)")
    took, reused = faults("reuse")
    _, fresh = faults("default")
    assert took == "True"
    assert reused < fresh / 5         # measured: 4 against 5925 (glibc 2.36)
