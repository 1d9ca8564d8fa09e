"""Joint policy plugins (dtaas.control.policy): a policy of the Gymnasium environment compared
as a controller, behind the safety guard of each cylinder (docs/plugins.md sec. 9).

The example examples/plugins/scripted_policy.py acts in the environment and runs as a plugin
through dtaas.simulate.simulate with the same inputs and commands, bit for bit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from dtaas.cli import main
from dtaas.control import plugins
from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.control.layout import FAULT_NONE, FAULT_NONFINITE
from dtaas.control.policy import OBSERVATION, JointController, make_policy
from dtaas.plant.layout import N_CYL_STATE, X
from dtaas.scenario import load_scenario
from dtaas.simulate import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "plugins"
POLICY = f"{EXAMPLES / 'scripted_policy.py'}:ScriptedPolicy"
GOOD = (Measurement(0.30, 8e6, 8e6), Measurement(0.30, 8e6, 8e6))
REFS = (Reference(0.31), Reference(0.32))


@pytest.fixture(autouse=True)
def fresh_registry(monkeypatch):
    """Each test resolves its plugins afresh (the registry is per process)."""
    monkeypatch.setattr(plugins, "_REGISTERED", {})


def _policy_file(tmp_path: Path, name: str, update: str, extra: str = "") -> str:
    """A joint policy ``Policy`` named ``name`` whose update(obs) returns ``update``."""
    path = tmp_path / f"{name.replace('-', '_')}.py"
    path.write_text("import math\n"
                    "class Policy:\n"
                    f"    name = {name!r}\n"
                    "    joint = True\n"
                    "    seen = []\n"
                    "    restarts = 0\n"
                    "    def __init__(self, gains, params): pass\n"
                    "    def reset(self): pass\n"
                    "    def restart(self): type(self).restarts += 1\n"
                    "    def update(self, obs):\n"
                    "        type(self).seen.append(obs.copy())\n"
                    f"        return {update}\n" + extra, encoding="utf-8")
    return f"{path}:Policy"


def _the_error(err: str, words: str) -> None:
    """stderr holds progress lines and then one error line."""
    *progress, last = err.strip().splitlines()
    assert last.startswith("dtaas: error:") and words in last, err
    assert not any(line.startswith(("Traceback", "dtaas: error")) for line in progress), err


# --- the environment and the simulator give the policy the same inputs ------------------

def test_a_policy_in_the_environment_and_as_a_plugin_is_the_same_run_bit_for_bit():
    gymnasium = pytest.importorskip("gymnasium")
    import dtaas.gym_env  # noqa: F401 - registers dtaas/Platform-v0

    env = gymnasium.make("dtaas/Platform-v0", scenario="step")
    policy = make_policy(POLICY)
    obs, _ = env.reset()
    policy.reset()
    seen, chosen, applied, x = [obs], [], [], []
    truncated = False
    while not truncated:
        action = policy.update(obs)
        chosen.append(action)
        obs, _, terminated, truncated, info = env.step(np.array(action))
        assert not terminated
        seen.append(obs)
        applied.append(info["applied"])
        x.append(env.unwrapped._plant.state[X::N_CYL_STATE].copy())

    run = simulate(load_scenario("step"), POLICY)
    assert run.controller == "scripted-policy" and not np.any(run.fault)
    limit = env.unwrapped.params.valve.command_limit
    assert np.array_equal(np.array(applied), run.u[:-1])        # held over each sample
    assert np.array_equal(np.clip(chosen, -limit, limit), run.u[1:])   # the one-sample delay
    assert np.array_equal(np.array(x), run.x[1:])               # rod positions
    assert np.max(np.abs(run.u)) > 1.0                          # the policy did act
    # what the plugin's guard and policy read: the environment's observations
    rows = np.column_stack([run.x_meas, run.p1_meas[:, 0], run.p2_meas[:, 0], run.p1_meas[:, 1],
                            run.p2_meas[:, 1], run.x_ref, run.v_ref])
    assert len(OBSERVATION) == rows.shape[1]
    assert np.array_equal(np.array(seen), rows)


def test_the_policy_sees_the_observation_nan_included_and_the_guard_acts_per_cylinder(tmp_path):
    ref = _policy_file(tmp_path, "seer", "(0.5e3 * (obs[6] - obs[0]), 0.5e3 * (obs[7] - obs[1]))")
    run = simulate(load_scenario("fault-sensor-dropout"), ref)
    law = plugins.resolve(ref).law
    seen = np.array(law.seen)
    assert seen.shape == (len(run.t), len(OBSERVATION))   # called on every sample: rear is fine
    front = run.fault[:, 0] != 0
    assert front.any() and np.all(np.isnan(seen[front, 0]))      # the dropout, as NaN
    assert np.all(run.fault[front, 0] == FAULT_NONFINITE)
    assert np.all(run.u[1:, 0][front[:-1]] == 0.0)               # 0 V, held one sample later
    assert not np.any(run.fault[:, 1]) and np.all(np.isfinite(run.u))
    assert law.restarts == np.count_nonzero(front)               # restart() per faulted sample


# --- in every command ---------------------------------------------------------------------

def test_compare_runs_the_policy_beside_a_builtin(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "step", "--controllers", f"pid,{POLICY}", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    header = next(line for line in table.splitlines() if line.startswith("metric"))
    assert header.split()[-2:] == ["PID", "SCRIPTED-POLICY"]
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["pid", "scripted-policy"]
    assert (out / "log-scripted-policy.csv").is_file()


def test_controllers_lists_it_as_a_joint_policy(capsys):
    assert main(["controllers", POLICY]) == 0
    out = capsys.readouterr().out
    assert "scripted-policy  python   joint policy of both cylinders" in out
    assert "k_pitch = 0.5 V/mrad" in out and "tuned in [0.02, 2] (log)" in out


def test_margins_refuses_a_joint_policy_in_one_line(tmp_path, capsys):
    assert main(["margins", "--controllers", POLICY, "--out", str(tmp_path / "m")]) == 2
    _the_error(capsys.readouterr().err, "'scripted-policy' is a Python plugin; margins")


def test_a_gain_file_sets_the_policys_gains(tmp_path):
    plugins.resolve(POLICY)
    (tmp_path / "g.toml").write_text("[scripted-policy]\nkp = 1.0\nk_pitch = 0.0\n",
                                     encoding="utf-8")
    sc = load_scenario("step")
    one = simulate(sc, "scripted-policy", gains=str(tmp_path / "g.toml"))
    base = simulate(sc, "scripted-policy")
    assert not np.array_equal(one.u, base.u)
    policy = make_policy(POLICY, str(tmp_path / "g.toml"))
    assert (policy.kp, policy.kv, policy.k_pitch) == pytest.approx((1.0e3, 40.0, 0.0))  # SI


def test_batch_workers_give_the_in_process_metrics(tmp_path):
    from dtaas.batch import Job, run_batch
    from dtaas.params import Params
    plugins.resolve(POLICY)
    jobs = [Job("step", "scripted-policy", Params(), "paper", seed) for seed in (1, 2)]
    here, there = run_batch(jobs, workers=1), run_batch(jobs, workers=2)
    assert [r["error"] for r in there] == [None, None]
    assert [r["metrics"] for r in here] == [r["metrics"] for r in there]


# --- the guard per cylinder, and what goes wrong ------------------------------------------

def test_nan_for_one_cylinder_is_that_cylinders_fault_and_0_v(tmp_path):
    ref = _policy_file(tmp_path, "half-nan", "(math.nan, 0.5e3 * (obs[7] - obs[1]))")
    c = JointController(ref)
    c.reset()
    u = c.update(GOOD, REFS)
    assert u[0] == 0.0 and u[1] == pytest.approx(10.0)        # 0.5 V/mm x 20 mm, saturated
    front, rear = c.diagnostics
    assert front.fault and front.fault_code == FAULT_NONFINITE
    assert not rear.fault and rear.fault_code == FAULT_NONE
    run = simulate(load_scenario("step"), ref)
    assert np.all(run.u[:, 0] == 0.0) and run.fault[0, 0] == FAULT_NONFINITE
    assert np.all(run.fault[:, 0] != FAULT_NONE)   # later the tracking supervision as well
    assert np.all(np.isfinite(run.u)) and np.max(np.abs(run.u[:, 1])) > 1.0
    assert not np.any(run.fault[:, 1])


def test_commands_are_saturated_per_cylinder(tmp_path):
    c = JointController(_policy_file(tmp_path, "loud", "(1.0e6, -1.0e6)"))
    c.reset()
    assert c.update(GOOD, REFS) == (10.0, -10.0)


def test_the_policy_is_not_called_when_the_guard_faults_both(tmp_path):
    ref = _policy_file(tmp_path, "counted", "(1.0, 1.0)")
    c = JointController(ref)
    c.reset()
    bad = (Measurement(math.nan, 8e6, 8e6), Measurement(math.inf, 8e6, 8e6))
    assert c.update(bad, REFS) == (0.0, 0.0)
    assert plugins.resolve(ref).law.seen == []
    assert all(d.fault_code == FAULT_NONFINITE for d in c.diagnostics)


RAISES = "1 / 0 if obs[0] > 0 else (0.0, 0.0)"


@pytest.mark.parametrize("update, words", [
    ("(1.0, 2.0, 3.0)", "update(observation) returned tuple of shape (3,); expected two numbers"),
    ("1.0", "update(observation) returned float; expected two numbers (u_front, u_rear) [V]"),
    ("None", "update(observation) returned NoneType; expected two numbers"),
    ("(1.0, None)", "update(observation) returned tuple of object; expected two numbers"),
    ("[[1.0, 2.0]]", "returned list of shape (1, 2); expected two numbers"),
    ("(1.0, (2.0, 3.0))", "returned a ragged tuple; expected two numbers"),
    (RAISES, "raised in update(): ZeroDivisionError: division by zero"),
])
def test_a_broken_policy_ends_in_one_line_and_exit_code_2(update, words, tmp_path, capsys):
    ref = _policy_file(tmp_path, "broken", update)
    out = tmp_path / "o"
    assert main(["compare", "step", "--controllers", f"pid,{ref}", "--out", str(out)]) == 2
    _the_error(capsys.readouterr().err, words)
    assert not out.exists() or not any(out.iterdir())      # nothing written


def test_joint_must_be_a_bool_and_the_policy_is_not_one_cylinders_controller(tmp_path, capsys):
    ref = _policy_file(tmp_path, "maybe", "(0.0, 0.0)", extra="Policy.joint = 'yes'\n")
    assert main(["run", "step", "--controller", ref, "--out", str(tmp_path / "o")]) == 2
    _the_error(capsys.readouterr().err, "joint = 'yes' is not allowed; expected True")
    with pytest.raises(plugins.PluginError, match="is a joint policy of both cylinders"):
        Controller(POLICY)
    with pytest.raises(plugins.PluginError, match="is not a joint policy"):
        make_policy(f"{EXAMPLES / 'python_pid.py'}:PythonPid")
