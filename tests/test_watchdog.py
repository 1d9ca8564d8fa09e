"""The stale-sensor watchdog, sample by sample: readings frozen while the valve is commanded
open trip it; a still rod with the valve closed never does."""

import pytest

from dtaas import Params, load_gains
from dtaas.control.controller import Controller, Measurement, Reference
from dtaas.control.gains import GainSet
from dtaas.control.kernel import STALE_OPEN_MARGIN

P = Params()
TS = P.simulation.sample_time                                          # s
WATCHDOG = round(load_gains("paper").values["safety"]["watchdog_time"] / TS)   # samples
UVR, UVS = P.valve.deadzone_lower, P.valve.deadzone_upper              # V
HELD = Measurement(0.300, 8.1e6, 8.2e6)                                # m, Pa, Pa: frozen


def proportional_only(kp_v_per_mm: float = 1.0) -> GainSet:
    """Paper gains with the PID reduced to u = kp e, so a fixed error gives a fixed command."""
    values = {k: dict(v) for k, v in load_gains("paper").values.items()}
    values["pid"].update(kp=kp_v_per_mm, ki=0.0, kd=0.0)
    return GainSet("proportional", values)


def run_frozen(c: Controller, reference: Reference, n: int) -> tuple[list[float], list[bool]]:
    """Feed the frozen reading ``n`` times; commands [V] and fault flags."""
    u, fault = [], []
    for _ in range(n):
        u.append(c.update(HELD, reference))
        fault.append(c.diagnostics.fault)
    return u, fault


@pytest.mark.parametrize("command", [UVS + STALE_OPEN_MARGIN - 0.01, 0.0,
                                     UVR - STALE_OPEN_MARGIN + 0.01])
def test_frozen_reading_with_the_command_inside_the_band_never_trips(command):
    """1 V = 1 mm of error: a command within the dead zone plus the margin [V] is a closed
    valve, so 2 s of bit-identical readings (8 watchdog times) are a still rod, not a fault."""
    c = Controller("pid", proportional_only())
    u, fault = run_frozen(c, Reference(HELD.position + command * 1e-3), 8 * WATCHDOG)
    assert u[-1] == pytest.approx(command, abs=1e-9)
    assert not any(fault)


@pytest.mark.parametrize("command", [UVS + STALE_OPEN_MARGIN + 0.01,
                                     UVR - STALE_OPEN_MARGIN - 0.01])
def test_frozen_reading_with_the_valve_open_trips_after_the_watchdog_time(command):
    """Beyond the band the valve is open: the first sample repeats the reading the sample
    before saw, the watchdog-th repeat under an open command is the fault (0 V)."""
    c = Controller("pid", proportional_only())
    u, fault = run_frozen(c, Reference(HELD.position + command * 1e-3), WATCHDOG + 1)
    assert not any(fault[:WATCHDOG])
    assert fault[WATCHDOG] and u[WATCHDOG] == 0.0
    assert c.diagnostics.fault_reason == "stale measurement"


@pytest.mark.parametrize("kind", ["pid", "smc", "asmc"])
def test_frozen_sensor_at_a_hold_trips_only_once_a_move_is_commanded(kind):
    """Frozen at the set-point: harmless while the valve stays closed (10 s). Then the
    reference moves at 0.1 m/s: the command leaves the band and the watchdog trips exactly
    one watchdog time of open valve later, holds 0 V while the reading stays frozen (its own
    closed valve does not clear it), and clears on the first fresh reading."""
    c = Controller(kind)
    _, fault = run_frozen(c, Reference(HELD.position), 10_000)
    assert not any(fault)
    opened, k = None, 0
    while not c.diagnostics.fault:
        assert k < 2_000, "no trip within 2 s of the move"
        u = c.update(HELD, Reference(HELD.position + 1e-4 * k, 0.1))
        if opened is None and (u > UVS + STALE_OPEN_MARGIN or u < UVR - STALE_OPEN_MARGIN):
            opened = k
        k += 1
    assert opened is not None and k - 1 == opened + WATCHDOG
    assert c.diagnostics.fault_reason == "stale measurement"
    for j in range(1_000):
        assert c.update(HELD, Reference(HELD.position + 1e-4 * (k + j), 0.1)) == 0.0
        assert c.diagnostics.fault
    fresh = Measurement(HELD.position + 5e-6, HELD.pressure_cap, HELD.pressure_rod)
    c.update(fresh, Reference(HELD.position + 1e-4 * (k + 1_000), 0.1))
    assert not c.diagnostics.fault


def test_watchdog_time_zero_turns_it_off():
    values = {k: dict(v) for k, v in proportional_only().values.items()}
    values["safety"]["watchdog_time"] = 0.0
    c = Controller("pid", GainSet("off", values))
    _, fault = run_frozen(c, Reference(HELD.position + 5e-3), 4 * WATCHDOG)
    assert not any(fault)
