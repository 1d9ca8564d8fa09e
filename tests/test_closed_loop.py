"""Closed loop with the paper's gains: the paper's ranking on its metric, and saturation."""

import numpy as np
import pytest

from dtaas import Params, load_gains, load_scenario
from dtaas.experiment import CONTROLLERS, metrics_document, run_controllers
from dtaas.metrics import PRIMARY_KEYS
from dtaas.plant.layout import CYLINDERS

PARAMS = Params()
PAPER = load_gains("paper")


@pytest.fixture(scope="module")
def documents():
    docs = {}
    for name in ("step", "sine", "step-disturbance", "target", "target-disturbance",
                 "step-large"):
        sc = load_scenario(name)
        results = run_controllers(sc, CONTROLLERS, params=PARAMS, gains=PAPER)
        docs[name] = (sc, results, metrics_document(sc, results))
    return docs


# the paper's metric for each figure (docs/scenarios.md): mean absolute error for Figs. 5, 6, 9;
# maximum absolute error after the disturbance for Figs. 7 and 10
EXPECTED_METRIC = {"step": "mean_abs_error_mm", "sine": "mean_abs_error_mm",
                   "target": "mean_abs_error_mm", "step-disturbance": "max_abs_error_mm",
                   "target-disturbance": "max_abs_error_mm"}


@pytest.mark.parametrize("name", list(EXPECTED_METRIC))
@pytest.mark.parametrize("cylinder", CYLINDERS)
def test_paper_ranking_asmc_better_than_smc_better_than_pid(documents, name, cylinder):
    sc, _, doc = documents[name]
    key = PRIMARY_KEYS[sc.paper_window().primary]
    assert key == EXPECTED_METRIC[name]
    pid, smc, asmc = (doc["controllers"][c][cylinder][key] for c in CONTROLLERS)
    assert asmc < smc < pid, f"{name} {cylinder}: PID {pid:.3f}, SMC {smc:.3f}, ASMC {asmc:.3f}"


def test_disturbance_windows_are_the_paper_windows(documents):
    assert documents["step-disturbance"][0].paper_window().start == (8.0, 8.0)
    w = documents["target-disturbance"][0].paper_window()
    assert (w.name, w.start, w.stop) == ("leak", (14.0, 14.0), 18.0)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_step_large_no_overshoot_beyond_5_percent_and_no_end_stop(documents, controller):
    sc, results, doc = documents["step-large"]
    r = results[controller]
    for i, cyl in enumerate(CYLINDERS):
        assert doc["controllers"][controller][cyl]["overshoot_percent"] <= 5.0
        assert doc["controllers"][controller][cyl]["settled"]
    stroke = PARAMS.cylinder.stroke
    assert r.x.min() > 0.0 and r.x.max() < stroke      # never touches an end stop
    assert np.all(np.isfinite(r.p1)) and np.all(np.isfinite(r.p2))


def test_step_large_saturates_the_valve(documents):
    """step-large exists to test saturation: every controller must hit the +10 V limit."""
    _, results, _ = documents["step-large"]
    for r in results.values():
        assert np.max(r.u) == pytest.approx(10.0)


def test_asmc_observer_follows_the_injected_spool_shift(documents):
    from dtaas.metrics import disturbance_speed_equivalents
    _, results, _ = documents["step-disturbance"]
    r = results["asmc"]
    injected = disturbance_speed_equivalents(r)["spool_offset"]   # its only speed channel
    late = (r.t >= 9.0) & (r.t < 10.0)             # last second of the null shift
    for i in range(2):
        err = np.mean(np.abs(r.disturbance_estimate[late, i] - injected[late, i]))
        assert err < 0.2 * np.mean(np.abs(injected[late, i]))


def test_pressures_stay_below_relief_and_physical(documents):
    relief = PARAMS.supply.relief_pressure
    for _, results, _ in documents.values():
        for r in results.values():
            assert r.p1.max() < 1.05 * relief and r.p2.max() < 1.05 * relief
            assert r.p1.min() > -1e5 and r.p2.min() > -1e5


@pytest.fixture(scope="module")
def tuned_documents():
    tuned = load_gains("tuned")
    docs = {}
    for name in ("step-disturbance", "target-disturbance", "target"):
        sc = load_scenario(name)
        docs[name] = metrics_document(sc, run_controllers(sc, CONTROLLERS, params=PARAMS,
                                                          gains=tuned))
    return docs


@pytest.mark.parametrize("cylinder", CYLINDERS)
def test_tuned_gains_the_claims_of_paper_deviations_md(tuned_documents, cylinder):
    """docs/paper-deviations.md reports, for the tuned set (margins on the truth model, the
    drawn-plant and tail checks, active damping, the ASMC with composite adaptation): the
    ASMC has the smallest error of the three on `step-disturbance` and `target-disturbance`,
    where on `target-disturbance` the paper's order ASMC < SMC < PID holds, and the SMC the
    smallest on `target`, where the ASMC has the largest, on both cylinders."""
    for name, first, last in (("step-disturbance", "asmc", None),
                              ("target-disturbance", "asmc", "pid"),
                              ("target", "smc", "asmc")):
        doc = tuned_documents[name]
        key = PRIMARY_KEYS[doc["controllers"]["asmc"]["primary"]]
        values = {c: doc["controllers"][c][cylinder][key] for c in CONTROLLERS}
        order = sorted(CONTROLLERS, key=values.get)
        assert order[0] == first and last in (None, order[-1]), (name, values)
