"""Studies on a dask.distributed cluster (a real LocalCluster of two worker processes) give
the numbers of the local pool, bit for bit; ``DTAAS_SCHEDULER`` sends a command's runs to
that scheduler (docs/scaling.md)."""

from __future__ import annotations

import pytest

from dtaas import Params, load_scenario
from dtaas import tuning as T
from dtaas.cli import main
from dtaas.control.gains import load_gains
from dtaas.robustness import robustness_study

distributed = pytest.importorskip("distributed")
from distributed.diagnostics.plugin import SchedulerPlugin  # noqa: E402


class _FinishedRuns(SchedulerPlugin):
    """Remembers the batch chunks (tasks of ``dtaas.batch._run_chunk``) whose results reached
    the scheduler."""

    name = "dtaas-finished-runs"

    def __init__(self) -> None:
        self.keys: set[str] = set()

    def transition(self, key, start, finish, *args, **kwargs) -> None:
        if finish == "memory" and str(key).startswith("_run_chunk"):
            self.keys.add(str(key))


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster: its scheduler runs in this process, its two workers in their own."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        yield cluster


def _on_scheduler(cluster, f):
    """``f(scheduler)`` run on the scheduler's event loop (its state is not shared across
    threads)."""
    async def call():
        return f(cluster.scheduler)
    return cluster.sync(call)


def test_robustness_on_the_cluster_is_the_local_study(cluster):
    sc, gains, base = load_scenario("target"), load_gains("tuned"), Params()
    local = robustness_study(sc, runs=4, seed=5, gains=gains, base=base, workers=2)
    remote = robustness_study(sc, runs=4, seed=5, gains=gains, base=base,
                              scheduler=cluster.scheduler_address)
    for key in ("values", "oscillation", "limit_cycles", "summary"):
        assert remote[key] == local[key], key


def test_tuning_on_the_cluster_is_the_local_tuning(cluster, monkeypatch):
    monkeypatch.setattr(T.setup, "POPULATION", 5)
    local = T.tune("smc", budget=10, seed=3, workers=2)
    remote = T.tune("smc", budget=10, seed=3, scheduler=cluster.scheduler_address)
    assert remote == local


def test_robustness_command_runs_on_the_scheduler_of_the_environment(cluster, tmp_path,
                                                                     monkeypatch):
    """With DTAAS_SCHEDULER and no --scheduler, the runs are tasks of that scheduler (on the
    local pool it would see none), and the study is the local one."""
    plugin = _FinishedRuns()
    _on_scheduler(cluster, lambda s: s.add_plugin(plugin))
    try:
        monkeypatch.setenv("DTAAS_SCHEDULER", cluster.scheduler_address)
        out = tmp_path / "rob"
        assert main(["robustness", "step", "--runs", "2", "--out", str(out)]) == 0
        finished = _on_scheduler(cluster, lambda s: len(plugin.keys))
    finally:
        _on_scheduler(cluster, lambda s: s.remove_plugin(name=plugin.name))
    assert finished >= 1
    monkeypatch.delenv("DTAAS_SCHEDULER")
    assert main(["robustness", "step", "--runs", "2", "--workers", "1", "--out",
                 str(tmp_path / "local")]) == 0
    assert ((out / "runs.csv").read_bytes()
            == (tmp_path / "local" / "runs.csv").read_bytes())


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("dtaas")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_scheduler_in_the_environment_that_does_not_answer_is_a_one_line_error(
        tmp_path, monkeypatch, capsys):
    """Nothing listens on port 9 (discard): the command names the address from the
    environment and ends with exit code 2, writing nothing."""
    monkeypatch.setenv("DTAAS_SCHEDULER", "tcp://127.0.0.1:9")
    out = tmp_path / "x"
    assert main(["robustness", "step", "--runs", "2", "--out", str(out)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("dtaas: error: --scheduler tcp://127.0.0.1:9: no dask scheduler "
                           "answers there ("), line
    assert not out.exists() or not any(out.iterdir())


def test_the_scheduler_gets_10_s_to_answer(tmp_path, monkeypatch, capsys):
    """docs/scaling.md: a scheduler that does not answer within 10 s is an error. The client
    is asked for that timeout (checked without waiting for it), and its timeout is the same
    one-line error."""
    asked = []

    def client(address, timeout=None, **kwargs):
        asked.append((address, timeout))
        raise TimeoutError("no answer")

    monkeypatch.setattr(distributed, "Client", client)
    assert main(["robustness", "step", "--runs", "2", "--scheduler", "tcp://127.0.0.1:8786",
                 "--out", str(tmp_path / "x")]) == 2
    assert asked == [("tcp://127.0.0.1:8786", "10s")]
    assert _one_error_line(capsys.readouterr().err) == (
        "dtaas: error: --scheduler tcp://127.0.0.1:8786: no dask scheduler answers there "
        "(TimeoutError)")
