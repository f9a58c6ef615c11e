"""The compiled reference generators (vehicle_sim.refsmooth): the smoother's limits hold and its targets are
reached without overshoot; the jerk-limited shaping (SPEC §7.2) passes targets within its limits through and
holds its limits on those beyond."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_sim.refsmooth import propagate_target, shape_translation, smooth_translation, sqrt_controller

NAN3 = np.full(3, math.nan)
ZERO3 = np.zeros(3)
H_MAX, UP, DOWN, ACC_XY, ACC_Z, GAIN, LEASH, DT = 5.0, 3.0, 1.0, 3.0, 2.0, 1.5, 2.0, 0.01


def run(cmd_pos, cmd_vel=NAN3, cmd_acc=NAN3, steps=3000, actual=None, hold_xy=False):
    pos, vel = np.zeros(3), np.zeros(3)
    history = []
    for _ in range(steps):
        out_p, out_v, out_a = np.empty(3), np.empty(3), np.empty(3)
        act = pos.copy() if actual is None else actual
        smooth_translation(
            pos,
            vel,
            np.asarray(cmd_pos, float),
            np.asarray(cmd_vel, float),
            np.asarray(cmd_acc, float),
            act,
            vel.copy(),
            hold_xy,
            H_MAX,
            UP,
            DOWN,
            ACC_XY,
            ACC_Z,
            GAIN,
            LEASH,
            DT,
            out_p,
            out_v,
            out_a,
        )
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
    smooth_translation(
        np.zeros(3),
        np.zeros(3),
        NAN3,
        NAN3,
        np.array([0.5, -0.5, 0.1]),
        actual,
        np.array([0.1, 0.2, 0.3]),
        False,
        H_MAX,
        UP,
        DOWN,
        ACC_XY,
        ACC_Z,
        GAIN,
        LEASH,
        DT,
        out_p,
        out_v,
        out_a,
    )
    assert np.allclose(out_p, actual) and np.allclose(out_v, [0.1, 0.2, 0.3]) and np.allclose(out_a, [0.5, -0.5, 0.1])


def test_on_the_ground_the_horizontal_reference_stays_at_the_true_position():
    actual = np.array([3.0, 4.0, 0.0])
    ref_pos, ref_vel = np.array([9.0, 9.0, 0.0]), np.array([1.0, 1.0, 0.0])
    out_p, out_v, out_a = np.empty(3), np.empty(3), np.empty(3)
    smooth_translation(
        ref_pos,
        ref_vel,
        np.array([50.0, 50.0, -5.0]),
        NAN3,
        NAN3,
        actual,
        ZERO3,
        True,
        H_MAX,
        UP,
        DOWN,
        ACC_XY,
        ACC_Z,
        GAIN,
        LEASH,
        DT,
        out_p,
        out_v,
        out_a,
    )
    assert np.allclose(out_p[:2], actual[:2]) and np.allclose(out_v[:2], 0.0)
    assert out_v[2] < 0.0  # lifting off vertically first


# ---------------------------------------------------------------- jerk-limited shaping (SPEC §7.2)

# ArduCopter's defaults: WPNAV_SPEED 10 m/s, WPNAV_SPEED_UP 2.5, WPNAV_SPEED_DN 1.5, WPNAV_ACCEL 2.5 m/s^2,
# WPNAV_ACCEL_Z 1, PSC_JERK_XY 5 m/s^3, PSC_JERK_Z 5; GUID_TIMEOUT 3 s.
SHAPING = dict(speed_xy=10.0, up=2.5, down=1.5, acc_xy=2.5, acc_z=1.0, jerk_xy=5.0, jerk_z=5.0)
TIMEOUT_S = 3.0
SETPOINT_EVERY = 2  # 50 Hz targets, 100 Hz position steps


def quintic_move(distance_m: float, accel_peak_mps2: float):
    """A rest-to-rest quintic along north of ``distance_m`` whose peak acceleration is ``accel_peak_mps2``:
    ``(duration_s, peak jerk m/s^3, f(t) -> (pos, vel, acc) (3,) NED at 5 m height)``."""
    duration_s = math.sqrt(5.7735 * distance_m / accel_peak_mps2)  # quintic: a_peak = 5.7735 d / T^2

    def at(t_s):
        tau = min(max(t_s / duration_s, 0.0), 1.0)
        inside = 0.0 < t_s < duration_s
        x = distance_m * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
        v = distance_m * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration_s if inside else 0.0
        a = distance_m * (60 * tau - 180 * tau**2 + 120 * tau**3) / duration_s**2 if inside else 0.0
        return np.array([x, 0.0, -5.0]), np.array([v, 0.0, 0.0]), np.array([a, 0.0, 0.0])

    return duration_s, 60.0 * distance_m / duration_s**3, at


def shape(target_at, seconds, limits=SHAPING, start=None, dt=DT):
    """Shape ``target_at(t) -> (pos, vel, acc)`` (sampled every SETPOINT_EVERY steps, as received) for
    ``seconds``; the state starts at rest at ``start`` (default: the target's position at 0).
    Returns (t of the step's output, pos, vel, acc) per step."""
    pos = np.array(target_at(0.0)[0] if start is None else start, dtype=float)
    vel, acc = np.zeros(3), np.zeros(3)
    out = []
    for k in range(int(round(seconds / dt))):
        t = k * dt
        if k % SETPOINT_EVERY == 0:
            tgt = tuple(np.asarray(x, dtype=float) for x in target_at(t))
            t_rx = t
        p, v, a = np.empty(3), np.empty(3), np.empty(3)
        shape_translation(
            pos,
            vel,
            acc,
            *tgt,
            t - t_rx,
            TIMEOUT_S,
            pos,
            vel,
            False,
            limits["speed_xy"],
            limits["up"],
            limits["down"],
            limits["acc_xy"],
            limits["acc_z"],
            limits["jerk_xy"],
            limits["jerk_z"],
            LEASH,
            dt,
            p,
            v,
            a,
        )
        out.append((t, p, v, a))
        pos, vel, acc = p, v, a
    return out


def test_sqrt_controller_is_linear_near_zero_square_root_beyond_and_never_overshoots_in_one_step():
    """The sqrt controller's two branches and its one-step cap (SPEC §7.2, eq. S1)."""
    gain, limit = 2.0, 4.0  # linear within limit / gain^2 = 1
    assert sqrt_controller(0.5, gain, limit, DT) == pytest.approx(1.0)
    assert sqrt_controller(-0.5, gain, limit, DT) == pytest.approx(-1.0)
    assert sqrt_controller(3.0, gain, limit, DT) == pytest.approx(math.sqrt(2 * limit * (3.0 - 0.5)))
    assert sqrt_controller(1.0 + 1e-9, gain, limit, DT) == pytest.approx(2.0, rel=1e-6)  # branches meet
    assert sqrt_controller(1e-3, 500.0, 1e6, DT) == pytest.approx(1e-3 / DT)  # capped at |e| / dt


def test_propagated_target_moves_on_with_its_own_velocity_and_acceleration_until_the_timeout():
    """A held target moves on by its velocity and acceleration, and stops moving at GUID_TIMEOUT."""
    p, v, a = np.empty(3), np.empty(3), np.empty(3)
    tgt = (np.array([1.0, 2.0, math.nan]), np.array([1.0, 0.0, -0.5]), np.array([0.2, 0.0, math.nan]))
    propagate_target(*tgt, 1.0, TIMEOUT_S, p, v, a)
    np.testing.assert_allclose(p[:2], [2.1, 2.0])
    assert math.isnan(p[2])
    np.testing.assert_allclose(v, [1.2, 0.0, -0.5])
    assert a[0] == pytest.approx(0.2) and math.isnan(a[2])
    propagate_target(*tgt, 10.0, TIMEOUT_S, p, v, a)  # expired: stays where 3 s carried it, at rest
    np.testing.assert_allclose(p[:2], [1.0 + 3.0 + 0.1 * 9.0, 2.0])
    np.testing.assert_allclose(v, 0.0)
    assert a[0] == 0.0


@pytest.mark.parametrize("accel_peak_mps2", [1.0, 1.5])
def test_a_trajectory_within_the_limits_is_followed_without_lag(accel_peak_mps2):
    """A rest-to-rest move within the acceleration and jerk limits comes out as it went in."""
    duration_s, jerk_peak, move = quintic_move(3.0, accel_peak_mps2)
    assert accel_peak_mps2 <= SHAPING["acc_xy"] and jerk_peak <= SHAPING["jerk_xy"]
    hist = shape(move, duration_s + 5.0)
    lag_m = [np.linalg.norm(p - move(t)[0]) for t, p, _, _ in hist]
    assert max(lag_m) < 0.01  # the 50 Hz target's acceleration is up to one sample old
    assert lag_m[-1] < 1e-3


def test_a_circle_within_the_limits_has_no_steady_lag():
    """A circle within the limits, joined on it, is followed to a few millimetres throughout."""
    radius_m, rate_radps = 2.0, 0.8  # 1.28 m/s^2, 1.0 m/s^3

    def circle(t):
        c, s = math.cos(rate_radps * t), math.sin(rate_radps * t)
        w = rate_radps
        return (
            np.array([radius_m * c, radius_m * s, -5.0]),
            np.array([-radius_m * w * s, radius_m * w * c, 0.0]),
            np.array([-radius_m * w * w * c, -radius_m * w * w * s, 0.0]),
        )

    p, v, a = circle(-DT)  # on the circle one step before the first target
    worst_m = 0.0
    for k in range(2000):
        t = k * DT
        received = k - k % SETPOINT_EVERY
        out_p, out_v, out_a = np.empty(3), np.empty(3), np.empty(3)
        shape_translation(
            p,
            v,
            a,
            *circle(received * DT),
            (k - received) * DT,
            TIMEOUT_S,
            p,
            v,
            False,
            *SHAPING.values(),
            LEASH,
            DT,
            out_p,
            out_v,
            out_a,
        )
        p, v, a = out_p, out_v, out_a
        worst_m = max(worst_m, float(np.linalg.norm(p - circle(t)[0])))
    assert worst_m < 0.003


def test_a_step_is_shaped_within_the_acceleration_jerk_and_speed_limits_and_reached():
    """A position step never exceeds the acceleration, jerk and speed limits, and is reached at rest."""
    limits = dict(SHAPING, speed_xy=2.0)
    target = (np.array([10.0, -4.0, -8.0]), np.zeros(3), np.zeros(3))  # 10.8 m away, 3 m up
    hist = shape(lambda t: target, 25.0, limits, start=[0.0, 0.0, -5.0])
    acc = np.array([a for _, _, _, a in hist])
    vel = np.array([v for _, _, v, _ in hist])
    jerk = np.diff(np.vstack([np.zeros(3), acc]), axis=0) / DT
    assert np.hypot(acc[:, 0], acc[:, 1]).max() <= limits["acc_xy"] + 1e-9
    assert np.abs(acc[:, 2]).max() <= limits["acc_z"] + 1e-9
    assert np.hypot(jerk[:, 0], jerk[:, 1]).max() <= limits["jerk_xy"] + 1e-6
    assert np.abs(jerk[:, 2]).max() <= limits["jerk_z"] + 1e-6
    assert np.hypot(vel[:, 0], vel[:, 1]).max() <= limits["speed_xy"] + 0.05
    assert -limits["up"] - 0.05 <= vel[:, 2].min()
    _, p, v, a = hist[-1]
    np.testing.assert_allclose(p, target[0], atol=1e-4)
    np.testing.assert_allclose(v, 0.0, atol=1e-4)


def test_a_trajectory_beyond_the_jerk_limit_lags_within_the_jerk_limit_and_converges_once_it_stops():
    """A move asking more jerk than allowed trails (as ArduCopter's does), keeps the jerk limit, and catches up."""
    duration_s, jerk_peak, move = quintic_move(3.0, 3.0)  # 3 m/s^2 and 13 m/s^3 asked, 5 m/s^3 allowed
    hist = shape(move, duration_s + 12.0)
    acc = np.array([a for _, _, _, a in hist])
    jerk = np.diff(np.vstack([np.zeros(3), acc]), axis=0) / DT
    assert np.hypot(jerk[:, 0], jerk[:, 1]).max() <= SHAPING["jerk_xy"] + 1e-6
    lag_m = [np.linalg.norm(p - move(t)[0]) for t, p, _, _ in hist]
    assert max(lag_m) > 0.3  # it cannot follow
    assert lag_m[-1] < 1e-3  # and catches up once the target is reachable
    # The same trajectory with the limits raised to what it asks is followed.
    raised = dict(SHAPING, acc_xy=3.0, jerk_xy=1.2 * jerk_peak)
    lag_raised_m = [np.linalg.norm(p - move(t)[0]) for t, p, _, _ in shape(move, duration_s + 2.0, raised)]
    assert max(lag_raised_m) < 0.05


def test_shaping_velocity_targets_keeps_the_reference_on_a_leash_and_stops_them_after_the_timeout():
    """A velocity target: the integrated reference stays near the true position; it stops after GUID_TIMEOUT."""
    actual = np.zeros(3)
    pos, vel, acc = np.zeros(3), np.zeros(3), np.zeros(3)
    tgt = (NAN3, np.array([2.0, 0.0, 0.0]), NAN3)
    for k in range(1000):  # received once, at 0
        p, v, a = np.empty(3), np.empty(3), np.empty(3)
        shape_translation(
            pos, vel, acc, *tgt, k * DT, TIMEOUT_S, actual, ZERO3, False, *SHAPING.values(), LEASH, DT, p, v, a
        )
        if k == 250:
            assert v[0] == pytest.approx(2.0, abs=0.05) and p[0] == pytest.approx(LEASH)  # the true vehicle stayed at 0
        pos, vel, acc = p, v, a
    np.testing.assert_allclose(vel, 0.0, atol=1e-3)  # stopped after GUID_TIMEOUT


def test_shaping_on_the_ground_keeps_the_horizontal_reference_at_the_true_position():
    """On the ground the shaped reference stays over the vehicle horizontally and climbs first."""
    actual = np.array([3.0, 4.0, 0.0])
    p, v, a = np.empty(3), np.empty(3), np.empty(3)
    shape_translation(
        np.array([9.0, 9.0, 0.0]),
        np.array([1.0, 1.0, 0.0]),
        np.array([1.0, 1.0, 0.0]),
        np.array([50.0, 50.0, -5.0]),
        ZERO3,
        ZERO3,
        0.0,
        TIMEOUT_S,
        actual,
        ZERO3,
        True,
        *SHAPING.values(),
        LEASH,
        DT,
        p,
        v,
        a,
    )
    np.testing.assert_allclose(p[:2], actual[:2])
    np.testing.assert_allclose(v[:2], 0.0)
    assert a[2] < 0.0  # lifting off vertically first
