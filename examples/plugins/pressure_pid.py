"""A compiled controller plugin: PID with dynamic pressure feedback (active damping).

The built-in PID plus the classical servo-hydraulic remedy for a lightly damped load
resonance (Merritt, *Hydraulic Control Systems*, 1967, sec. 8.6: dynamic pressure
feedback): the load pressure ``pL = p1 - n p2`` [Pa] through a high-pass filter of time
constant ``tau_p`` [s] is fed back with the gain ``k_dpf`` [V/MPa]. The high-pass keeps the
static load out (no droop under a held weight); what remains acts like a damper across the
oil column. With ``k_dpf = 0`` the law is the built-in PID, operation for operation.

The built-in laws have the same feedback as their ``damping_gain`` and ``damping_filter``
(in the kernel, for all five); this file shows how a law with its own pressure path is
written as a plugin, and tests/test_plugins.py checks that both give the same run.

Run it with ``dtaas compare target --controllers pid,examples/plugins/pressure_pid.py:LAW``
(docs/plugins.md).
"""

from numba import njit

from dtaas.control.common import integrate_allowed
from dtaas.control.layout import DM_N, DM_ULIM
from dtaas.control.plugins import CompiledLaw, PluginGain

# the law's own state entries; entry 0 is the started flag, which the guard zeroes on a fault
STARTED, X_PREV, D_FILT, INTEG, PL_FILT = range(5)
# its gains, in declaration order (SI)
KP, KI, KD, TF, KFF, K_DPF, TAU_P = range(7)


@njit(cache=True, error_model="numpy")
def update(st, g, d, x, p1, p2, xr, vr, dt):
    """One sample: measured x [m], p1, p2 [Pa], reference xr [m], vr [m/s] -> command [V]."""
    pl = p1 - d[DM_N] * p2                       # load pressure [Pa]
    if st[STARTED] == 0.0:
        st[X_PREV] = x
        st[D_FILT] = 0.0
        st[PL_FILT] = pl
        st[STARTED] = 1.0
    e = xr - x
    a = dt / (g[TF] + dt)
    st[D_FILT] += a * ((x - st[X_PREV]) / dt - st[D_FILT])
    st[X_PREV] = x
    st[PL_FILT] += dt / (g[TAU_P] + dt) * (pl - st[PL_FILT])    # low-pass; pL minus it: high-pass
    u = g[KP] * e + g[KI] * st[INTEG] - g[KD] * st[D_FILT] + g[KFF] * vr
    u = u - g[K_DPF] * (pl - st[PL_FILT])
    if integrate_allowed(u, d[DM_ULIM], g[KI] * e):
        st[INTEG] += e * dt
    return u


MM, MPA = 1.0e-3, 1.0e6
LAW = CompiledLaw(
    name="pressure-pid",
    update=update,
    n_state=5,
    gains=(
        PluginGain("kp", "V/mm", 0.19, 0.02, 20.0, to_si=1.0 / MM, log=True,
                   doc="proportional gain"),
        PluginGain("ki", "V/(mm s)", 0.15, 0.005, 50.0, to_si=1.0 / MM, log=True,
                   doc="integral gain"),
        PluginGain("kd", "V s/mm", 0.003, 1.0e-5, 0.1, to_si=1.0 / MM, log=True,
                   doc="derivative gain, on the measurement"),
        PluginGain("derivative_filter", "s", 0.01, 0.001, 0.1, tune=False,
                   doc="time constant of the derivative filter"),
        PluginGain("velocity_feedforward", "V s/mm", 0.0, 0.0, 0.2, to_si=1.0 / MM,
                   doc="reference-velocity feed-forward"),
        PluginGain("k_dpf", "V/MPa", 0.1, 0.0, 5.0, to_si=1.0 / MPA,
                   doc="dynamic pressure feedback gain"),
        PluginGain("tau_p", "s", 0.05, 0.005, 1.0, log=True,
                   doc="time constant of the pressure high-pass filter"),
    ),
    doc="PID with dynamic (high-passed) load-pressure feedback for active damping",
)
