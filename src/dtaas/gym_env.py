"""A Gymnasium environment of the closed loop, for learning controllers (docs/learning.md).

    env = gymnasium.make("dtaas/Platform-v0", scenario="target")
    obs, info = env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(np.array([1.5, 1.5]))   # V

The action is both valve commands [V]; the observation is what a controller sees at the
sample: the measured rod positions and chamber pressures and the references. The plant is the
built-in truth model (:class:`dtaas.interface.HydraulicPlant`) stepped at the controller's
sample time with the scenario's disturbances and its one-sample computation delay, so a
policy meets the plant the built-in controllers meet: a policy that calls a
:class:`~dtaas.control.controller.Controller` gives the run of :func:`dtaas.simulate.simulate`
bit for bit. The observation is built by :func:`dtaas.control.policy.observation`, as the
simulator builds it for a joint policy plugin, so a policy acting here is compared in every
study as a plugin (docs/learning.md).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from .control.controller import Reference
from .control.policy import OBSERVATION, observation
from .interface import HydraulicPlant
from .params import Params
from .plant.layout import N_CYL_STATE, X
from .scenario import Scenario, load_scenario

ERROR_SCALE = 1.0e-3     # m: a tracking error of 1 mm costs 1 per cylinder and sample
COMMAND_RATE_WEIGHT = 1.0e-3   # 1/V^2: weight of the squared command change (chatter)
# the observation vector (what a controller sees at the sample, SI units):
# dtaas.control.policy.OBSERVATION, re-exported here


class PlatformEnv(gym.Env):
    """Both cylinders of the platform under one policy, one step per controller sample.

    ``reward = -sum_i (e_i / ERROR_SCALE)^2 - COMMAND_RATE_WEIGHT sum_i (u_i - u_i,prev)^2``
    with the tracking error ``e_i = x_i - x_ref,i`` [m] of the true rod position after the
    step and the commands [V]. An episode is the scenario's samples: it is truncated at its
    last sample (``len(t) - 1`` steps) and terminated when a rod reaches an end of its stroke. ``reset(seed=...)`` seeds the sensor
    noise (default: the parameters' seed).
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Scenario = "step", params: Params | None = None) -> None:
        self.params = params or Params()
        self.scenario = (scenario if isinstance(scenario, Scenario)
                         else load_scenario(scenario, self.params))
        ts = self.params.simulation.sample_time
        self._t, self._x_ref, self._v_ref = self.scenario.sampled_references(
            ts, self.params.platform.spacing)
        self._dist = self.scenario.disturbance_samples(self._t)
        limit = self.params.valve.command_limit
        self.action_space = gym.spaces.Box(-limit, limit, shape=(2,), dtype=np.float64)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(len(OBSERVATION),),
                                                dtype=np.float64)
        self._plant: HydraulicPlant | None = None
        self._k = 0
        self._held = np.zeros(2)

    def _observation(self) -> np.ndarray:
        k = self._k
        return observation(self._plant.measure(self._dist[k]),
                           [Reference(self._x_ref[k, i], self._v_ref[k, i]) for i in range(2)])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._plant = HydraulicPlant(self.params, seed, n_samples=len(self._t))
        self._plant.reset(self._x_ref[0, 0], self._x_ref[0, 1])
        self._k = 0
        self._held = np.zeros(2)
        return self._observation(), {"t": float(self._t[0])}

    def step(self, action):
        if self._plant is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action {action.tolist()} is not finite; expected two valve "
                             f"commands in V")
        new = np.clip(action, self.action_space.low, self.action_space.high)
        previous = self._held
        applied = previous if self.params.sensors.computation_delay else new
        self._plant.hold((applied[0], applied[1]), self._dist[self._k])
        self._held = new
        self._k += 1
        x = self._plant.state[X::N_CYL_STATE]
        error = (x - self._x_ref[self._k]) / ERROR_SCALE
        rate = new - previous
        reward = -float(error @ error) - COMMAND_RATE_WEIGHT * float(rate @ rate)
        terminated = bool(np.any(x <= 0.0) or np.any(x >= self.params.cylinder.stroke))
        truncated = self._k == len(self._t) - 1
        return (self._observation(), reward, terminated, truncated,
                {"t": float(self._t[self._k]), "applied": applied.copy()})


gym.register("dtaas/Platform-v0", entry_point="dtaas.gym_env:PlatformEnv")
