"""Controller laws against hand-computed values, the RBF's growth and merging, safety."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from dtaas import Params, load_gains
from dtaas.control.common import dead_zone_inverse, integrate_allowed
from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.control.design import pack_design
from dtaas.control import layout as L
from dtaas.control.gains import GainSet
from dtaas.control.layout import (N_STATE, RBF_DIM, S_CENTRES, S_INTEG, S_NODES, S_WEIGHTS)
from dtaas.control.rbf import rbf_step

P = Params()
A1, A2 = P.cylinder.area_cap, P.cylinder.area_rod
N = A2 / A1
PS, PT = P.supply.supply_pressure, P.supply.tank_pressure
KF = P.valve.discharge_coefficient * P.valve.port_area * math.sqrt(2 / P.fluid.density)
KVS, KVR = 1 / (10 - 1.2), 1 / (10 - 1.5)
TS = 1e-3


def full_open_speed_extend(p1, p2):
    """Eq. 3 (xv > 0, m = 1) with a tank pressure, solved by hand for the rod speed [m/s]:
    Q1 = Kf sqrt(ps - p1), Q2 = n Q1 = Kf sqrt(p2 - pt), pL = p1 - n p2."""
    pl = p1 - N * p2
    return KF * math.sqrt((PS - N * PT - pl) / (1 + N ** 3)) / A1


def gains_with(section, **changes):
    paper = load_gains("paper")
    values = {k: dict(v) for k, v in paper.values.items()}
    values[section].update(changes)
    return GainSet("test", values)


def test_pid_matches_hand_computation():
    gains = gains_with("pid", velocity_feedforward=0.5)
    c = Controller("pid", gains)
    # sample 1: e = 2 mm, no integral yet, derivative filter starts at 0
    u1 = c.update(Measurement(0.300, 8e6, 8e6), Reference(0.302, 0.01))
    assert u1 == pytest.approx(0.19 * 2.0 + 0.5 * 10.0, rel=1e-12)
    # sample 2: x moved 0.01 mm; integral = 2 mm * 1 ms; filtered derivative a * dx/dt
    u2 = c.update(Measurement(0.30001, 8e6, 8e6), Reference(0.302, 0.01))
    a = TS / (0.01 + TS)
    expected = (0.19 * 1.99 + 0.15 * 2.0 * TS - 0.003 * a * 0.01 / TS + 0.5 * 10.0)
    assert u2 == pytest.approx(expected, rel=1e-12)


def test_smc_matches_hand_computation():
    c = Controller("smc")
    p1, p2 = 9e6, 7e6
    u = c.update(Measurement(0.3, p1, p2), Reference(0.3005, 0.002))
    e = -0.0005                       # m; s = e on the first sample
    drift = -P.cylinder.internal_leakage * (p1 - p2) / A1
    num = -drift + 0.002 - 0.8 * e - (5 + 5) * e - 0.002 * max(-1.0, e / 0.001)
    assert num > 0
    assert u == pytest.approx(num / (KVS * full_open_speed_extend(p1, p2)), rel=1e-9)
    assert c.diagnostics.surface == pytest.approx(e)


def test_asmc_without_observer_matches_hand_computation():
    gains = gains_with("asmc", observer=False)
    c = Controller("asmc", gains)
    p1, p2 = 9e6, 7e6
    u = c.update(Measurement(0.3, p1, p2), Reference(0.302, 0.0))
    e = -0.002                        # m
    s_mm = -2.0
    # power-rate terms in mm units, converted back to m/s
    reach_mm = 2.0 * abs(s_mm) ** 0.6 * max(-1.0, s_mm / 1.0) + 5.0 * abs(s_mm) ** 0.6 * s_mm
    drift = -P.cylinder.internal_leakage * (p1 - p2) / A1
    v_d = -drift - 0.8 * e - 5.0 * e - reach_mm * 1e-3
    xv_d = min(v_d / full_open_speed_extend(p1, p2), 1.0)
    chi = 0.5 * (1 + math.tanh(xv_d / (KVS * 0.35)))
    expected = (xv_d / KVS + 1.2) * chi + (xv_d / KVR - 1.5) * (1 - chi)
    assert u == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("kind", list(L.KINDS))
def test_active_damping_is_the_high_passed_load_pressure(kind):
    """Every law with damping gain k [V/MPa]: its command minus the same law's without damping
    is -k (pL - LP(pL)), pL = p1 - n p2, LP the backward-Euler low pass of the damping filter
    started at the first pL; a held load pressure passes out of it, a fault restarts it."""
    k, tau = 0.15, 0.05
    damped = Controller(kind, gains_with(kind, damping_gain=k, damping_filter=tau))
    plain = Controller(kind)
    a = TS / (tau + TS)
    p2 = 6.0e6
    low = None
    for i, p1 in enumerate([9.0e6] * 3 + [9.5e6] * 1500):
        m, r = Measurement(0.3 + 1e-9 * (i % 2), p1, p2), Reference(0.3002, 0.0)  # not stale
        pl = p1 - N * p2
        low = pl if low is None else low
        low += a * (pl - low)
        expected = -k * 1e-6 * (pl - low)
        assert damped.update(m, r) - plain.update(m, r) == pytest.approx(expected, abs=1e-12), i
    assert abs(expected) < 1e-12                          # 1.5 s at the new load: passed out
    bad = Measurement(math.nan, 9.5e6, p2)
    assert damped.update(bad, Reference(0.3)) == plain.update(bad, Reference(0.3)) == 0.0
    m = Measurement(0.3, 12.0e6, p2)                      # good data again, on a new load:
    assert damped.update(m, Reference(0.3)) == plain.update(m, Reference(0.3))   # no kick


def test_integrate_allowed_is_conditional_integration():
    assert integrate_allowed(5.0, 10.0, 1.0)
    assert not integrate_allowed(10.0, 10.0, 1.0)
    assert integrate_allowed(10.0, 10.0, -1.0)
    assert not integrate_allowed(-12.0, 10.0, -1.0)


def test_pid_integral_frozen_while_saturated():
    c = Controller("pid")
    for _ in range(100):     # 100 mm error: command far beyond +10 V
        u = c.update(Measurement(0.2, 8e6, 8e6), Reference(0.3))
    assert u == 10.0
    assert c._state[S_INTEG] == 0.0       # pushing further out: never integrated


def _rbf_gains(**changes):
    g = load_gains("paper").vector("asmc", P)
    for k, v in changes.items():
        g[getattr(L, k)] = v
    return g


def test_rbf_grows_where_no_node_covers_the_input_and_respects_the_cap():
    g = _rbf_gains(G_MAX_NODES=3, G_ADD_DIST=0.6, G_ADD_SURFACE=5e-4)
    st_ = np.zeros(N_STATE)
    rbf_step(st_, g, 0.0, 0.0, 0.0, 0.0, TS, True, 0.0)
    assert st_[S_NODES] == 1                       # the first sample always seeds a node
    rbf_step(st_, g, 0.1, 0.0, 0.0, 1.0, TS, True, 0.0)  # near the first node: no growth
    assert st_[S_NODES] == 1
    rbf_step(st_, g, 2.0, 0.0, 0.0, 1e-5, TS, True, 0.0)  # far, but |s| below add_surface
    assert st_[S_NODES] == 1
    rbf_step(st_, g, 2.0, 0.0, 0.0, 1e-3, TS, True, 0.0)  # far and |s| large: grows
    assert st_[S_NODES] == 2
    assert st_[S_CENTRES + RBF_DIM] == pytest.approx(2.0)
    rbf_step(st_, g, -2.0, 0.0, 0.0, 1e-3, TS, True, 0.0)
    rbf_step(st_, g, 0.0, 3.0, 0.0, 1e-3, TS, True, 0.0)  # cap of 3 reached
    assert st_[S_NODES] == 3


def test_rbf_merges_close_centres_into_their_mean_and_sums_weights():
    g = _rbf_gains(G_MERGE_DIST=0.3, G_CENTRE_RATE=0.0, G_GAMMA=0.0, G_WIDTH=0.6)
    st_ = np.zeros(N_STATE)
    st_[S_NODES] = 2
    st_[S_CENTRES:S_CENTRES + 3] = [0.0, 0.0, 0.0]
    st_[S_CENTRES + 3:S_CENTRES + 6] = [0.2, 0.0, 0.0]
    st_[S_WEIGHTS], st_[S_WEIGHTS + 1] = 0.01, 0.03
    f_before = rbf_step(st_, g, 0.1, 0.0, 0.0, 0.0, TS, False, 0.0)
    assert st_[S_NODES] == 1
    assert st_[S_CENTRES] == pytest.approx(0.1)
    assert st_[S_WEIGHTS] == pytest.approx(0.04)
    f_after = rbf_step(st_, g, 0.1, 0.0, 0.0, 0.0, TS, False, 0.0)
    # both old nodes were 0.1 from the input; the merged one sits on it: the output moves
    # only by the Gaussian factor exp(-0.1^2 / (2 b^2)) of the width b = 0.6
    assert f_after * math.exp(-0.01 / (2 * 0.36)) == pytest.approx(f_before, rel=1e-12)


def _reference_network_step(st_, g, z, s, dt):
    """The network of eqs. 15-19 written plainly (lists, no shortcuts): output, growth,
    adaptation, winner move, and the merge check against every other node."""
    n = int(st_[S_NODES])
    centres = [st_[S_CENTRES + j * RBF_DIM:S_CENTRES + (j + 1) * RBF_DIM].copy()
               for j in range(n)]
    weights = [st_[S_WEIGHTS + j] for j in range(n)]
    d2 = [float(np.sum((z - c) ** 2)) for c in centres]
    h = [math.exp(-q / (2 * g[L.G_WIDTH] ** 2)) for q in d2]
    f_hat = sum(w * hj for w, hj in zip(weights, h))
    weights = [w + dt * (g[L.G_GAMMA] * s * hj - g[L.G_SIGMA] * w) for w, hj in zip(weights, h)]
    near = int(np.argmin(d2)) if n else -1
    if n < g[L.G_MAX_NODES] and (n == 0 or (d2[near] > g[L.G_ADD_DIST] ** 2
                                              and abs(s) > g[L.G_ADD_SURFACE])):
        centres.append(z.copy())
        weights.append(dt * g[L.G_GAMMA] * s)
        near = n
    centres[near] = centres[near] + g[L.G_CENTRE_RATE] * (z - centres[near])
    close = [j for j in range(len(centres))
             if j != near and np.sum((centres[near] - centres[j]) ** 2) < g[L.G_MERGE_DIST] ** 2]
    return f_hat, len(centres), close


def test_rbf_network_matches_the_plain_algorithm_through_growth_and_merges():
    """On a random walk of inputs that makes the network grow, drift and merge, every update
    gives the plain algorithm's output and node count, and merges exactly when the plain
    merge check finds a node closer than merge_dist (the skipped checks skip nothing)."""
    g = _rbf_gains(G_MAX_NODES=12, G_ADD_DIST=0.3, G_MERGE_DIST=0.28, G_CENTRE_RATE=0.2,
                   G_ADD_SURFACE=0.0)
    rng = np.random.default_rng(7)
    st_ = np.zeros(N_STATE)
    z = np.zeros(3)
    merges = 0
    for _ in range(5000):
        z = np.clip(z + rng.normal(0.0, 0.08, 3), -1.0, 1.0)
        s = float(rng.normal(0.0, 1e-3))
        f_plain, n_plain, close = _reference_network_step(st_, g, z, s, TS)
        f_hat = rbf_step(st_, g, z[0], z[1], z[2], s, TS, True, 0.0)
        assert f_hat == pytest.approx(f_plain, rel=1e-12, abs=1e-300)
        if close:
            merges += 1
            assert st_[S_NODES] < n_plain
        else:
            assert st_[S_NODES] == n_plain
    assert merges > 20


def test_asmc_network_grows_and_stays_capped_in_a_run():
    from dtaas import load_scenario, simulate
    gains = gains_with("asmc", max_nodes=6)
    r = simulate(load_scenario("target"), "asmc", gains=gains)
    assert r.nodes[0].max() == 1                  # seeded with one node
    assert r.nodes[-1].min() >= 3                 # grew while running
    assert r.nodes.max() == 6                     # and stopped at the cap


@settings(max_examples=300, deadline=None)
@given(st.floats(-1.0, 1.0), st.one_of(st.just(0.0), st.floats(1e-3, 1.0)))
def test_dead_zone_inverse_is_monotone_and_in_range(xv, width):
    u = dead_zone_inverse(xv, -1.5, 1.2, KVR, KVS, width)
    assert -10.0 - 1e-9 <= u <= 10.0 + 1e-9
    u2 = dead_zone_inverse(min(xv + 1e-3, 1.0), -1.5, 1.2, KVR, KVS, width)
    assert u2 >= u - 1e-12


values = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-1.0, 1.0), st.floats(0.0, 3e7))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(["pid", "smc", "asmc"]),
       st.lists(st.tuples(values, values, values, values, values), min_size=1, max_size=30))
def test_no_nan_or_inf_reaches_the_valve(kind, samples):
    c = Controller(kind)
    for x, p1, p2, xr, vr in samples:
        u = c.update(Measurement(x, p1, p2), Reference(xr, vr))
        assert math.isfinite(u) and -10.0 <= u <= 10.0
    assert np.all(np.isfinite(c._state))


def test_bad_measurement_gives_safe_state_and_fault_flag_then_resumes():
    c = Controller("asmc")
    good = Measurement(0.3, 8e6, 8e6)
    c.update(good, Reference(0.31))
    assert c.update(Measurement(math.nan, 8e6, 8e6), Reference(0.31)) == 0.0
    assert c.diagnostics.fault and c.diagnostics.fault_reason == "non-finite measurement"
    assert c.update(Measurement(0.95, 8e6, 8e6), Reference(0.31)) == 0.0
    assert c.diagnostics.fault_reason == "measurement out of range"
    u = c.update(Measurement(0.3001, 8e6, 8e6), Reference(0.31))
    assert u != 0.0 and not c.diagnostics.fault


def test_pack_design_uses_nominal_geometry():
    d = pack_design(P)
    from dtaas.control.layout import DM_A1, DM_N
    assert d[DM_A1] == pytest.approx(math.pi / 4 * 0.08 ** 2)
    assert d[DM_N] == pytest.approx(1 - (45 / 80) ** 2)
