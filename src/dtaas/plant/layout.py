"""Flat layouts shared by the compiled kernels: parameter vector, state, disturbance channels.

The kernels take plain float64 arrays so that numba compiles them once; this module is the
only place that knows the index of each entry. The Python API never exposes these arrays.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import Params

# --- state of one cylinder, block i*N_CYL_STATE .. (i+1)*N_CYL_STATE ---------------------
X, V, P1, P2, XV, XVD = range(6)   # position [m], velocity [m/s], pressures [Pa], spool [-], [1/s]
N_CYL_STATE = 6
N_STATE = 2 * N_CYL_STATE
FRONT, REAR = 0, 1
CYLINDERS = ("front", "rear")

# --- disturbance and fault channels per cylinder, held over each sample ----------------------
(D_FORCE, D_CMD_OFFSET, D_SPOOL_OFFSET, D_LEAK, D_SENSOR_OFFSET, D_SENSOR_NOISE,
 D_SENSOR_DROPOUT, D_SENSOR_STUCK, D_SUPPLY_DROP, D_SPOOL_STUCK, D_LEAK_SCALE) = range(11)
N_DIST = 11
DISTURBANCE_CHANNELS = {            # name -> (index, unit, meaning)
    "force": (D_FORCE, "N", "external force on the rod, positive extends"),
    "command_offset": (D_CMD_OFFSET, "V", "offset added to the valve command before saturation"),
    "spool_offset": (D_SPOOL_OFFSET, "-", "spool null shift after the dead zone, fraction of "
                     "full opening"),
    "leak": (D_LEAK, "m^3/s", "leakage flow from the cap-side chamber to tank"),
    "sensor_offset": (D_SENSOR_OFFSET, "m", "offset of the position measurement"),
    "sensor_noise": (D_SENSOR_NOISE, "-", "extra position and pressure noise, in multiples of "
                     "the nominal noise (noise burst)"),
    "sensor_dropout": (D_SENSOR_DROPOUT, "-", "non-zero: the position sensor gives no value "
                       "(NaN)"),
    "sensor_stuck": (D_SENSOR_STUCK, "-", "non-zero: all sensors of the cylinder repeat their "
                     "last reading"),
    "supply_drop": (D_SUPPLY_DROP, "-", "fall of the supply pressure at this cylinder's valve, "
                    "fraction of nominal (0.4: 60 % left)"),
    "spool_stuck": (D_SPOOL_STUCK, "-", "non-zero: the spool sticks where it is"),
    "leak_scale": (D_LEAK_SCALE, "-", "extra cross-piston leakage, in multiples of the "
                   "nominal (99: 100 times)"),
}

# --- parameter vector ----------------------------------------------------------------------
(K_RHO, K_BETA, K_PCAV, K_PAIR, K_BMIN,
 K_PS, K_PT, K_PRELIEF, K_KRELIEF, K_RELIEF_W,
 K_A1, K_A2, K_L, K_V01, K_V02, K_CI, K_CE, K_MP,
 K_KFLOW, K_M, K_ULIM, K_UVR, K_UVS, K_KVR, K_KVS, K_WV, K_ZV, K_CNULL, K_PCR,
 K_FC, K_FBRK, K_VST, K_BV, K_INV_VST, K_INV_VCOUL,
 K_KSTOP, K_CSTOP,
 K_IM11, K_IM12, K_IM22, K_G1, K_G2,
 N_PARAM) = range(43)
COULOMB_SCALE = 10.0 * math.sqrt(2.0)   # Stribeck velocity / Coulomb tanh velocity scale


def pack(params: Params) -> np.ndarray:
    """The kernel's parameter vector, with derived quantities (areas, flow gain, mass matrix)."""
    f, s, c, v, fr, es = (params.fluid, params.supply, params.cylinder, params.valve,
                          params.friction, params.end_stop)
    k = np.zeros(N_PARAM)
    k[K_RHO], k[K_BETA], k[K_PCAV] = f.density, f.bulk_modulus, f.cavitation_pressure
    k[K_PAIR], k[K_BMIN] = f.air_release_scale, f.min_bulk_fraction
    k[K_PS], k[K_PT] = s.supply_pressure, s.tank_pressure
    k[K_PRELIEF], k[K_KRELIEF], k[K_RELIEF_W] = (s.relief_pressure, s.relief_gain,
                                                 s.relief_smoothing)
    k[K_A1], k[K_A2], k[K_L] = c.area_cap, c.area_rod, c.stroke
    k[K_V01], k[K_V02] = c.dead_volume_cap, c.dead_volume_rod
    k[K_CI], k[K_CE], k[K_MP] = c.internal_leakage, c.external_leakage, c.piston_mass
    # Q = Cd w xv sqrt(2/rho) dp/(dp^2+pcr^2)^(1/4): K_KFLOW is Cd * port_area * sqrt(2/rho).
    k[K_KFLOW] = v.flow_gain(f)
    k[K_M], k[K_ULIM] = v.gradient_ratio, v.command_limit
    k[K_UVR], k[K_UVS] = v.deadzone_lower, v.deadzone_upper
    k[K_KVR], k[K_KVS] = v.slope_lower, v.slope_upper
    k[K_WV], k[K_ZV] = 2.0 * math.pi * v.spool_frequency, v.spool_damping
    k[K_CNULL], k[K_PCR] = v.null_leakage, v.transition_pressure
    k[K_FC], k[K_FBRK] = fr.coulomb, fr.coulomb * fr.breakaway_ratio
    k[K_VST], k[K_BV] = fr.stribeck_velocity, fr.viscous
    # reciprocals [s/m] of the Stribeck velocity and of the Coulomb tanh's scale v_st / (10 sqrt 2)
    k[K_INV_VST], k[K_INV_VCOUL] = 1.0 / fr.stribeck_velocity, COULOMB_SCALE / fr.stribeck_velocity
    k[K_KSTOP], k[K_CSTOP] = es.stiffness, es.damping
    m11, m12, m22, g1, g2 = platform_matrices(params)
    det = m11 * m22 - m12 * m12
    # inverse mass matrix [1/kg]: the accelerations are M^-1 (F - G)
    k[K_IM11], k[K_IM12], k[K_IM22] = m22 / det, -m12 / det, m11 / det
    k[K_G1], k[K_G2] = g1, g2
    return k


def platform_matrices(params: Params) -> tuple[float, float, float, float, float]:
    """Mass matrix entries [kg] and static rod loads [N] of the platform (docs/model.md sec. 6).

    With ``a = 1/2 + e_cg/l1`` and ``b = 1/2 - e_cg/l1`` the rigid beam gives
    ``M11 = M a^2 + I/l1^2 + mp``, ``M12 = M a b - I/l1^2``, ``M22 = M b^2 + I/l1^2 + mp``,
    ``G1 = (M a + mp) g``, ``G2 = (M b + mp) g``. Independent cylinders drop ``M12``.
    """
    pl, mp = params.platform, params.cylinder.piston_mass
    a = 0.5 + pl.cg_offset / pl.spacing
    b = 0.5 - pl.cg_offset / pl.spacing
    j = pl.pitch_inertia / pl.spacing ** 2
    m12 = pl.mass * a * b - j if pl.coupled else 0.0
    return (pl.mass * a * a + j + mp, m12, pl.mass * b * b + j + mp,
            (pl.mass * a + mp) * pl.gravity, (pl.mass * b + mp) * pl.gravity)
