"""A Python controller plugin: the built-in PID written as a plain class.

It runs sample by sample through ``dtaas.interface`` (about 1 s for the 25 s ``target``
scenario) behind the same safety guard as every controller, and with the same gains gives
the built-in PID's run bit for bit (tests/test_plugins.py). Use it as the template of a
Python plugin: ``dtaas compare target --controllers pid,examples/plugins/python_pid.py:PythonPid``
(docs/plugins.md).
"""

from dtaas.control.plugins import PluginGain

MM = 1.0e-3


class PythonPid:
    """PID with conditional-integration anti-windup, written in Python."""
    name = "python-pid"
    gains = (
        PluginGain("kp", "V/mm", 0.19, 0.02, 20.0, to_si=1.0 / MM, log=True),
        PluginGain("ki", "V/(mm s)", 0.15, 0.005, 50.0, to_si=1.0 / MM, log=True),
        PluginGain("kd", "V s/mm", 0.003, 1.0e-5, 0.1, to_si=1.0 / MM, log=True),
        PluginGain("derivative_filter", "s", 0.01, 0.001, 0.1, tune=False),
        PluginGain("velocity_feedforward", "V s/mm", 0.0, 0.0, 0.2, to_si=1.0 / MM),
    )

    def __init__(self, gains, params):
        """``gains``: the declared gains by name [SI]; ``params``: the design model."""
        self.g = gains
        self.dt = params.simulation.sample_time          # s
        self.u_max = params.valve.command_limit          # V
        self.reset()

    def reset(self):
        self.started = False
        self.x_prev = self.d_filt = self.integ = 0.0

    def restart(self):
        """Called after every sample the guard faulted: the derivative filter starts afresh
        on the next good sample, the integrator is kept (as the built-in laws do)."""
        self.started = False

    def update(self, measurement, reference):
        g, dt, x = self.g, self.dt, measurement.position
        if not self.started:
            self.x_prev, self.d_filt, self.started = x, 0.0, True
        e = reference.position - x
        a = dt / (g["derivative_filter"] + dt)
        self.d_filt += a * ((x - self.x_prev) / dt - self.d_filt)
        self.x_prev = x
        u = (g["kp"] * e + g["ki"] * self.integ - g["kd"] * self.d_filt
             + g["velocity_feedforward"] * reference.velocity)
        push = g["ki"] * e                               # anti-windup: as the built-in PID
        if not ((u >= self.u_max and push > 0.0) or (u <= -self.u_max and push < 0.0)):
            self.integ += e * dt
        return u
