"""Controller unit tests: pole placement, exact inversion, kinematics, mixer, IB error dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geoframes.frames import euler_from_quat_rows as euler_from_quat
from geoframes.frames import euler_from_quat_wxyz, quat_from_euler_wxyz, rotation_matrix_from_quat_wxyz
from vehicle_sim import dynamics
from vehicle_sim.airframe import load_airframe
from vehicle_sim.control import ib
from vehicle_sim.control.common import (
    command_filter_coeffs,
    euler_rates,
    filter_step_one,
    invert_thrust,
    mix_one,
)
from vehicle_sim.control.gains import (
    IB_PARAMS,
    LIMIT_PARAMS,
    PID_PARAMS,
    IBGains,
    PIDGains,
    gains_to_params,
    ib_gains_from_poles,
    set_param,
)
from vehicle_sim.control.kernels import ControllerBank, attitude_kernel

OS4 = load_airframe("os4")
G = dynamics.GRAVITY_MPS2


# ---------------------------------------------------------------- pole placement


@pytest.mark.parametrize(
    "poles",
    [(-12.0, -12.0, -12.0), (-3.0, -3.0, -3.0), (-2.0, -5.0, -9.0), (-4.0, -6.0 + 3.0j, -6.0 - 3.0j)],
)
def test_pole_placement_puts_the_ib_error_dynamics_poles_where_asked(poles):
    gains = ib_gains_from_poles(poles)
    assert gains.c1 > 0 and gains.c2 > 0 and gains.lam > 0
    got = np.sort_complex(gains.poles())
    want = np.sort_complex(np.asarray(poles, dtype=complex))
    np.testing.assert_allclose(got, want, atol=1e-4 * max(abs(p) for p in poles))


def test_pole_placement_rejects_unstable_or_unpaired_poles():
    with pytest.raises(ValueError):
        ib_gains_from_poles((-1.0, -2.0, 0.5))
    with pytest.raises(ValueError):
        ib_gains_from_poles((-1.0, -2.0 + 1.0j, -2.0 + 1.0j))


def test_default_gains_are_the_documented_poles_and_attitude_is_faster_than_position():
    g = IBGains()
    np.testing.assert_allclose(np.sort(g.roll.poles().real), [-12.0] * 3, atol=1e-3)
    np.testing.assert_allclose(np.sort(g.yaw.poles().real), [-6.0] * 3, atol=1e-3)
    np.testing.assert_allclose(np.sort(g.z.poles().real), [-3.0] * 3, atol=1e-3)
    assert min(-g.roll.poles().real) > 3.0 * max(-g.x.poles().real)


# ---------------------------------------------------------------- parameters


def test_parameter_names_fit_mavlink_and_round_trip():
    names = list(IB_PARAMS) + list(PID_PARAMS) + list(LIMIT_PARAMS)
    assert len(names) == len(set(names))
    assert all(len(n) <= 16 and n.upper() == n for n in names)
    ib_g, pid_g = IBGains(), PIDGains()
    params = gains_to_params(ib_g, pid_g)
    assert set(params) == set(names)
    assert params["IB_ROLL_C1"] == ib_g.roll.c1 and params["IB_X_C10"] == ib_g.x.c2
    assert params["IB_Z_LAM6"] == ib_g.z.lam and params["PID_PITCH_D"] == pid_g.pitch.kd
    ib2, pid2 = set_param(ib_g, pid_g, "IB_PITCH_C4", 7.5)
    assert ib2.pitch.c2 == 7.5 and ib2.roll == ib_g.roll and pid2 == pid_g
    ib3, pid3 = set_param(ib_g, pid_g, "CTL_TILT_MAX", 0.3)
    assert ib3.limits.tilt_max_rad == 0.3 and pid3.limits.tilt_max_rad == 0.3


def test_bad_parameter_writes_are_refused():
    ib_g, pid_g = IBGains(), PIDGains()
    with pytest.raises(KeyError):
        set_param(ib_g, pid_g, "IB_ROLL_C9", 1.0)
    for name, value in (
        ("IB_ROLL_C1", -1.0),
        ("IB_ROLL_C1", float("nan")),
        ("PID_X_P", 0.0),
        ("CTL_TILT_MAX", 2.0),
        ("CTL_THR_MIN", 0.0),
    ):
        with pytest.raises(ValueError):
            set_param(ib_g, pid_g, name, value)


# ---------------------------------------------------------------- kinematics and inversion


def test_euler_rates_are_the_time_derivative_of_the_euler_angles():
    rng = np.random.default_rng(3)
    euler = rng.uniform([-0.8, -0.8, -3.0], [0.8, 0.8, 3.0], size=(50, 3))
    omega = rng.uniform(-2.0, 2.0, size=(50, 3))
    q0 = quat_from_euler_wxyz(euler[:, 0], euler[:, 1], euler[:, 2])
    h = 1e-6
    # Exact body-rate rotation over h: q(h) = q0 ⊗ exp(omega h / 2).
    ang = np.linalg.norm(omega, axis=1) * h
    axis = omega / np.linalg.norm(omega, axis=1)[:, None]
    dq = np.column_stack([np.cos(ang / 2), axis * np.sin(ang / 2)[:, None]])
    from geoframes.frames import quat_multiply_wxyz

    q1 = quat_multiply_wxyz(q0, dq)
    e1 = np.column_stack(euler_from_quat_wxyz(q1))
    fd = (e1 - euler) / h
    fd[:, 2] = (np.mod(e1[:, 2] - euler[:, 2] + np.pi, 2 * np.pi) - np.pi) / h
    np.testing.assert_allclose(euler_rates(euler, omega), fd, atol=1e-4)
    np.testing.assert_allclose(euler_from_quat(q0), euler, atol=1e-12)


def test_exact_inversion_reproduces_the_demanded_acceleration():
    rng = np.random.default_rng(7)
    mu = rng.uniform([-4.0, -4.0, -5.0], [4.0, 4.0, 5.0], size=(200, 3))
    yaw = rng.uniform(-np.pi, np.pi, 200)
    m = np.full(200, 0.65)
    inv = invert_thrust(mu, yaw, m, G, np.full(200, 1.4), np.full(200, 0.01), np.full(200, 1e3))
    assert not inv.limited.any()
    rot = rotation_matrix_from_quat_wxyz(quat_from_euler_wxyz(inv.roll_rad, inv.pitch_rad, yaw))
    acc = rot[:, :, 2] * (inv.thrust_n / m)[:, None] - np.array([0.0, 0.0, G])
    np.testing.assert_allclose(acc, mu, atol=1e-9)


def test_inversion_respects_tilt_and_thrust_limits():
    mu = np.array([[30.0, -10.0, 0.0], [0.0, 0.0, -20.0], [0.0, 0.0, 40.0], [1.0, 1.0, 0.0]])
    n = len(mu)
    tilt = math.radians(35.0)
    inv = invert_thrust(mu, np.zeros(n), np.full(n, 0.65), G, np.full(n, tilt), np.full(n, 1.0), np.full(n, 10.0))
    tilt_got = np.arccos(np.cos(inv.roll_rad) * np.cos(inv.pitch_rad))
    assert np.all(tilt_got <= tilt + 1e-12)
    assert tilt_got[0] == pytest.approx(tilt)
    assert inv.thrust_n[1] == pytest.approx(1.0)  # minimum thrust, pointing up
    assert inv.thrust_n[2] == pytest.approx(10.0)  # maximum thrust
    assert inv.limited.tolist() == [True, True, True, False]


def test_mixer_kernel_matches_the_plant_mixer_and_keeps_torque_priority_when_saturated():
    params = dynamics.PlantParams.from_airframes([OS4])
    rng = np.random.default_rng(11)
    hover = OS4.mass_kg * G
    w_min, w_max = OS4.rotor_speed_min_radps, OS4.rotor_speed_max_radps
    kl = OS4.thrust_coeff_n_s2 * OS4.arm_length_m
    n_sat = n_rp_kept = 0
    for _ in range(400):
        u = np.array([rng.uniform(0.0, 2.2 * hover), *rng.uniform(-0.6, 0.6, 2), rng.uniform(-0.06, 0.06)])
        ref = dynamics.mix(u[None], params)
        cmd = np.empty(4)
        sat = mix_one(*u, OS4.thrust_coeff_n_s2, OS4.arm_length_m, OS4.drag_coeff_nm_s2, w_min, w_max, cmd)
        assert np.all(cmd >= w_min - 1e-9) and np.all(cmd <= w_max + 1e-9)
        if not ref.saturated[0]:
            assert not sat
            np.testing.assert_allclose(cmd, ref.rotor_cmd_radps[0], rtol=1e-12)
            continue
        assert sat
        n_sat += 1
        achieved = dynamics.inputs_from_rotor_sq((cmd**2)[None], params)[0]
        # Roll/pitch demand that fits the rotor range is met exactly (thrust is given up instead).
        b, c = u[1] / (2 * kl), u[2] / (2 * kl)
        spread_rp = max(-c, b, c, -b) - min(-c, b, c, -b)
        if spread_rp <= w_max**2 - w_min**2:
            n_rp_kept += 1
            np.testing.assert_allclose(achieved[1:3], u[1:3], rtol=1e-9, atol=1e-12)
    assert n_sat > 50 and n_rp_kept > 20


def test_command_filter_tracks_a_ramp_with_the_designed_lag():
    dt = 0.004
    omega, zeta = 40.0, 1.0
    coeffs = command_filter_coeffs(omega, zeta, dt)
    x1 = x2 = 0.0
    slope = 0.3
    for k in range(1000):
        x1, x2, x2d = filter_step_one(coeffs, x1, x2, slope * k * dt)
    assert x2 == pytest.approx(slope, rel=1e-2)
    # A staircase input leaves a sawtooth of order omega^2 * slope * dt in the second derivative.
    assert abs(x2d) < omega**2 * slope * dt
    # Steady lag of a 2nd-order filter behind a ramp: 2 zeta / omega.
    assert x1 == pytest.approx(slope * 999 * dt - slope * 2.0 * zeta / omega, abs=slope * dt)


def test_yaw_command_crossing_pi_turns_the_short_way():
    # A critically damped filter (not the default 0.7) so the turn is monotone and its peak rate known.
    bank = _bank(1, IBGains(cmd_filter_omega_radps=40.0, cmd_filter_zeta=1.0), 0.004)
    x = np.zeros((1, 17))
    x[0, 6:10] = quat_from_euler_wxyz(0.0, 0.0, 3.1)
    bank.reset(np.array([0]), np.array([[0.0, 0.0, 3.1]]))
    setpoint = np.array([[0.0, 0.0, -3.1]])  # 0.083 rad further counter-clockwise
    torque, cmd, sat = np.zeros((1, 3)), np.zeros((1, 4)), np.zeros(1, bool)
    rates = []
    for _ in range(200):
        _attitude_step(bank, np.zeros(1, bool), sat, x, setpoint, np.array([OS4.mass_kg * G]), 0.004, torque, cmd)
        rates.append(bank.filt[0, 2, 1])
    assert bank.filt[0, 2, 0] == pytest.approx(-3.1, abs=1e-6)
    # Monotone, peak rate of a critically damped step of 0.083 rad (0.083 omega / e), not of 6.2 rad.
    assert min(rates) >= -1e-9 and max(rates) < 0.0832 * 40.0 / math.e
    assert torque[0, 2] > 0.0  # the vehicle (still at 3.1) is pushed counter-clockwise


# ---------------------------------------------------------------- IB attitude error dynamics


def _bank(n: int, ib_gains: IBGains, attitude_dt: float) -> ControllerBank:
    params = dynamics.PlantParams.from_airframes([OS4] * n)
    return ControllerBank.create(
        params, np.zeros(n, bool), [ib_gains] * n, [PIDGains()] * n, attitude_dt_s=attitude_dt, position_dt_s=0.01
    )


def _attitude_step(bank, on_ground, sat, x, setpoint, thrust_n, dt, torque, cmd):
    """One attitude step of ``bank`` toward a raw desired attitude and thrust, the reference at rest
    (zero acceleration, jerk and snap: the flat part is level, so the feedback part is the setpoint)."""
    n = x.shape[0]
    fb = np.zeros((n, 3))
    fb[:, :2] = setpoint[:, :2]
    fb[:, 2] = np.asarray(thrust_n) - bank.mass_kg * bank.gravity_mps2
    zero = np.zeros((n, 3))
    attitude_kernel(
        bank.use_pid,
        bank.flat_ff,
        np.ones(n, bool),
        on_ground,
        sat,
        x,
        setpoint,
        fb,
        zero,
        zero,
        zero,
        0.0,
        bank.gravity_mps2,
        bank.mass_kg,
        bank.ib_att,
        bank.fcoef,
        bank.filt,
        bank.att_ref,
        bank.ib_att_chi,
        bank.pid_att,
        bank.pid_att_chi,
        bank.inertia_jr,
        bank.mixer,
        bank.motor_tau_s,
        bank.rotor_prev,
        dt,
        torque,
        cmd,
    )


def _rigid_body_derivative(quat, omega, torque, inertia, jr_wr):
    """Independent SPEC §2 rotational dynamics (no motors): quaternion and body rates."""
    p, q, r = omega
    qw, qx, qy, qz = quat
    gyro = np.array([-jr_wr * q, jr_wr * p, 0.0])
    omega_dot = (torque + gyro - np.cross(omega, inertia * omega)) / inertia
    quat_dot = 0.5 * np.array(
        [-qx * p - qy * q - qz * r, qw * p + qy * r - qz * q, qw * q - qx * r + qz * p, qw * r + qx * q - qy * p]
    )
    return quat_dot, omega_dot


def test_ib_attitude_error_follows_the_designed_linear_dynamics_far_from_hover():
    """Exact inversion: e1 obeys chi' = e1, e1' = -c1 e1 - lam chi + e2, e2' = -e1 - c2 e2 at any attitude."""
    dt = 2.5e-4
    gains = IBGains()
    bank = _bank(1, gains, dt)
    euler0 = np.array([0.5, -0.35, 1.0])
    setpoint = np.array([[-0.1, 0.25, -0.6]])
    omega = np.array([1.5, -1.0, 1.2])
    rotor = np.array([150.0, 310.0, 150.0, 310.0])  # W_r = 320 rad/s: exercises the gyroscopic cancellation
    jr_wr = OS4.rotor_inertia_kgm2 * (-rotor[0] + rotor[1] - rotor[2] + rotor[3])
    quat = quat_from_euler_wxyz(*euler0)
    inertia = np.array(OS4.inertia_kgm2)
    bank.reset(np.array([0]), setpoint)  # filter at rest on the (constant) setpoint
    bank.ib_att[:, :, ib.G_CHI_MAX] = 1e9  # the law itself, without the integrator clamp
    x = np.zeros((1, 17))
    torque = np.zeros((1, 3))
    cmd = np.zeros((1, 4))
    sat = np.zeros(1, bool)

    # Predicted error dynamics per axis from the initial errors.
    from scipy.linalg import expm

    e1_0 = setpoint[0] - euler0
    eta_dot0 = euler_rates(euler0[None], omega[None])[0]
    predicted = []
    for a, loop in enumerate((gains.roll, gains.pitch, gains.yaw)):
        mat = np.array([[0.0, 1.0, 0.0], [-loop.lam, -loop.c1, 1.0], [0.0, -1.0, -loop.c2]])
        z0 = np.array([0.0, e1_0[a], loop.c1 * e1_0[a] - eta_dot0[a]])
        predicted.append([(expm(mat * t) @ z0)[1] for t in (0.1, 0.2, 0.4, 0.8)])
    predicted = np.array(predicted).T

    got = []
    checkpoints = {int(round(t / dt)) for t in (0.1, 0.2, 0.4, 0.8)}
    for k in range(int(round(0.8 / dt)) + 1):
        if k in checkpoints:
            got.append(setpoint[0] - np.array(euler_from_quat_wxyz(quat)))
        x[0, 6:10] = quat
        x[0, 10:13] = omega
        x[0, 13:17] = rotor
        _attitude_step(bank, np.zeros(1, bool), sat, x, setpoint, np.array([OS4.mass_kg * G]), dt, torque, cmd)
        sat[:] = False  # this test applies the torque directly, without rotors
        tq = torque[0]
        # RK4 of the rigid body with the torque held.
        k1 = _rigid_body_derivative(quat, omega, tq, inertia, jr_wr)
        k2 = _rigid_body_derivative(quat + 0.5 * dt * k1[0], omega + 0.5 * dt * k1[1], tq, inertia, jr_wr)
        k3 = _rigid_body_derivative(quat + 0.5 * dt * k2[0], omega + 0.5 * dt * k2[1], tq, inertia, jr_wr)
        k4 = _rigid_body_derivative(quat + dt * k3[0], omega + dt * k3[1], tq, inertia, jr_wr)
        quat = quat + dt / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        quat /= np.linalg.norm(quat)
        omega = omega + dt / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    got = np.array(got)
    got[:, 2] = np.mod(got[:, 2] + np.pi, 2 * np.pi) - np.pi
    scale = np.abs(e1_0).max()
    np.testing.assert_allclose(got, predicted, atol=1e-3 * scale)


def test_ib_attitude_loop_converges_on_the_real_plant_with_motor_lag():
    """Attitude-only flight of the 6-DOF plant (motors, mixer): a step in roll, pitch and yaw settles."""
    params = dynamics.PlantParams.from_airframes([OS4], ground_z_m=-100.0)
    dt, att_div = 0.002, 2
    bank = _bank(1, IBGains(), dt * att_div)
    state = dynamics.PlantState.hovering(np.array([[0.0, 0.0, 10.0]]), params)
    spare = state.copy()
    bank.reset(np.array([0]), np.zeros((1, 3)))
    setpoint = np.array([[0.2, -0.15, 0.5]])
    torque, cmd, sat = np.zeros((1, 3)), np.zeros((1, 4)), np.zeros(1, bool)
    errors = []
    for k in range(int(3.0 / dt)):
        if k % att_div == 0:
            e = euler_from_quat(np.ascontiguousarray(state.quat_wxyz))[0]
            thrust = OS4.mass_kg * G / (math.cos(e[0]) * math.cos(e[1]))
            _attitude_step(
                bank, state.on_ground, sat, state.packed, setpoint, np.array([thrust]), dt * att_div, torque, cmd
            )
            errors.append(setpoint[0] - e)
        new = dynamics.step_rk4(state, cmd, params, dt, out=spare)
        spare, state = state, new
    errors = np.abs(np.array(errors))
    t = np.arange(len(errors)) * dt * att_div
    assert errors[0].max() == pytest.approx(0.5)
    # Settled (yaw slower than roll/pitch; the default command filter, damping 0.7, lets the
    # 0.5 rad yaw step overshoot by a few per cent, so yaw is still 2.3e-3 rad out at 1.5 s).
    assert errors[t > 1.5, :2].max() < 2e-4 and errors[t > 1.5, 2].max() < 3e-3
    assert errors[t > 2.5].max() < 2e-4  # and keeps converging: the error dynamics are stable
    assert np.abs(bank.ib_att_chi).max() <= ib.INTEGRAL_TORQUE_SHARE * 1e3  # finite, clamped
