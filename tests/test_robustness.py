"""Monte Carlo robustness study: common plants and noise, reproducible, any worker count."""

import json

import numpy as np
import pytest

from dtaas import Params, load_gains, load_scenario, simulate
from dtaas.cli import main
from dtaas.limit_cycle import LIMIT_SPEED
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


def test_robustness_command_writes_runs_summary_and_figure(tmp_path, capsys):
    out = tmp_path / "rob"
    assert main(["robustness", "step", "--runs", "2", "--workers", "1", "--out",
                 str(out)]) == 0
    header = (out / "runs.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "run" and "fluid.bulk_modulus" in header
    assert "asmc_rear_mean_abs_error_mm" in header
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 2 and set(summary["summary"]) == {"pid", "smc", "asmc"}
    prov = summary["provenance"]
    assert prov["scenario"]["name"] == "step" and prov["dtaas_version"]
    assert prov["gains"]["name"] == "paper" and prov["seed"] == 0
    # not on a terminal: plain progress lines, no carriage returns, the last at the end
    err = capsys.readouterr().err
    assert "\r" not in err and err.strip().splitlines()[-1] == "6/6 runs"
    assert (out / "robustness.png").stat().st_size > 10_000


def test_summary_counts_limit_cycles_apart_and_never_ranks_them_best():
    from dtaas.robustness import summarise
    values = {"pid": {"front": [1.0, 2.0, 3.0, None], "rear": [1.0, 1.0, 1.0, 1.0]},
              "asmc": {"front": [2.0, 0.5, 0.1, 1.0], "rear": [2.0, 2.0, 2.0, 2.0]}}
    cycles = {"pid": {"front": [False, True, False, None], "rear": [False] * 4},
              "asmc": {"front": [False] * 4, "rear": [False, False, True, False]}}
    s = summarise(values, cycles, ("pid", "asmc"))
    assert s["pid"]["front"]["limit_cycles"] == 1 and s["pid"]["rear"]["limit_cycles"] == 0
    assert s["asmc"]["rear"]["limit_cycles"] == 1
    # healthy: run 1 of the PID (its front cycles) is left out, on both of its rods
    assert s["pid"]["front"]["max"] == 3.0 and s["pid"]["front"]["median"] == 2.0
    assert s["pid"]["front"]["max_all"] == 3.0 and s["pid"]["front"]["median_all"] == 2.0
    # the ASMC's run 2 (its rear cycles) is left out of its front's healthy statistics
    assert s["asmc"]["front"]["median"] == 1.0 and s["asmc"]["front"]["median_all"] == 0.75
    assert s["pid"]["front"]["without_value"] == 1
    # front: run 0 the PID; run 1 the PID cycles: the ASMC; run 2 the ASMC cycles (on its
    # rear): the PID, though the ASMC's front error is smaller; run 3 no PID value: the ASMC
    assert s["pid"]["front"]["best_share"] == 2 / 4 and s["asmc"]["front"]["best_share"] == 2 / 4
    # rear: the PID's 1.0 beats 2.0 except in run 1, where its front cycles
    assert s["pid"]["rear"]["best_share"] == 3 / 4 and s["asmc"]["rear"]["best_share"] == 1 / 4


def test_a_controller_in_a_limit_cycle_is_counted_by_the_study():
    """A PID with twenty times the paper's gain cycles on every plant; its runs are counted,
    and it is never the best on a plant, though its error would be the smallest."""
    import copy

    from dtaas.control.gains import GainSet
    values = copy.deepcopy(load_gains("paper").values)
    values["pid"].update(kp=4.0, kd=0.0)
    sc = load_scenario("step-disturbance", P)
    runs = 3
    study = robustness_study(sc, ("pid", "smc"), runs=runs, seed=1,
                             gains=GainSet("hot", values), base=P, workers=1)
    pid, smc = study["summary"]["pid"], study["summary"]["smc"]
    cycling = [any(study["limit_cycles"]["pid"][cyl][i] for cyl in ("front", "rear"))
               for i in range(runs)]
    assert 1 <= sum(cycling) < runs              # the hot PID cycles on some drawn plants
    for cyl in ("front", "rear"):
        verdicts = study["limit_cycles"]["pid"][cyl]
        assert pid[cyl]["limit_cycles"] == sum(verdicts) and smc[cyl]["limit_cycles"] == 0
        for v, speed in zip(verdicts, study["oscillation"]["pid"][cyl]):
            assert v == (speed > LIMIT_SPEED * 1e3)
        healthy = [v for v, c in zip(study["values"]["pid"][cyl], cycling) if not c]
        assert pid[cyl]["max"] == max(healthy)
        assert pid[cyl]["max_all"] == max(study["values"]["pid"][cyl])
        assert pid[cyl]["best_share"] <= (runs - sum(cycling)) / runs


def test_robustness_draws_around_the_params_file_and_says_so(tmp_path, capsys):
    from dtaas.batch import PERTURBATIONS
    plant = tmp_path / "heavy.toml"
    plant.write_text("[platform]\nmass = 2500.0\n[fluid]\nbulk_modulus = 0.9e9\n")
    runs = {}
    for label, extra in (("nominal", []), ("file", ["--params", str(plant)])):
        out = tmp_path / label
        assert main(["robustness", "step", "--runs", "3", "--workers", "1", "--out", str(out)]
                    + extra) == 0
        lines = (out / "runs.csv").read_text().splitlines()
        head = lines[0].split(",")
        runs[label] = np.array([[float(x) for x in row.split(",")[:len(PERTURBATIONS) + 1]]
                                for row in lines[1:]])
        summary = json.loads((out / "summary.json").read_text())
        shown = capsys.readouterr().out
        assert summary["base_plant"] == ("nominal" if label == "nominal" else str(plant))
        assert f"drawn around the base plant {summary['base_plant']}" in shown
        mass = next(r for r in summary["ranges"] if r["parameter"] == "platform.mass")
        base_mass = 2000.0 if label == "nominal" else 2500.0
        assert (mass["kind"], mass["low"], mass["high"]) == ("scale", 0.75, 1.5)
        assert (mass["from"], mass["to"]) == pytest.approx((0.75 * base_mass, 1.5 * base_mass))
        assert f"{0.75 * base_mass:.4g} .. {1.5 * base_mass:.4g}" in shown
        assert "limit cycles" in shown and "median all" in shown
        assert "asmc_front_limit_cycle" in head and "asmc_front_oscillation_mm_s" in head
        assert summary["summary"]["asmc"]["front"]["limit_cycles"] == 0
        drawn = runs[label][:, head.index("platform.mass")]
        assert np.all(drawn >= 0.75 * base_mass) and np.all(drawn <= 1.5 * base_mass)
        bulk = runs[label][:, head.index("fluid.bulk_modulus")]
        base_bulk = 1.0e9 if label == "nominal" else 0.9e9
        assert np.all(bulk >= 0.7 * base_bulk) and np.all(bulk <= 1.7 * base_bulk)
    assert not np.array_equal(runs["nominal"], runs["file"])
    np.testing.assert_allclose(runs["file"][:, head.index("platform.mass")] / 2500.0,
                               runs["nominal"][:, head.index("platform.mass")] / 2000.0,
                               rtol=1e-12)          # the same seed, the same factors


def test_a_base_plant_whose_draws_are_invalid_is_a_one_line_error(tmp_path, capsys):
    plant = tmp_path / "cd.toml"
    plant.write_text("[valve]\ndischarge_coefficient = 0.98\n")
    assert main(["robustness", "step", "--runs", "20", "--workers", "1", "--out",
                 str(tmp_path / "out")] + ["--params", str(plant)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("dtaas:")]
    assert len(err) == 1 and "robustness plant" in err[0] and "discharge_coefficient" in err[0]


# The rods docs/robustness.md ("What it shows") names as held in a limit cycle by the tuned
# set on the 100 plants of seed 0: one rod of the 2000 runs, the SMC's front on run 91 of the
# heavy-soft draw on `target`; none on any other draw and scenario.
DOCUMENTED_CYCLES = {("heavy-soft", "target"): {("smc", 91)}}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["target", "step-disturbance"])
@pytest.mark.parametrize("draw", ["model", "heavy-soft"])
def test_tuned_controllers_stay_quiet_on_100_drawn_plants(draw, scenario):
    """The quiet-control claims of docs/robustness.md, seed 0, tuned gains: no controller
    chatters above 0.1 V per sample on any of the 100 plants, on `target` and under the null
    shift of `step-disturbance`; the only rod in a limit cycle is the one the page names
    (DOCUMENTED_CYCLES); the ASMC's 90th percentile of the `target` mean error is at most
    1 mm on both rods (about 15 s each on two cores)."""
    from dtaas.batch import Job, run_batch
    from dtaas.control.layout import KINDS
    plants = draw_plants(P, 100, 0, draw)
    jobs = [Job(scenario, c, plants[i], "tuned", i, P) for i in range(100) for c in KINDS]
    results = run_batch(jobs, 2)
    cycles = set()
    for c in KINDS:
        runs = [(job.seed, r) for job, r in zip(jobs, results) if job.controller == c]
        assert all(r["error"] is None for _, r in runs)
        chatter = [max(r["metrics"][cyl]["chattering_v"] for cyl in ("front", "rear"))
                   for _, r in runs]
        loud = sum(v > 0.1 for v in chatter)
        cycles |= {(c, i) for i, r in runs
                   if any(r["limit_cycle"][cyl]["limit_cycle"] for cyl in ("front", "rear"))}
        assert loud == 0, (c, loud, max(chatter))
    assert cycles == DOCUMENTED_CYCLES.get((draw, scenario), set())
    if scenario == "target":
        asmc = [r["metrics"] for job, r in zip(jobs, results) if job.controller == "asmc"]
        for cyl in ("front", "rear"):
            assert np.percentile([m[cyl]["mean_abs_error_mm"] for m in asmc], 90) <= 1.0
