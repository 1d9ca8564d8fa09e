"""Fault injection: every built-in fault scenario ends "in spec" or "fault detected and safe"."""

import re

import numpy as np
import pytest

from dtaas import Params, load_gains, load_scenario, simulate
from dtaas.cli import main
from dtaas.faults import judge
from dtaas.scenario import builtin_names

P = Params()
FAULTS = builtin_names("faults")


def test_the_fault_set_covers_the_issue():
    assert set(FAULTS) == {"fault-sensor-dropout", "fault-sensor-stuck", "fault-sensor-spikes",
                           "fault-noise-burst", "fault-valve-stuck", "fault-supply-drop",
                           "fault-internal-leak", "fault-load-step"}


@pytest.mark.parametrize("name", FAULTS)
@pytest.mark.parametrize("controller, gains", [("asmc", "paper"), ("pid", "tuned"),
                                               ("smc", "tuned"), ("asmc", "tuned"),
                                               ("adrc", "tuned"), ("arc", "tuned")])
def test_fault_outcome_is_in_spec_or_detected_and_safe(name, controller, gains):
    r = simulate(load_scenario(name, P), controller, params=P, gains=load_gains(gains))
    o = judge(r)
    assert o.acceptable, o
    rated = P.supply.rated_pressure / P.supply.relief_pressure
    assert o.finite and o.stroke_ok and o.peak_pressure_ratio <= rated


@pytest.mark.parametrize("gains", ["paper", "tuned"])
def test_every_controller_lowers_the_load_step_peak_below_the_passive_one(gains, tmp_path):
    """The 50 kN load step drives the loaded chamber through the relief setting; with the
    valve held closed the relief's override alone lets it reach about 1.11 x the setting.
    Every controller opens the valve against it (the chamber then also flows back to the
    supply) and ends below that passive peak."""
    sc = load_scenario("fault-load-step", P)
    closed = tmp_path / "closed.toml"
    closed.write_text("[pid]\nkp = 1e-9\nki = 0.0\nkd = 0.0\n", encoding="utf-8")
    passive = judge(simulate(sc, "pid", params=P, gains=load_gains(closed)))
    assert passive.peak_pressure_ratio > 1.08
    for controller in ("pid", "smc", "asmc"):
        o = judge(simulate(sc, controller, params=P, gains=load_gains(gains)))
        assert o.peak_pressure_ratio < passive.peak_pressure_ratio - 0.03, (controller, o)


def test_each_fault_channel_changes_the_run():
    """A fault scenario must differ from the same run without its fault."""
    for name in FAULTS:
        sc = load_scenario(name, P)
        faulty = simulate(sc, "asmc", params=P)
        clean = simulate(load_scenario(name, P).__class__(**{**sc.__dict__, "disturbances": ()}),
                         "asmc", params=P)
        assert not np.array_equal(faulty.x_meas, clean.x_meas), name


def test_valve_stuck_is_detected_by_the_tracking_supervision():
    r = simulate(load_scenario("fault-valve-stuck", P), "asmc", params=P)
    assert "tracking error not decreasing" in judge(r).faults


def test_supply_drop_slows_the_full_opening_speed():
    sc = load_scenario("fault-supply-drop", P)
    r = simulate(sc, "asmc", params=P)
    assert judge(r).outcome == "in spec"
    # with 60 % supply the rod needs a wider opening for the same 0.1 m/s move
    clean = simulate(sc.__class__(**{**sc.__dict__, "disturbances": ()}), "asmc", params=P)
    moving = (r.t > 1.6) & (r.t < 2.0)
    assert np.mean(np.abs(r.spool[moving, 0])) > 1.1 * np.mean(np.abs(clean.spool[moving, 0]))


def test_faults_command_prints_the_table(capsys):
    assert main(["faults", "--controllers", "asmc"]) == 0
    out = capsys.readouterr().out
    for name in FAULTS:
        assert name in out
    assert "UNSAFE" not in out and "out of spec" not in out


ACCEPTABLE = ("in spec", "fault detected and safe")


def _outcomes(table: str) -> dict[tuple[str, str], str]:
    """(scenario, controller) -> outcome, from the table `dtaas faults` prints."""
    rows = [re.split(r"\s{2,}", line.strip()) for line in table.splitlines()
            if line.startswith("fault-")]
    outcomes = {(r[0], r[1]): r[2] for r in rows}
    assert len(outcomes) == len(rows)                 # each run once
    return outcomes


def test_the_tuned_set_passes_every_fault_with_all_five_controllers(capsys):
    """docs/reliability.md sec. 4: with `--gains tuned --controllers pid,smc,asmc,adrc,arc`
    all 40 runs are in spec or fault detected and safe, none in a limit cycle: exit code 0."""
    controllers = ("pid", "smc", "asmc", "adrc", "arc")
    assert main(["faults", "--gains", "tuned", "--controllers", ",".join(controllers)]) == 0
    outcomes = _outcomes(capsys.readouterr().out)
    assert set(outcomes) == {(f, c) for f in FAULTS for c in controllers}   # the 40 runs
    assert all(o in ACCEPTABLE for o in outcomes.values()), outcomes


@pytest.mark.parametrize("controller, plant, failing", [
    # the paper PID is out of spec on six faults (docs/reliability.md sec. 4)
    ("pid", None, {"out of spec"}),
    # components rated at 18 MPa: the load step's peak, 1.055-1.065 x the 17.5 MPa relief
    # (docs/reliability.md sec. 4), is above it; the paper ASMC passes every fault otherwise
    ("asmc", "[supply]\nrated_pressure = 18.0e6\n", {"UNSAFE"}),
])
def test_faults_ends_with_exit_code_1_when_a_run_is_not_acceptable(controller, plant, failing,
                                                                  tmp_path, capsys):
    extra = []
    if plant:
        (tmp_path / "plant.toml").write_text(plant, encoding="utf-8")
        extra = ["--params", str(tmp_path / "plant.toml")]
    assert main(["faults", "--controllers", controller, *extra]) == 1
    outcomes = _outcomes(capsys.readouterr().out)
    assert len(outcomes) == len(FAULTS)
    assert {o for o in outcomes.values() if o not in ACCEPTABLE} == failing
    if plant:
        assert [f for (f, _), o in outcomes.items() if o == "UNSAFE"] == ["fault-load-step"]


@pytest.mark.parametrize("channel, amplitude", [("supply_drop", 1.0), ("supply_drop", -1.5),
                                                ("leak_scale", -2.0), ("sensor_noise", -1.0)])
def test_fault_channel_values_outside_their_range_are_rejected(channel, amplitude):
    from dtaas.errors import InputError
    from dtaas.scenario import _parse
    data = {"name": "bad", "duration": 1.0,
            "reference": {"front": {"kind": "constant", "value": 0.3},
                          "rear": {"kind": "constant", "value": 0.3}},
            "disturbance": [{"channel": channel, "cylinder": "both", "shape": "step",
                             "amplitude": amplitude, "start": 0.5}],
            "window": [{"name": "all", "start": 0.0, "band": 0.002}]}
    with pytest.raises(InputError, match=channel):
        _parse(data, "test", P)


def test_a_sustained_limit_cycle_is_its_own_unacceptable_outcome():
    """A PID with twenty times the paper's gain (kp 4 V/mm, no derivative) rides out the
    supply drop within the error spec, but in a +/-10 V limit cycle: not "in spec"."""
    import copy

    from dtaas.control.gains import GainSet
    from dtaas.faults import outcome_table
    from dtaas.limit_cycle import LIMIT_SPEED
    values = copy.deepcopy(load_gains("paper").values)
    values["pid"].update(kp=4.0, kd=0.0)
    sc = load_scenario("fault-supply-drop", P)
    hot = judge(simulate(sc, "pid", params=P, gains=GainSet("hot", values)))
    assert hot.primary_value <= hot.limit and not hot.faults       # the error alone passes
    assert hot.outcome == "limit cycle" and not hot.acceptable
    assert max(hot.oscillation) > 4 * LIMIT_SPEED * 1e3
    calm = judge(simulate(sc, "pid", params=P, gains=load_gains("tuned")))
    assert calm.outcome == "in spec" and max(calm.oscillation) < LIMIT_SPEED * 1e3 / 4
    table = outcome_table([hot, calm])
    assert "oscillation [mm/s]" in table and "limit cycle" in table
