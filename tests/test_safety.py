"""Controllers on bad measurements: safe state, fault flag, finite state, bumpless resume."""

import math

import numpy as np
import pytest
from numba import njit

from dtaas import Params, load_gains
from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.control.design import pack_design
from dtaas.control.kernel import controller_step
from dtaas.control.layout import KINDS, N_STATE, S_FAULT

P = Params()
LIMIT = P.valve.command_limit
N_SEQUENCES = 100_000
SEQ_LEN = 40


@njit(cache=True)
def _run_sequences(kind, g, d, meas, refs, out_u, out_fault, out_state_ok):
    """Each sequence starts from a fresh controller; returns commands and fault flags."""
    n_seq, n_len = meas.shape[0], meas.shape[1]
    st = np.zeros(N_STATE)
    for q in range(n_seq):
        st[:] = 0.0
        for k in range(n_len):
            out_u[q, k] = controller_step(kind, st, g, d, meas[q, k, 0], meas[q, k, 1],
                                          meas[q, k, 2], refs[q, k, 0], refs[q, k, 1], 1e-3)
            out_fault[q, k] = st[S_FAULT]
        ok = True
        for j in range(N_STATE):
            if not math.isfinite(st[j]):
                ok = False
        out_state_ok[q] = ok


def _faulty_sequences(rng, n_seq):
    """Random walks of plausible measurements with faults injected at random samples."""
    x = 0.4 + np.cumsum(rng.normal(0, 2e-4, (n_seq, SEQ_LEN)), axis=1)
    p1 = rng.uniform(1e6, 15e6, (n_seq, 1)) + rng.normal(0, 5e4, (n_seq, SEQ_LEN))
    p2 = rng.uniform(1e6, 15e6, (n_seq, 1)) + rng.normal(0, 5e4, (n_seq, SEQ_LEN))
    meas = np.stack([x, p1, p2], axis=2)
    bad_position = [np.nan, np.inf, -np.inf, 1e300, -1e300, -5.0, 2.0]        # m
    bad_pressure = [np.nan, np.inf, -np.inf, 1e300, -1e300, -1e6, 30e6]       # Pa
    stuck = rng.random(n_seq) < 0.1                      # some sequences freeze (stale)
    meas[stuck, SEQ_LEN // 2:] = meas[stuck, SEQ_LEN // 2:SEQ_LEN // 2 + 1]
    fault = rng.random((n_seq, SEQ_LEN, 3)) < 0.08
    for j, bad in enumerate((bad_position, bad_pressure, bad_pressure)):
        meas[fault[:, :, j], j] = rng.choice(bad, size=fault[:, :, j].sum())
    refs = np.stack([np.clip(x + rng.normal(0, 5e-3, x.shape), 0, 0.8),
                     rng.normal(0, 0.05, x.shape)], axis=2)
    rfault = rng.random((n_seq, SEQ_LEN, 2)) < 0.02
    for j, bad in enumerate(([np.nan, np.inf, -5.0, 2.0], [np.nan, -np.inf, 1e300, -50.0])):
        refs[rfault[:, :, j], j] = rng.choice(bad, size=rfault[:, :, j].sum())
    return meas, refs, fault.any(axis=2) | rfault.any(axis=2)


@pytest.mark.parametrize("kind", ["pid", "smc", "asmc"])
def test_random_faulty_sequences_never_give_a_bad_command(kind):
    rng = np.random.default_rng(20261213 + KINDS[kind])
    meas, refs, injected = _faulty_sequences(rng, N_SEQUENCES)
    g = load_gains("paper").vector(kind, P)
    g[0] = 5.0                                           # watchdog: 5 samples, to exercise it
    out_u = np.empty(meas.shape[:2])
    out_fault = np.empty(meas.shape[:2])
    state_ok = np.empty(N_SEQUENCES, dtype=np.bool_)
    _run_sequences(KINDS[kind], g, pack_design(P), meas, refs, out_u, out_fault, state_ok)
    assert np.all(np.isfinite(out_u))
    assert np.all(np.abs(out_u) <= LIMIT)
    assert state_ok.all()
    # every sample with an injected non-finite or out-of-range value is a fault at 0 V
    assert np.all(out_fault[injected] == 1.0)
    assert np.all(out_u[injected] == 0.0)
    # and the clean samples of non-stuck sequences mostly are not
    assert np.mean(out_fault[~injected]) < 0.2


def test_stale_measurement_trips_the_watchdog_and_clears_on_fresh_data():
    c = Controller("smc")
    m = Measurement(0.3, 8e6, 8e6)
    watchdog = round(load_gains("paper").values["safety"]["watchdog_time"] / 1e-3)
    for k in range(watchdog):
        c.update(m, Reference(0.31))
        assert not c.diagnostics.fault
    assert c.update(m, Reference(0.31)) == 0.0
    assert c.diagnostics.fault_reason == "stale measurement"
    assert c.update(Measurement(0.30001, 8e6, 8e6), Reference(0.31)) != 0.0
    assert not c.diagnostics.fault


@pytest.mark.parametrize("kind", ["pid", "smc", "asmc"])
def test_resume_after_a_dropout_is_bumpless(kind):
    """Hold a position, lose the sensor for 50 ms, get it back: the command returns to within
    1 % of full scale (0.1 V) of where it was, and the internal state stayed finite."""
    rng = np.random.default_rng(7)
    c = Controller(kind)
    ref = Reference(0.300)
    u_before = None
    for k in range(3000):                               # settle on a noisy, held position
        m = Measurement(0.3001 + rng.normal(0, 2e-5), 8.05e6 + rng.normal(0, 6e4),
                        8.15e6 + rng.normal(0, 6e4))
        u_before = c.update(m, ref)
    for k in range(50):
        assert c.update(Measurement(math.nan, 8.05e6, 8.15e6), ref) == 0.0
        assert c.diagnostics.fault
    assert np.all(np.isfinite(c._state))
    u_after = c.update(Measurement(0.3001 + rng.normal(0, 2e-5), 8.05e6, 8.15e6), ref)
    assert not c.diagnostics.fault
    assert abs(u_after - u_before) <= 0.01 * LIMIT
