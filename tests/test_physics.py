"""Physics of the truth model against analytic results (docs/model.md, paper eqs. 1-3,
10-14).

Every expected value here comes from a formula (paper eq. 3, orifice equation, oil-spring
stiffness, rigid-beam energy) or from an independent bookkeeping, never from an earlier run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dtaas.control.common import dead_zone_inverse
from dtaas.control.design import full_opening_speed, pack_design
from dtaas.kinematics import inverse_kinematics, lift, pitch_angle
from dtaas.params import Params
from dtaas.plant.analysis import (chamber_inflows, finite_difference_jacobian, fluid_content,
                                  hydraulic_natural_frequency, hydraulic_stiffness,
                                  platform_natural_frequencies,
                                  rk4_with_ledger, steady_flow_state)
from dtaas.plant.equilibrium import equilibrium_state
from dtaas.plant.layout import (D_FORCE, D_LEAK, K_A1, K_A2, K_BETA, K_KFLOW, K_L, K_PCR, K_V01,
                                K_V02, N_CYL_STATE, N_STATE, P1, P2, V, X, XV, XVD, pack)
from dtaas.plant.integrate import rk4_steps
from dtaas.plant.model import (bulk_modulus, dead_zone, end_stop_force, friction_force,
                               orifice_flow, rhs, valve_flows, zero_disturbance)

L_PER_MIN = 1.0 / 60000.0   # m^3/s
CHAMBERS = [(i, j) for i in range(2) for j in (P1, P2)]


def rigid_beam(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """Mass matrix [kg] and static rod loads [N] from the beam's energies (independent of
    ``layout.platform_matrices``).

    With the centre of gravity at ``z_cg = a x1 + b x2`` (``a = 1/2 + e/l1``, ``b = 1 - a``) and
    the pitch rate ``(dx1 - dx2)/l1``, ``T = M dz_cg^2/2 + I dtheta^2/2 + mp (dx1^2 + dx2^2)/2``
    and ``U = g (M z_cg + mp (x1 + x2))``; the mass matrix is the Hessian of ``T`` and the loads
    the gradient of ``U``.
    """
    pl, mp = params.platform, params.cylinder.piston_mass
    a = 0.5 + pl.cg_offset / pl.spacing
    b = 1.0 - a
    cg = np.array([a, b])
    pitch = np.array([1.0, -1.0]) / pl.spacing
    mass = pl.mass * np.outer(cg, cg) + pl.pitch_inertia * np.outer(pitch, pitch) \
        + mp * np.eye(2)
    if not pl.coupled:
        mass = np.diag(np.diag(mass))
    return mass, pl.gravity * (pl.mass * cg + mp)


def command_for_opening(params: Params, opening: float) -> float:
    """Valve command [V] whose dead-zone output (paper eqs. 10-11) is ``opening``."""
    v = params.valve
    if opening >= 0.0:
        return v.deadzone_upper + opening / v.slope_upper
    return v.deadzone_lower + opening / v.slope_lower


# --- 1. steady-state chamber pressures: paper eq. 3 ------------------------------------------

def eq3(ps: float, n: float, m: float, load: float, a1: float, a2: float, kf_xv: float,
        extend: bool) -> tuple[float, float, float]:
    """Paper eq. 3 (tank at zero): ``(p1, p2, v)`` for the rod load ``load`` [N] and the spool's
    ``Cd w x_v sqrt(2/rho)`` of the A side, ``kf_xv``; ``v = q1/A1`` is signed."""
    den = m * m + n ** 3
    if extend:
        pl = load / a1                                  # pL = p1 - n p2
        p1 = (n ** 3 * ps + m * m * pl) / den
        p2 = n * n * (ps - pl) / den
        q1 = m * kf_xv * math.sqrt((ps - pl) / den)
        return p1, p2, q1 / a1
    pl = -load / a2                                     # pL = p2 - p1/n
    p1 = m * m * n * (ps - pl) / den
    p2 = (m * m * ps + n ** 3 * pl) / den
    q1 = m * kf_xv * math.sqrt(n * (ps - pl) / den)
    return p1, p2, -q1 / a1


@pytest.mark.parametrize("p_cr", [1.0e5, 1.0e3], ids=["p_cr-nominal", "p_cr-10mbar"])
@pytest.mark.parametrize("gradient_ratio", [1.0, 0.7])
@pytest.mark.parametrize("extend", [True, False], ids=["extend", "retract"])
def test_steady_pressures_and_speed_match_eq3(hold, extend, gradient_ratio, p_cr):
    """Open loop at a constant 0.3 opening and the static rod loads G_i, tank at zero, no
    friction, leakage or relief: once the speed is steady, ``p1``, ``p2`` and ``v = q1/A1`` of
    both rods are paper eq. 3.

    Eq. 3 is for a pure turbulent orifice; the model's laminar regularisation lowers each edge
    flow by ``eps = 1 - (1 + (p_cr/dp)^2)^(-1/4)``, which moves the pressures by at most
    ``2 eps p`` and the speed by about ``3 eps`` (linearised balance of the two open edges).
    Each tolerance is that bound at the smallest edge drop plus 1e-6 for what is left of the
    start transient after 4 s (it decays to below 1e-8 by then).
    """
    params = Params().replace(
        supply={"tank_pressure": 0.0, "relief_gain": 1e-30},
        friction={"coulomb": 0.0, "viscous": 0.0},
        valve={"null_leakage": 0.0, "transition_pressure": p_cr, "gradient_ratio": gradient_ratio},
        cylinder={"internal_leakage": 0.0, "external_leakage": 0.0})
    k = pack(params)
    c = params.cylinder
    a1, a2, ps = c.area_cap, c.area_rod, params.supply.supply_pressure
    n = a2 / a1
    _, loads = rigid_beam(params)
    opening = 0.3 if extend else -0.3
    u = command_for_opening(params, opening)
    y = np.zeros(N_STATE)
    for i in range(2):                      # at rest, valve closed, p2 = 5 MPa, force balance
        o = i * N_CYL_STATE
        y[o + X] = 0.2 if extend else 0.6
        y[o + P2] = 5.0e6
        y[o + P1] = (loads[i] + a2 * 5.0e6) / a1
    hold(y, [u, u], k, 4.0)
    kf_xv = params.valve.discharge_coefficient * params.valve.port_area \
        * math.sqrt(2.0 / params.fluid.density) * abs(opening)
    for i in range(2):
        o = i * N_CYL_STATE
        assert 0.1 < y[o + X] < 0.7                     # mid-stroke: no end stop involved
        assert y[o + XV] == pytest.approx(opening, abs=1e-12)
        p1, p2, v = eq3(ps, n, gradient_ratio, loads[i], a1, a2, kf_xv, extend)
        dp_min = min(ps - p1, p2) if extend else min(ps - p2, p1)
        eps = 1.0 - (1.0 + (p_cr / dp_min) ** 2) ** -0.25
        assert abs(y[o + P1] - p1) <= (2.0 * eps + 1e-6) * ps
        assert abs(y[o + P2] - p2) <= (2.0 * eps + 1e-6) * ps
        assert abs(y[o + V] / v - 1.0) <= 3.0 * eps + 1e-6


@pytest.mark.parametrize("extend", [True, False], ids=["extend", "retract"])
def test_full_opening_speed_with_friction_matches_flows(hold, extend):
    """Nominal plant (tank 0.3 MPa, friction, leakage) at full opening from rest: the simulated
    rod speeds settle on the speed that balances the truth-model flows against the static load
    plus the friction at that speed (fixed point of ``steady_flow_state``), to 1e-6."""
    params = Params()
    k = pack(params)
    _, loads = rigid_beam(params)
    x0 = 0.1 if extend else 0.7
    opening = 1.0 if extend else -1.0
    y = equilibrium_state(params, x0, x0)
    u = params.valve.command_limit * opening
    hold(y, [u, u], k, 0.8)
    for i in range(2):
        v = 0.0
        for _ in range(30):                 # friction changes the load: iterate v -> load -> v
            v_new, p1, p2 = steady_flow_state(params, opening, loads[i] + friction_force(v, k))
            converged = abs(v_new - v) < 1e-13
            v = v_new
            if converged:
                break
        else:
            pytest.fail("friction fixed point did not converge")
        o = i * N_CYL_STATE
        assert 0.05 < y[o + X] < 0.75
        assert y[o + V] == pytest.approx(v, rel=1e-6)
        assert y[o + P1] == pytest.approx(p1, rel=1e-5)
        assert y[o + P2] == pytest.approx(p2, rel=1e-5)
        if extend:      # docs/model.md sec. 12 derived check: full-open extension about 0.24 m/s
            assert v == pytest.approx(0.24, rel=0.05)


# --- friction (docs/model.md sec. 6: Simscape Translational Friction) -------------------------

@settings(deadline=None)
@given(v=st.floats(-1.0, 1.0), coulomb=st.floats(0.0, 2000.0), ratio=st.floats(1.0, 3.0),
       v_st=st.floats(1e-3, 0.1), viscous=st.floats(0.0, 2e4))
def test_friction_force_formula(v, coulomb, ratio, v_st, viscous):
    """``F = sqrt(2e) (F_brk - F_C) exp(-(v/v_St)^2) v/v_St + F_C tanh(v/v_Coul) + b v`` with
    ``v_Coul = v_St / (10 sqrt 2)`` (Simscape's ``v_St = sqrt(2) v_brk``, ``v_Coul = v_brk/10``).
    """
    k = pack(Params().replace(friction={"coulomb": coulomb, "breakaway_ratio": ratio,
                                        "stribeck_velocity": v_st, "viscous": viscous}))
    r = v / v_st
    expected = (math.sqrt(2.0 * math.e) * (ratio - 1.0) * coulomb * math.exp(-r * r) * r
                + coulomb * math.tanh(v / (v_st / (10.0 * math.sqrt(2.0)))) + viscous * v)
    scale = ratio * coulomb + viscous * abs(v)
    assert friction_force(v, k) == pytest.approx(expected, rel=1e-13, abs=1e-13 * scale)


def test_friction_peaks_at_breakaway_force():
    """At the breakaway velocity ``v_brk = v_St / sqrt 2`` the Stribeck and Coulomb terms add up
    to the breakaway force (``tanh(10)`` short of it by 4e-9 of F_C), plus the viscous term."""
    params = Params()
    k = pack(params)
    fr = params.friction
    v_brk = fr.stribeck_velocity / math.sqrt(2.0)
    for sign in (1.0, -1.0):
        f = friction_force(sign * v_brk, k)
        assert f == pytest.approx(sign * (fr.breakaway_ratio * fr.coulomb + fr.viscous * v_brk),
                                  rel=1e-8)


# --- 2. hydraulic natural frequency -----------------------------------------------------------

def hydraulic_pair(jac: np.ndarray, i: int) -> complex:
    """The mechanical-hydraulic eigenvalue of cylinder ``i`` (x, v, p1, p2 block), Im > 0."""
    idx = [i * N_CYL_STATE + j for j in (X, V, P1, P2)]
    ev = np.linalg.eigvals(jac[np.ix_(idx, idx)])
    return ev[np.argmax(ev.imag)]


def linear_params(coupled: bool) -> Params:
    """Friction made linear (no Coulomb or Stribeck term, 100 N s/m viscous) so that the plant
    has a Jacobian at rest; the tanh Coulomb term has a 1e6 N s/m slope at v = 0."""
    return Params().replace(platform={"coupled": coupled},
                            friction={"coulomb": 0.0, "breakaway_ratio": 1.0, "viscous": 100.0})


@pytest.mark.parametrize("x", [0.1, 0.4, 0.7])
def test_hydraulic_natural_frequency_matches_formula(x):
    """Independent cylinders, valve closed, at the equilibrium: the imaginary part of the
    hydraulic eigenvalue pair of the finite-difference Jacobian equals
    ``omega_h = sqrt(beta (A1^2/V1 + A2^2/V2) / m)`` with the cylinder's diagonal mass.

    The formula is the lossless oil spring. The losses left in the model (closed-edge and
    cross-piston leakage, 100 N s/m viscous friction) damp the pair by zeta ~ 2e-3 (checked
    below), which lowers the damped frequency by zeta^2/2 ~ 2e-6; the central differences add
    ~1e-9. So 1e-3 is a generous tolerance, still a tenth of what a 2 % error in an area, a
    volume or the bulk modulus would give.
    """
    params = linear_params(coupled=False)
    k = pack(params)
    y = equilibrium_state(params, x, x)
    jac = finite_difference_jacobian(y, np.zeros(2), zero_disturbance(), k)
    mass, _ = rigid_beam(params)
    for i in range(2):
        lam = hydraulic_pair(jac, i)
        omega = hydraulic_natural_frequency(params, x, mass[i, i])
        assert -lam.real / abs(lam) < 5e-3           # lightly damped, as the losses imply
        assert lam.imag == pytest.approx(omega, rel=1e-3)


def test_coupled_platform_frequencies_match_modes():
    """Coupled platform: the two hydraulic pairs of the full Jacobian are the modes of
    ``M^-1 diag(k_h1, k_h2)`` with the rigid-beam mass matrix (rods at different strokes)."""
    params = linear_params(coupled=True)
    k = pack(params)
    y = equilibrium_state(params, 0.25, 0.55)
    jac = finite_difference_jacobian(y, np.zeros(2), zero_disturbance(), k)
    idx = [i * N_CYL_STATE + j for i in range(2) for j in (X, V, P1, P2)]
    ev = np.linalg.eigvals(jac[np.ix_(idx, idx)])
    imag = np.sort(ev.imag[ev.imag > 1.0])
    assert len(imag) == 2
    mass, _ = rigid_beam(params)
    stiffness = np.diag([hydraulic_stiffness(params, 0.25), hydraulic_stiffness(params, 0.55)])
    modes = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(mass, stiffness)).real))
    np.testing.assert_allclose(imag, modes, rtol=1e-3)
    np.testing.assert_allclose(platform_natural_frequencies(params, 0.25, 0.55), modes,
                               rtol=1e-12)


def test_natural_frequency_about_20_hz_for_one_tonne():
    """docs/model.md sec. 12 derived check: about 20 Hz at mid stroke for 1 t per cylinder at 1 GPa.
    Linearised, independent cylinders, platform arranged so each diagonal mass is 1000 kg."""
    mp = Params().cylinder.piston_mass
    spacing = Params().platform.spacing
    # cg centred: M11 = M22 = M/4 + I/l1^2 + mp = 1000 kg
    params = linear_params(coupled=False).replace(
        platform={"cg_offset": 0.0, "mass": 2000.0,
                  "pitch_inertia": (1000.0 - 500.0 - mp) * spacing ** 2})
    mass, _ = rigid_beam(params)
    assert mass[0, 0] == pytest.approx(1000.0)
    x = 0.5 * params.cylinder.stroke
    y = equilibrium_state(params, x, x)
    jac = finite_difference_jacobian(y, np.zeros(2), zero_disturbance(), pack(params))
    f = hydraulic_pair(jac, 0).imag / (2.0 * math.pi)
    assert f == pytest.approx(20.0, rel=0.1)


# --- 3. continuity and fluid-mass balance -----------------------------------------------------

@settings(deadline=None, max_examples=300)
@given(x=st.floats(0.0, 0.8), v=st.floats(-0.4, 0.4), p1=st.floats(-5e4, 2e7),
       p2=st.floats(-5e4, 2e7), xv=st.floats(-1.2, 1.2))
def test_continuity_pointwise(x, v, p1, p2, xv):
    """At any state, each chamber's pressure rate satisfies continuity with the pressure-
    dependent bulk modulus: ``V dp/dt / beta(p) + dV/dt = Q_in`` (docs/model.md sec. 5), with
    ``dV1/dt = A1 v``, ``dV2/dt = -A2 v`` and ``Q_in`` the valve, leakage and relief flows."""
    k = pack(Params())
    y = np.zeros(N_STATE)
    for i in range(2):
        o = i * N_CYL_STATE
        y[o + X], y[o + V], y[o + P1], y[o + P2], y[o + XV] = x, v, p1, p2, xv
    dydt = np.zeros(N_STATE)
    dist = zero_disturbance()
    rhs(y, np.zeros(2), dist, k, dydt)
    v1 = k[K_V01] + k[K_A1] * x
    v2 = k[K_V02] + k[K_A2] * (k[K_L] - x)
    for i in range(2):
        o = i * N_CYL_STATE
        q1, q2 = chamber_inflows(y, i, dist, k)
        scale = abs(q1) + abs(q2) + k[K_A1] * abs(v) + 1e-9
        lhs1 = v1 * dydt[o + P1] / bulk_modulus(p1, k) + k[K_A1] * v
        lhs2 = v2 * dydt[o + P2] / bulk_modulus(p2, k) - k[K_A2] * v
        assert abs(lhs1 - q1) <= 1e-12 * scale
        assert abs(lhs2 - q2) <= 1e-12 * scale


@settings(deadline=None, max_examples=200)
@given(state=st.lists(st.floats(-1.0, 1.0), min_size=8, max_size=8),
       force=st.floats(-2e4, 2e4), coupled=st.booleans(), cg=st.floats(-0.5, 0.5))
def test_platform_mechanics_pointwise(state, force, coupled, cg):
    """The rods' accelerations solve ``M acc = F - G`` with the mass matrix and loads of the
    rigid beam's energies (:func:`rigid_beam`) and ``F = A1 p1 - A2 p2 - F_friction +
    F_endstop + F_ext`` (docs/model.md sec. 6)."""
    params = Params().replace(platform={"coupled": coupled, "cg_offset": cg})
    k = pack(params)
    y = np.zeros(N_STATE)
    for i in range(2):
        o = i * N_CYL_STATE
        s = state[4 * i: 4 * i + 4]
        y[o + X] = 0.4 + 0.41 * s[0]            # a little beyond both end stops too
        y[o + V] = 0.3 * s[1]
        y[o + P1], y[o + P2] = 1e7 * (1 + s[2]), 1e7 * (1 + s[3])
    dist = zero_disturbance()
    dist[0, D_FORCE] = force
    dydt = np.zeros(N_STATE)
    rhs(y, np.zeros(2), dist, k, dydt)
    mass, loads = rigid_beam(params)
    f = np.empty(2)
    for i in range(2):
        o = i * N_CYL_STATE
        f[i] = (k[K_A1] * y[o + P1] - k[K_A2] * y[o + P2] - friction_force(y[o + V], k)
                + end_stop_force(y[o + X], y[o + V], k) + dist[i, D_FORCE] - loads[i])
    acc = np.array([dydt[V], dydt[N_CYL_STATE + V]])
    np.testing.assert_allclose(mass @ acc, f, rtol=1e-9, atol=1e-9 * (np.abs(f).max() + 1e4))


def test_chamber_fluid_mass_balance_over_run():
    """Oil-mass books of all four chambers close to 1e-9 over a 1.5 s run.

    With a constant bulk modulus ``beta`` the oil mass of a chamber is ``rho0 V exp(p/beta)``,
    and continuity is ``d/dt [V exp(p/beta)] = exp(p/beta) Q_in`` where ``Q_in`` is the flow
    through the valve edges, minus cross-piston and external leakage, port relief and the
    disturbance leak (everything but the piston displacement). ``rk4_with_ledger`` integrates
    that right-hand side next to the state with the same RK4 stages; the books close if the
    pressure equations use the right volumes, areas, signs and bulk modulus. The run keeps every
    chamber above 1 MPa, where ``bulk_modulus`` is exactly ``beta``, and the cap sides well above
    tank, where the 1.2 L/min disturbance leak acts in full. Its state trajectory must be the
    plant's own ``rk4_steps``, bit for bit.
    """
    params = Params()
    k = pack(params)
    y = equilibrium_state(params, 0.3, 0.5)
    y_plant = y.copy()
    work = np.empty((5, N_STATE))
    dist = zero_disturbance()
    dist[:, D_LEAK] = 2.0e-5
    ledger = np.zeros(4)

    def contents(s):
        return np.array([*fluid_content(s, 0, k), *fluid_content(s, 1, k)])

    c0 = contents(y)
    worst, p_min, cap_min = 0.0, np.inf, np.inf
    ts, sub = params.simulation.sample_time, params.simulation.substeps
    for j in range(1500):
        t = j * ts
        u = np.array([3.5 + 2.0 * math.sin(math.pi * t), -4.0 + 2.0 * math.sin(math.pi * t)])
        rk4_with_ledger(y, u, dist, k, ts / sub, sub, ledger)
        rk4_steps(y_plant, u, dist, k, ts / sub, sub, work)
        assert np.array_equal(y, y_plant)
        worst = max(worst, float(np.max(np.abs(contents(y) - c0 - ledger) / c0)))
        p_min = min(p_min, min(y[i * N_CYL_STATE + j] for i, j in CHAMBERS))
        cap_min = min(cap_min, y[P1], y[N_CYL_STATE + P1])
    assert bulk_modulus(p_min, k) == k[K_BETA]
    assert cap_min > params.supply.tank_pressure + 1.0e6
    assert np.all(np.abs(ledger) / c0 > 0.01)      # the books did move: oil went in and out
    assert worst <= 1e-9


# --- 4. kinematics (paper eq. 1) --------------------------------------------------------------

@given(x1=st.floats(0.0, 0.8), x2=st.floats(0.0, 0.8), spacing=st.floats(1.0, 2.5))
def test_pitch_and_lift_eq1(x1, x2, spacing):
    """Pitch is the angle of the beam joining the rod tops (at horizontal distance l1) with the
    horizontal, lift the height of its midpoint (paper eq. 1, l1 horizontal)."""
    assert pitch_angle(x1, x2, spacing) == pytest.approx(math.atan2(x1 - x2, spacing),
                                                         abs=1e-15)
    assert lift(x1, x2) == pytest.approx(x2 + (x1 - x2) / 2.0, abs=1e-15)


def test_pitch_angle_known_values():
    assert pitch_angle(0.5, 0.5, 1.6) == 0.0
    assert pitch_angle(1.6, 0.0, 1.6) == pytest.approx(math.pi / 4.0, rel=1e-15)
    assert pitch_angle(0.0, 0.8, 1.6) == pytest.approx(-math.atan(0.5), rel=1e-15)


@given(z=st.floats(0.0, 0.8), theta=st.floats(-0.4, 0.4), spacing=st.floats(1.0, 2.5))
def test_inverse_kinematics_round_trip(z, theta, spacing):
    """(z, theta) -> (x1, x2) -> (z, theta) is the identity, and x1 - x2 = l1 tan(theta)."""
    x1, x2 = inverse_kinematics(z, theta, spacing)
    assert x1 - x2 == pytest.approx(spacing * math.tan(theta), abs=1e-14)
    assert lift(x1, x2) == pytest.approx(z, abs=1e-15)
    assert pitch_angle(x1, x2, spacing) == pytest.approx(theta, abs=1e-14)


@given(x1=st.floats(0.0, 0.8), x2=st.floats(0.0, 0.8), spacing=st.floats(1.0, 2.5))
def test_forward_kinematics_round_trip(x1, x2, spacing):
    z, theta = lift(x1, x2), pitch_angle(x1, x2, spacing)
    b1, b2 = inverse_kinematics(z, theta, spacing)
    assert b1 == pytest.approx(x1, abs=1e-14)
    assert b2 == pytest.approx(x2, abs=1e-14)


# --- 7. dead zone and its inverse (paper eqs. 10-14) ------------------------------------------

slopes = st.floats(0.05, 0.5)
breaks = st.floats(0.1, 3.0)


@settings(deadline=None, max_examples=300)
@given(u_vr=breaks, u_vs=breaks, k_vr=slopes, k_vs=slopes, width=st.floats(0.01, 0.5),
       frac=st.floats(0.0, 1.0), negative=st.booleans())
def test_dead_zone_inverse_is_identity_outside_band(u_vr, u_vs, k_vr, k_vs, width, frac,
                                                    negative):
    """``dead_zone(dead_zone_inverse(xv_d))`` == xv_d to 1e-9 once the desired opening is 12
    smoothing widths (in volts of command, ``|xv_d|/k_vs``) out of the band: the blend's tail
    ``exp(-2 |xv_d| / (k_vs w))`` times the jump across the band (< 30 V) times the slope stays
    below 1e-9 there."""
    xmin = 12.0 * width * k_vs
    assume(xmin < 1.0)
    xv_d = xmin + frac * (1.0 - xmin)
    xv_d = -xv_d if negative else xv_d
    u = dead_zone_inverse(xv_d, -u_vr, u_vs, k_vr, k_vs, width)
    assert abs(dead_zone(u, -u_vr, u_vs, k_vr, k_vs) - xv_d) <= 1e-9


@settings(deadline=None, max_examples=300)
@given(u_vr=breaks, u_vs=breaks, k_vr=slopes, k_vs=slopes,
       xv_d=st.floats(-1.0, 1.0).filter(lambda s: s != 0.0))
def test_dead_zone_inverse_hard_switch_is_exact(u_vr, u_vs, k_vr, k_vs, xv_d):
    """Width 0 (the paper's hard switch, eq. 13): exact inverse to rounding for any nonzero
    opening; the rounding bound is a few ulps of the command times the slope."""
    u = dead_zone_inverse(xv_d, -u_vr, u_vs, k_vr, k_vs, 0.0)
    out = dead_zone(u, -u_vr, u_vs, k_vr, k_vs)
    slope, brk = (k_vs, u_vs) if xv_d > 0 else (k_vr, u_vr)
    assert abs(out - xv_d) <= 4.0 * np.finfo(float).eps * (abs(xv_d) + slope * brk)
    if abs(xv_d) > 1e-9:                                # the command leaves the dead band
        assert (u > u_vs) if xv_d > 0 else (u < -u_vr)


def test_dead_zone_inverse_of_nominal_valve_reaches_full_opening():
    v = Params().valve
    args = (v.deadzone_lower, v.deadzone_upper, v.slope_lower, v.slope_upper)
    assert dead_zone_inverse(1.0, *args, 0.0) == pytest.approx(v.command_limit, rel=1e-15)
    assert dead_zone_inverse(-1.0, *args, 0.0) == pytest.approx(-v.command_limit, rel=1e-15)


# --- 8. orifice and valve flows ---------------------------------------------------------------

def turbulent(params: Params, opening: float, dp: float) -> float:
    """Sharp-edged orifice ``Q = Cd A x_v sqrt(2 dp / rho)`` [m^3/s]."""
    v = params.valve
    return v.discharge_coefficient * v.port_area * opening \
        * math.sqrt(2.0 * dp / params.fluid.density)


@settings(deadline=None)
@given(opening=st.floats(0.01, 1.0), ratio=st.floats(30.0, 300.0))
def test_orifice_turbulent_at_large_drop(opening, ratio):
    """Far above p_cr the orifice is ``Cd A x_v sqrt(2 dp/rho)``, low by the regularisation
    factor ``(1 + (p_cr/dp)^2)^(-1/4)``, i.e. by less than ``(p_cr/dp)^2/4``."""
    params = Params()
    k = pack(params)
    dp = ratio * k[K_PCR]
    q = orifice_flow(k[K_KFLOW], opening, dp, k[K_PCR])
    deficit = 1.0 - q / turbulent(params, opening, dp)
    assert -1e-14 <= deficit <= 0.25 / ratio ** 2 + 1e-14


def test_orifice_laminar_near_zero():
    """Near zero drop the flow is linear with the finite slope ``K x_v / sqrt(p_cr)``, odd in
    ``dp`` and increasing everywhere (nothing singular at dp = 0)."""
    k = pack(Params())
    kf, pcr = k[K_KFLOW], k[K_PCR]
    for dp in (1e-3, 1.0, 10.0, 100.0):          # |dp| <= 1e-3 p_cr
        linear = kf * 0.5 * dp / math.sqrt(pcr)
        assert orifice_flow(kf, 0.5, dp, pcr) == pytest.approx(linear, rel=(dp / pcr) ** 2 + 1e-14)
    drops = np.logspace(-3, 7.5, 200)
    grid = np.concatenate([-drops[::-1], [0.0], drops])
    q = np.array([orifice_flow(kf, 0.5, d, pcr) for d in grid])
    assert np.all(np.diff(q) > 0.0)
    np.testing.assert_array_equal(q[:200], -q[:-201:-1])
    assert orifice_flow(kf, 0.5, 0.0, pcr) == 0.0


@pytest.mark.parametrize("gradient_ratio", [1.0, 0.7])
def test_valve_rated_flow_per_edge(gradient_ratio):
    """At full opening and 5 bar across each open edge the default valve's turbulent flow is
    16 L/min on the A side and m times that on the B side (docs/model.md sec. 11). The laminar
    regularisation takes (1 + (1 bar / 5 bar)^2)^(-1/4), 0.98 %, off that. Null leakage off so
    that each returned flow is one edge."""
    params = Params().replace(valve={"null_leakage": 0.0, "gradient_ratio": gradient_ratio})
    k = pack(params)
    ps, pt, dp = params.supply.supply_pressure, params.supply.tank_pressure, 5.0e5
    reg = (1.0 + (k[K_PCR] / dp) ** 2) ** -0.25
    rated = 16.0 * L_PER_MIN
    q_a, q_b = valve_flows(1.0, ps - dp, pt + dp, k)       # P->A in, B->T out
    assert q_a / reg == pytest.approx(rated, rel=1e-12)
    assert -q_b / reg == pytest.approx(gradient_ratio * rated, rel=1e-12)
    q_a, q_b = valve_flows(-1.0, pt + dp, ps - dp, k)      # A->T out, P->B in
    assert -q_a / reg == pytest.approx(rated, rel=1e-12)
    assert q_b / reg == pytest.approx(gradient_ratio * rated, rel=1e-12)
    assert q_b == pytest.approx(gradient_ratio * rated, rel=0.01)
    rates = []
    for xv in (1.0, 1.3):                                  # the port opening clips at full
        y = equilibrium_state(params, 0.4, 0.4)
        y[XV] = xv
        dydt = np.zeros(N_STATE)
        rhs(y, np.zeros(2), zero_disturbance(), k, dydt)
        rates.append(dydt[[P1, P2]])
    np.testing.assert_array_equal(rates[0], rates[1])


@pytest.mark.parametrize("gradient_ratio", [1.0, 0.7])
@pytest.mark.parametrize("extend", [True, False], ids=["extend", "retract"])
def test_full_opening_speed_from_flows(extend, gradient_ratio):
    """No-load full-opening speed from the truth-model flows equals eq. 3 with the tank
    pressure (``v = m Kf sqrt((ps - n pt)/(m^2+n^3))/A1`` extending, ``m Kf sqrt(n (ps -
    pt/n)/(m^2+n^3))/A1`` retracting) within the regularisation bound, with leakage off; and
    the controllers' design model (``full_opening_speed``) agrees with the nominal truth model,
    leakage on, within 2e-3 (it neglects leakage and regularisation, each ~1e-4..1e-3)."""
    base = Params().replace(valve={"gradient_ratio": gradient_ratio})
    tight = base.replace(valve={"null_leakage": 0.0}, cylinder={"internal_leakage": 0.0})
    c, s = base.cylinder, base.supply
    n, m = c.area_rod / c.area_cap, gradient_ratio
    kf = base.valve.discharge_coefficient * base.valve.port_area \
        * math.sqrt(2.0 / base.fluid.density)
    opening = 1.0 if extend else -1.0
    v, p1, p2 = steady_flow_state(tight, opening, 0.0)
    den = m * m + n ** 3
    if extend:
        expected = m * kf * math.sqrt((s.supply_pressure - n * s.tank_pressure) / den)
    else:
        expected = -m * kf * math.sqrt(n * (s.supply_pressure - s.tank_pressure / n) / den)
    expected /= c.area_cap
    dp_min = min(s.supply_pressure - p1, p2 - s.tank_pressure) if extend else \
        min(s.supply_pressure - p2, p1 - s.tank_pressure)
    eps = 1.0 - (1.0 + (base.valve.transition_pressure / dp_min) ** 2) ** -0.25
    assert abs(v / expected - 1.0) <= 3.0 * eps
    d = pack_design(base)
    for load in (0.0, *rigid_beam(base)[1]):
        v, p1, p2 = steady_flow_state(base, opening, load)
        design = full_opening_speed(p1, p2, extend, d)
        assert design * opening == pytest.approx(v, rel=2e-3)


# --- 9. equilibrium ---------------------------------------------------------------------------

EQUILIBRIUM_CASES = {
    "nominal": {},
    "independent": {"platform": {"coupled": False}},
    "no-cross-leak": {"cylinder": {"internal_leakage": 0.0}},
    "gradient-0.7": {"valve": {"gradient_ratio": 0.7}},
    "heavy-rear": {"platform": {"cg_offset": -0.3, "mass": 3000.0}},
}


@pytest.mark.parametrize("case", list(EQUILIBRIUM_CASES))
@pytest.mark.parametrize("xs", [(0.3, 0.5), (0.05, 0.75)])
def test_equilibrium_state(case, xs):
    """``equilibrium_state``: rods at the requested strokes, at rest, spool at null; zero
    acceleration (``A1 p1 - A2 p2 = G``) and pressures on their slow manifold: both chambers'
    rates imply the same rod velocity (``V1 dp1/dt/(beta A1) = -V2 dp2/dt/(beta A2)``), which
    is a leakage rate: ``|V dp/dt / beta| <= (2 C_null + Ci) ps``."""
    params = Params().replace(**EQUILIBRIUM_CASES[case])
    k = pack(params)
    y = equilibrium_state(params, *xs)
    dydt = np.zeros(N_STATE)
    rhs(y, np.zeros(2), zero_disturbance(), k, dydt)
    ps = params.supply.supply_pressure
    leak_bound = (2.0 * params.valve.null_leakage + params.cylinder.internal_leakage) * ps
    for i in range(2):
        o = i * N_CYL_STATE
        assert y[o + X] == xs[i]
        assert y[o + V] == y[o + XV] == y[o + XVD] == 0.0
        assert params.supply.tank_pressure < y[o + P2] < ps
        assert abs(dydt[o + V]) <= 1e-9                           # m/s^2
        q1 = (k[K_V01] + k[K_A1] * xs[i]) * dydt[o + P1] / k[K_BETA]
        q2 = (k[K_V02] + k[K_A2] * (k[K_L] - xs[i])) * dydt[o + P2] / k[K_BETA]
        assert abs(q1 / k[K_A1] + q2 / k[K_A2]) <= 1e-9 * abs(q1 / k[K_A1]) + 1e-15
        assert abs(q1) <= leak_bound and abs(q2) <= leak_bound


def test_equilibrium_does_not_ring(hold):
    """From ``equilibrium_state`` with the valve closed, the rods only creep: over 0.5 s the
    speed never exceeds 1.5 times the leakage drift speed implied at the start (an
    off-manifold start rings at the hydraulic frequency with far larger speeds)."""
    params = Params()
    k = pack(params)
    y = equilibrium_state(params, 0.3, 0.5)
    dist = zero_disturbance()
    drift = [abs(chamber_inflows(y, i, dist, k)[0]) / k[K_A1] for i in range(2)]
    speeds = np.zeros(2)
    for _ in range(500):
        hold(y, [0.0, 0.0], k, 1.0e-3)
        speeds = np.maximum(speeds, np.abs([y[V], y[N_CYL_STATE + V]]))
    for i in range(2):
        assert speeds[i] <= 1.5 * drift[i]
        assert drift[i] < 1e-4          # a closed, overlapped valve: below 0.1 mm/s
