"""The batch runner: the same numbers whatever the number of workers, the same as a single
``simulate`` call, jobs in order, bad jobs reported without stopping the batch; and the
Monte Carlo parameter draws stay within the ranges of model.md sec. 4."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

import dtaas
from dtaas.batch import (ARRAY_FIELDS, PERTURBATION_RANGES, RATED_FLOW_SCALE, Job,
                         perturbed_params, run_batch)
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
    assert "lqr" in out[2]["error"] and out[2]["metrics"] is None
    assert seen[-1] == (4, 4)


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="workers"):
        run_batch([Job()], workers=0)


def test_perturbed_params_stay_within_the_design_ranges():
    base = Params()
    draws = [perturbed_params(base, seed) for seed in range(200)]
    for (table, key), (lo, hi) in PERTURBATION_RANGES.items():
        values = np.array([getattr(getattr(p, table), key) for p in draws])
        assert np.all(values >= lo) and np.all(values <= hi), (table, key)
        # the draws fill the range rather than sitting at one value
        assert values.max() - values.min() > 0.8 * (hi - lo), (table, key)
    scale = np.array([p.valve.port_area for p in draws]) / base.valve.port_area
    assert scale.min() >= RATED_FLOW_SCALE[0] and scale.max() <= RATED_FLOW_SCALE[1]
    for p in draws:     # the relief keeps its nominal margin above the supply
        assert p.supply.relief_pressure == pytest.approx(
            p.supply.supply_pressure * base.supply.relief_pressure / base.supply.supply_pressure)
        assert p.sensors == base.sensors and p.simulation == base.simulation
        assert p.cylinder.bore == base.cylinder.bore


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
    took, reused = faults("reuse")
    _, fresh = faults("default")
    assert took == "True"
    assert fresh > 3 * 1000 and reused < fresh / 5
