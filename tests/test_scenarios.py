"""Scenario references: platform lift and pitch through the inverse kinematics; moves."""

import dataclasses
import math

import numpy as np
import pytest

from dtaas import Params, load_scenario, simulate
from dtaas.kinematics import lift, pitch_angle
from dtaas.scenario import _parse, move_duration

P = Params()


def test_platform_frame_references_follow_the_inverse_kinematics():
    data = {"name": "tilt", "duration": 6.0,
            "reference": {"frame": "platform",
                          "lift": {"kind": "constant", "value": 0.4},
                          "pitch": {"kind": "sine", "offset": 0.0, "amplitude": 0.05,
                                    "frequency": 0.2}},
            "window": [{"name": "all", "start": 0.0, "band": 0.002}]}
    sc = _parse(data, "test", P)
    t = sc.sample_times(P.simulation.sample_time)
    pos, vel = sc.references(t, P.platform.spacing)
    theta = 0.05 * np.sin(2 * math.pi * 0.2 * t)
    assert np.allclose(pitch_angle(pos[:, 0], pos[:, 1], P.platform.spacing), theta, atol=1e-12)
    assert np.allclose(lift(pos[:, 0], pos[:, 1]), 0.4, atol=1e-12)
    assert np.allclose(vel[1:-1, 0], np.gradient(pos[:, 0], t)[1:-1], atol=1e-6)
    r = simulate(sc, "asmc", params=P)
    achieved = pitch_angle(r.x[:, 0], r.x[:, 1], P.platform.spacing)
    assert np.max(np.abs(achieved - theta)[t > 1.0]) < math.radians(0.2)


@pytest.mark.parametrize("distance", [0.02, 0.05, 0.35])
def test_moves_are_rest_to_rest_within_the_limits(distance):
    data = {"name": "m", "duration": 8.0,
            "reference": {c: {"kind": "moves", "initial": 0.2, "max_velocity": 0.1,
                              "max_acceleration": 0.2,
                              "moves": [{"time": 1.0, "position": 0.2 + distance}]}
                          for c in ("front", "rear")},
            "window": [{"name": "all", "start": 0.0, "band": 0.002}]}
    sc = _parse(data, "test", P)
    t = sc.sample_times(P.simulation.sample_time)
    pos, vel = sc.references(t, P.platform.spacing)
    end = 1.0 + move_duration(distance, 0.1, 0.2)
    assert pos[t >= end, 0] == pytest.approx(0.2 + distance, abs=1e-12)
    assert np.all(vel[(t < 1.0) | (t > end + 1e-3), 0] == 0.0)
    assert vel[:, 0].max() <= 0.1 + 1e-12
    assert np.abs(np.diff(vel[:, 0])).max() / 1e-3 <= 0.2 + 1e-9
    assert np.allclose(np.cumsum(vel[:, 0]) * 1e-3 + 0.2, pos[:, 0], atol=2e-4)


def test_builtin_move_windows_start_where_the_moves_end():
    sc = load_scenario("target", P)
    for w, index in zip(sc.windows[1:], range(3)):
        for i, cyl in enumerate(("front", "rear")):
            prof = sc.profiles[cyl]
            moves = prof["moves"]
            start = prof["initial"] if index == 0 else moves[index - 1]["position"]
            end = moves[index]["time"] + move_duration(moves[index]["position"] - start, 0.1, 0.2)
            assert w.start[i] == pytest.approx(end)


def test_table_reference_velocity_is_the_slope_of_each_segment():
    data = {"name": "tab", "duration": 4.0,
            "reference": {c: {"kind": "table", "times": [1.0, 2.0, 3.0],
                              "values": [0.1, 0.2, 0.15]} for c in ("front", "rear")},
            "window": [{"name": "all", "start": 0.0, "band": 0.002}]}
    sc = _parse(data, "test", P)
    t = np.array([0.5, 1.0, 1.5, 1.999, 2.0, 2.5, 3.0, 3.5])
    pos, vel = sc.references(t, P.platform.spacing)
    assert list(vel[:, 0]) == pytest.approx([0.0, 0.1, 0.1, 0.1, -0.05, -0.05, 0.0, 0.0])
    assert pos[0, 0] == 0.1 and pos[-1, 0] == 0.15


def test_sampled_references_are_remembered_by_content_and_returned_as_new_arrays():
    """The remembered references equal a fresh sampling, a caller changing its arrays does
    not change the next call's, and a scenario with other moves gets its own."""
    sc = load_scenario("target", P)
    ts, spacing = P.simulation.sample_time, P.platform.spacing
    t, pos, vel = sc.sampled_references(ts, spacing)
    fresh_t = sc.sample_times(ts)
    fresh_pos, fresh_vel = sc.references(fresh_t, spacing)
    assert np.array_equal(t, fresh_t) and np.array_equal(pos, fresh_pos)
    assert np.array_equal(vel, fresh_vel)
    pos[:] = -1.0
    assert np.array_equal(sc.sampled_references(ts, spacing)[1], fresh_pos)
    profiles = {cyl: dict(p, initial=p["initial"] + 0.01) for cyl, p in sc.profiles.items()}
    other = dataclasses.replace(sc, profiles=profiles)
    assert np.allclose(other.sampled_references(ts, spacing)[1][0], fresh_pos[0] + 0.01)
    assert sc.sampled_references(2 * ts, spacing)[0][1] == 2 * ts


def test_references_of_very_long_runs_are_sampled_afresh_and_equal():
    """Runs beyond CACHED_SAMPLES are not remembered (memory), and give the same arrays."""
    from dtaas import scenario as scenario_module
    sc = load_scenario("step", P)
    ts, spacing = P.simulation.sample_time, P.platform.spacing
    remembered = sc.sampled_references(ts, spacing)
    before = scenario_module._cached_sampled_references.cache_info().currsize
    long_run = dataclasses.replace(sc, duration=(scenario_module.CACHED_SAMPLES + 10) * ts)
    t, pos, _ = long_run.sampled_references(ts, spacing)
    assert scenario_module._cached_sampled_references.cache_info().currsize == before
    assert len(t) == scenario_module.CACHED_SAMPLES + 10
    assert np.array_equal(pos[:len(remembered[1])], remembered[1])
