"""Studies on a dask.distributed cluster (a real LocalCluster of two worker processes) give
the numbers of the local pool, bit for bit."""

from __future__ import annotations

import time

import pytest

from dtaas import Params, load_scenario
from dtaas import tuning as T
from dtaas.cli import main
from dtaas.control.gains import load_gains
from dtaas.robustness import robustness_study

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def scheduler():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def test_robustness_on_the_cluster_is_the_local_study(scheduler):
    sc, gains, base = load_scenario("target"), load_gains("tuned"), Params()
    local = robustness_study(sc, runs=4, seed=5, gains=gains, base=base, workers=2)
    remote = robustness_study(sc, runs=4, seed=5, gains=gains, base=base,
                              scheduler=scheduler)
    for key in ("values", "oscillation", "limit_cycles", "summary"):
        assert remote[key] == local[key], key


def test_tuning_on_the_cluster_is_the_local_tuning(scheduler, monkeypatch):
    monkeypatch.setattr(T.setup, "POPULATION", 5)
    local = T.tune("smc", budget=10, seed=3, workers=2)
    remote = T.tune("smc", budget=10, seed=3, scheduler=scheduler)
    assert remote == local


def test_robustness_command_takes_the_scheduler_from_the_environment(scheduler, tmp_path,
                                                                     monkeypatch, capsys):
    monkeypatch.setenv("DTAAS_SCHEDULER", scheduler)
    out = tmp_path / "rob"
    assert main(["robustness", "step", "--runs", "2", "--out", str(out)]) == 0
    assert (out / "summary.json").exists()


def test_a_scheduler_that_does_not_answer_is_a_one_line_error(tmp_path, capsys):
    t0 = time.monotonic()
    assert main(["robustness", "step", "--runs", "2", "--scheduler", "tcp://127.0.0.1:9",
                 "--out", str(tmp_path / "x")]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("dtaas")]
    assert len(err) == 1 and "no dask scheduler answers" in err[0]
    assert time.monotonic() - t0 < 30.0
