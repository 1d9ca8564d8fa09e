"""Monte Carlo robustness study: common plants and noise, reproducible, any worker count."""

import json

import numpy as np
import pytest

from dtaas import Params, load_gains, load_scenario, simulate
from dtaas.cli import main
from dtaas.metrics import result_metrics
from dtaas.robustness import draw_plants, robustness_study

P = Params()


def test_study_is_reproducible_and_independent_of_the_worker_count():
    sc = load_scenario("step", P)
    kw = dict(runs=3, seed=5, gains=load_gains("paper"), base=P)
    one = robustness_study(sc, workers=1, **kw)
    two = robustness_study(sc, workers=2, **kw)
    assert one["values"] == two["values"] and one["summary"] == two["summary"]
    assert not one["errors"]


def test_every_controller_meets_the_same_plant_and_noise_and_the_nominal_design_model():
    sc = load_scenario("step", P)
    study = robustness_study(sc, ("pid", "asmc"), runs=2, seed=3, gains=load_gains("paper"),
                             base=P, workers=1)
    plants = draw_plants(P, 2, 3)
    assert plants[0] != plants[1]                             # the draws differ per run
    for c in ("pid", "asmc"):
        direct = simulate(sc, c, params=plants[1], design_params=P, seed=3 + 1)
        value = study["values"][c]["front"][1]
        assert value == result_metrics(direct)["front"]["mean_abs_error_mm"]   # the same run
        err = np.mean(np.abs(direct.error[direct.t >= 1.0, 0])) * 1e3   # numpy's summation
        assert value == pytest.approx(err, rel=1e-12)
    shares = [study["summary"][c]["front"]["best_share"] for c in ("pid", "asmc")]
    assert sum(shares) == 1.0


def test_robustness_command_writes_runs_summary_and_figure(tmp_path):
    out = tmp_path / "rob"
    assert main(["robustness", "step", "--runs", "2", "--workers", "1", "--out",
                 str(out)]) == 0
    header = (out / "runs.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "run" and "fluid.bulk_modulus" in header
    assert "asmc_rear_mean_abs_error_mm" in header
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 2 and set(summary["summary"]) == {"pid", "smc", "asmc"}
    assert (out / "robustness.png").stat().st_size > 10_000
