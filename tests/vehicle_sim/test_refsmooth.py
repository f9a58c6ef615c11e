"""The compiled reference smoother (vehicle_sim.refsmooth): limits hold and targets are reached without overshoot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_sim.refsmooth import smooth_translation

NAN3 = np.full(3, math.nan)
ZERO3 = np.zeros(3)
H_MAX, UP, DOWN, ACC_XY, ACC_Z, GAIN, LEASH, DT = 5.0, 3.0, 1.0, 3.0, 2.0, 1.5, 2.0, 0.01


def run(cmd_pos, cmd_vel=NAN3, cmd_acc=NAN3, steps=3000, actual=None, hold_xy=False):
    pos, vel = np.zeros(3), np.zeros(3)
    history = []
    for _ in range(steps):
        out_p, out_v, out_a = np.empty(3), np.empty(3), np.empty(3)
        act = pos.copy() if actual is None else actual
        smooth_translation(pos, vel, np.asarray(cmd_pos, float), np.asarray(cmd_vel, float), np.asarray(cmd_acc, float),
                           act, vel.copy(), hold_xy, H_MAX, UP, DOWN, ACC_XY, ACC_Z, GAIN, LEASH, DT, out_p, out_v, out_a)
        history.append((out_p.copy(), out_v.copy(), out_a.copy(), vel.copy()))
        pos, vel = out_p, out_v
    return pos, vel, history


def test_position_step_is_reached_without_overshoot_within_the_speed_and_acceleration_limits():
    target = np.array([20.0, -10.0, -5.0])  # NED: 5 m up
    pos, vel, hist = run(target)
    assert np.allclose(pos, target, atol=1e-9) and np.allclose(vel, 0.0, atol=1e-9)
    for p, v, a, v_before in hist:
        assert math.hypot(v[0], v[1]) <= H_MAX + 1e-9
        assert -UP - 1e-9 <= v[2] <= DOWN + 1e-9
        dv = v - v_before
        assert math.hypot(dv[0], dv[1]) <= ACC_XY * DT + 1e-9 or np.allclose(v, 0.0)
        assert p[0] <= target[0] + 1e-12 and p[1] >= target[1] - 1e-12 and p[2] >= target[2] - 1e-12


def test_velocity_command_is_followed_and_the_reference_stays_on_a_leash_around_the_true_position():
    pos, vel, _ = run(NAN3, cmd_vel=[1.0, 0.0, 0.0], steps=500, actual=np.zeros(3))
    assert vel[0] == pytest.approx(1.0) and pos[0] == pytest.approx(LEASH)  # true vehicle stayed at 0


def test_acceleration_only_follows_the_true_state_and_passes_the_command_through():
    actual = np.array([1.0, 2.0, -3.0])
    out_p, out_v, out_a = np.empty(3), np.empty(3), np.empty(3)
    smooth_translation(np.zeros(3), np.zeros(3), NAN3, NAN3, np.array([0.5, -0.5, 0.1]), actual,
                       np.array([0.1, 0.2, 0.3]), False, H_MAX, UP, DOWN, ACC_XY, ACC_Z, GAIN, LEASH, DT,
                       out_p, out_v, out_a)
    assert np.allclose(out_p, actual) and np.allclose(out_v, [0.1, 0.2, 0.3]) and np.allclose(out_a, [0.5, -0.5, 0.1])


def test_on_the_ground_the_horizontal_reference_stays_at_the_true_position():
    actual = np.array([3.0, 4.0, 0.0])
    ref_pos, ref_vel = np.array([9.0, 9.0, 0.0]), np.array([1.0, 1.0, 0.0])
    out_p, out_v, out_a = np.empty(3), np.empty(3), np.empty(3)
    smooth_translation(ref_pos, ref_vel, np.array([50.0, 50.0, -5.0]), NAN3, NAN3, actual, ZERO3, True,
                       H_MAX, UP, DOWN, ACC_XY, ACC_Z, GAIN, LEASH, DT, out_p, out_v, out_a)
    assert np.allclose(out_p[:2], actual[:2]) and np.allclose(out_v[:2], 0.0)
    assert out_v[2] < 0.0  # lifting off vertically first
