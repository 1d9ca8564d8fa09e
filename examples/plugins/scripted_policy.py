"""A joint policy plugin: both valves from the Gymnasium environment's observation.

A scripted policy of both cylinders: on each, a proportional law on its tracking error with
velocity feed-forward of its reference, plus a cross term on the platform's pitch error that
drives the two rods apart or together to hold the pitch the references ask for. It is
written as a policy would be for ``dtaas/Platform-v0`` (docs/learning.md): ``update(obs)``
takes the environment's 10-entry observation (``dtaas.gym_env.OBSERVATION``: SI units, noisy
sensors, NaN on a sensor dropout) and returns ``(u_front, u_rear)`` [V]. A trained policy
(a network's forward pass) takes the same place.

In the environment (from the project root)::

    import gymnasium
    import dtaas.gym_env
    from dtaas.control.policy import make_policy
    env = gymnasium.make("dtaas/Platform-v0", scenario="step")
    policy = make_policy("examples/plugins/scripted_policy.py:ScriptedPolicy")  # paper gains
    obs, _ = env.reset()
    policy.reset()
    done = False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(policy.update(obs))
        done = terminated or truncated

As a plugin, in every command and study, behind the safety guard of each cylinder
(docs/plugins.md sec. 9)::

    dtaas controllers examples/plugins/scripted_policy.py:ScriptedPolicy
    dtaas compare step --controllers pid,examples/plugins/scripted_policy.py:ScriptedPolicy
"""

import math

from dtaas.control.plugins import PluginGain

MM = 1.0e-3
MRAD = 1.0e-3


class ScriptedPolicy:
    """P with velocity feed-forward per cylinder and a cross term on the pitch error."""
    name = "scripted-policy"
    joint = True
    gains = (
        PluginGain("kp", "V/mm", 0.5, 0.02, 2.0, to_si=1.0 / MM, log=True,
                   doc="proportional gain on each rod's tracking error"),
        PluginGain("velocity_feedforward", "V s/mm", 0.04, 0.0, 0.2, to_si=1.0 / MM,
                   doc="command per reference rod velocity"),
        PluginGain("k_pitch", "V/mrad", 0.5, 0.0, 2.0, to_si=1.0 / MRAD,
                   doc="cross term: + on the front, - on the rear, per pitch error"),
    )

    def __init__(self, gains, params):
        """``gains``: the declared gains by name [SI]; ``params``: the design model."""
        self.kp = gains["kp"]                                # V/m
        self.kv = gains["velocity_feedforward"]              # V s/m
        self.k_pitch = gains["k_pitch"]                      # V/rad
        self.spacing = params.platform.spacing               # m

    def reset(self):
        """Nothing to forget: the law has no state."""

    def update(self, obs):
        """``obs``: front_x, rear_x [m], four pressures [Pa], front_ref, rear_ref [m],
        their velocities [m/s] -> (u_front, u_rear) [V]."""
        x_f, x_r, _, _, _, _, r_f, r_r, v_f, v_r = obs
        pitch_error = (math.atan((r_f - r_r) / self.spacing)
                       - math.atan((x_f - x_r) / self.spacing))          # rad
        if not math.isfinite(pitch_error):     # one rod's reading lost: no cross term, so
            pitch_error = 0.0                  # the other cylinder keeps its own law
        cross = self.k_pitch * pitch_error
        return (self.kp * (r_f - x_f) + self.kv * v_f + cross,
                self.kp * (r_r - x_r) + self.kv * v_r - cross)
