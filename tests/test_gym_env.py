"""The Gymnasium environment of the closed loop (docs/learning.md)."""

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from dtaas import load_scenario, simulate  # noqa: E402
from dtaas.control.controller import Controller, Measurement, Reference  # noqa: E402
from dtaas.gym_env import COMMAND_RATE_WEIGHT, ERROR_SCALE, PlatformEnv  # noqa: E402


def test_the_environment_passes_gymnasiums_checker():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # advice on unbounded observations and rendering
        check_env(PlatformEnv("step"), skip_render_check=True)


def test_registered_and_made_by_name():
    env = gymnasium.make("dtaas/Platform-v0", scenario="sine")
    obs, _ = env.reset(seed=1)
    assert obs.shape == (10,) and env.unwrapped.scenario.name == "sine"


@pytest.fixture(scope="module")
def pid_episode():
    """A PID policy through the environment, every sample of the step scenario."""
    env = PlatformEnv("step")
    obs, _ = env.reset()
    policy = [Controller("pid"), Controller("pid")]
    applied, rewards = [], []
    truncated = terminated = False
    while not truncated:
        assert not terminated
        u = [c.update(Measurement(obs[i], obs[2 + 2 * i], obs[3 + 2 * i]),
                      Reference(obs[6 + i], obs[8 + i])) for i, c in enumerate(policy)]
        obs, reward, terminated, truncated, info = env.step(np.array(u))
        applied.append(info["applied"])
        rewards.append(reward)
    return np.array(applied), np.array(rewards)


def test_a_controller_as_policy_gives_the_simulators_run_bit_for_bit(pid_episode):
    applied, _ = pid_episode
    run = simulate(load_scenario("step"), "pid")
    assert len(applied) == len(run.t) - 1
    assert np.array_equal(applied, run.u[:-1])


def test_the_reward_is_the_documented_tracking_cost(pid_episode):
    _, rewards = pid_episode
    run = simulate(load_scenario("step"), "pid")
    error = (run.x[1:] - run.x_ref[1:]) / ERROR_SCALE
    # the command chosen at step k is applied from k+1 (the delay): run.u[k+1]
    rate = np.diff(run.u, axis=0)
    expected = -(error ** 2).sum(axis=1) - COMMAND_RATE_WEIGHT * (rate ** 2).sum(axis=1)
    assert np.allclose(rewards, expected, rtol=1e-12, atol=1e-12)


def test_the_seed_sets_the_sensor_noise():
    env = PlatformEnv("step")
    a, _ = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    c, _ = env.reset(seed=6)
    assert np.array_equal(a, b) and not np.array_equal(a[:2], c[:2])


def test_commands_are_clipped_and_non_finite_ones_refused():
    env = PlatformEnv("step")
    env.reset(seed=0)
    env.step(np.array([50.0, -50.0]))
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["applied"].tolist() == [10.0, -10.0]    # held one sample: the delay
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan, 0.0]))


def test_a_rod_at_the_end_of_its_stroke_ends_the_episode():
    env = PlatformEnv("step")
    env.reset(seed=0)
    for steps in range(1, 20_000):
        _, _, terminated, truncated, _ = env.step(np.array([10.0, 0.0]))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert env.unwrapped._plant.state[0] >= env.params.cylinder.stroke - 1e-6
