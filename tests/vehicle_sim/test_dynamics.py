"""Invariants of the 6-DOF plant (SPEC §2)."""

import numpy as np
import pytest

from geoframes.frames import quat_from_euler_wxyz
from vehicle_sim.airframe import load_airframe
from vehicle_sim.dynamics import (
    PlantParams,
    PlantState,
    hover_rotor_speed_radps,
    inputs_from_rotor_sq,
    mix,
    step_rk4,
)

DT_S = 0.002  # 500 Hz


def params_for(name="os4", n=1, **overrides):
    params = PlantParams.from_airframes([load_airframe(name)] * n)
    for key, value in overrides.items():
        object.__setattr__(params, key, np.broadcast_to(np.asarray(value, float), getattr(params, key).shape).copy())
    return params


def run(state, cmd, params, seconds, **kw):
    for _ in range(int(round(seconds / DT_S))):
        state = step_rk4(state, cmd, params, DT_S, **kw)
    return state


@pytest.mark.parametrize("airframe", ["os4", "x500", "crazyflie"])
def test_hover_at_hover_rotor_speed_stays_put(airframe):
    params = params_for(airframe)
    start = PlantState.hovering(np.array([[1.0, -2.0, 5.0]]), params, yaw_enu_rad=0.3)
    cmd = np.repeat(hover_rotor_speed_radps(params)[:, None], 4, axis=1)
    end = run(start.copy(), cmd, params, 10.0)
    assert np.max(np.abs(end.pos_enu_m - start.pos_enu_m)) < 1e-6
    assert np.max(np.abs(end.vel_enu_mps)) < 1e-6
    assert np.max(np.abs(end.quat_wxyz - start.quat_wxyz)) < 1e-6
    assert np.max(np.abs(end.omega_flu_radps)) < 1e-6


def test_hover_is_not_trivially_static():
    """A rotor speed 1 % above hover must climb: the hover test could fail."""
    params = params_for()
    start = PlantState.hovering(np.array([[0.0, 0.0, 5.0]]), params)
    cmd = np.full((1, 4), 1.01 * hover_rotor_speed_radps(params)[0])
    end = run(start.copy(), cmd, params, 2.0)
    assert end.pos_enu_m[0, 2] - 5.0 > 0.1


def test_torque_free_tumbling_conserves_angular_momentum():
    # No rotor inertia (no gyroscopic coupling), rotors stopped, no gravity, no aero damping.
    params = params_for(rotor_inertia_kgm2=0.0, rot_damping_nms=0.0, rotor_speed_min_radps=0.0)
    object.__setattr__(params, "gravity_mps2", 0.0)
    state = PlantState.hovering(np.array([[0.0, 0.0, 100.0]]), params)
    state.packed[:, 13:17] = 0.0
    state.packed[:, 6:10] = quat_from_euler_wxyz(0.3, -0.2, 1.0)
    state.packed[:, 10:13] = [1.5, -0.7, 2.3]  # rad/s, about all three axes
    cmd = np.zeros((1, 4))
    inertia = params.inertia_kgm2[0]

    def world_momentum(s):
        from geoframes.frames import rotation_matrix_from_quat_wxyz

        rot = rotation_matrix_from_quat_wxyz(s.quat_wxyz[0])
        return rot @ (inertia * s.omega_flu_radps[0])

    h0 = world_momentum(state)
    end = run(state, cmd, params, 10.0)
    h1 = world_momentum(end)
    assert np.linalg.norm(h1 - h0) / np.linalg.norm(h0) < 1e-6
    # The body rates did change (Euler's equations at work): the test is not trivial.
    assert np.linalg.norm(end.omega_flu_radps[0] - [1.5, -0.7, 2.3]) > 0.1


def test_free_fall_matches_half_g_t_squared():
    params = params_for(drag_coeff_body=0.0, rotor_speed_min_radps=0.0)
    state = PlantState.hovering(np.array([[0.0, 0.0, 100.0]]), params)
    state.packed[:, 13:17] = 0.0
    end = run(state, np.zeros((1, 4)), params, 3.0)
    expected_drop = 0.5 * params.gravity_mps2 * 3.0**2
    assert end.pos_enu_m[0, 2] == pytest.approx(100.0 - expected_drop, abs=1e-9)
    assert end.vel_enu_mps[0, 2] == pytest.approx(-params.gravity_mps2 * 3.0, abs=1e-9)


def test_vehicle_on_ground_with_idle_motors_stays_on_ground():
    params = params_for()
    state = PlantState.at_rest(np.array([[3.0, 4.0, 0.0]]), yaw_enu_rad=0.5)
    idle = np.full((1, 4), params.rotor_speed_min_radps[0])  # armed idle
    end = run(state.copy(), idle, params, 5.0)
    assert end.on_ground[0]
    assert np.array_equal(end.pos_enu_m, state.pos_enu_m)
    assert np.allclose(end.vel_enu_mps, 0.0)
    assert np.allclose(end.quat_wxyz, state.quat_wxyz, atol=1e-12)


def test_leaves_ground_only_when_thrust_exceeds_weight():
    params = params_for()
    hover = hover_rotor_speed_radps(params)[0]
    state = PlantState.at_rest(np.zeros((2, 3)))
    params2 = PlantParams.from_airframes([load_airframe("os4")] * 2)
    cmd = np.array([[0.99 * hover] * 4, [1.05 * hover] * 4])
    end = run(state, cmd, params2, 2.0)
    assert end.on_ground[0] and end.pos_enu_m[0, 2] == 0.0
    assert not end.on_ground[1] and end.pos_enu_m[1, 2] > 0.1


def test_landing_does_not_sink_or_bounce():
    params = params_for(rotor_speed_min_radps=0.0)
    state = PlantState.hovering(np.array([[0.0, 0.0, 1.0]]), params)
    state.packed[:, 13:17] = 0.0
    heights = []
    for _ in range(1000):
        state = step_rk4(state, np.zeros((1, 4)), params, DT_S)
        heights.append(state.pos_enu_m[0, 2])
    assert min(heights) == 0.0  # never below the ground plane
    after = np.array(heights[heights.index(0.0) :])
    assert np.all(after == 0.0)  # no bounce
    assert state.on_ground[0]


def test_mixer_inverts_inputs_and_reports_saturation():
    params = PlantParams.from_airframes([load_airframe("os4")] * 2)
    hover = hover_rotor_speed_radps(params)
    w_sq = np.array([[1.1, 0.9, 1.05, 0.95], [1.0, 1.0, 1.0, 1.0]]) * hover[:, None] ** 2
    u = inputs_from_rotor_sq(w_sq, params)
    result = mix(u, params)
    assert np.allclose(result.rotor_cmd_radps**2, w_sq)
    assert not result.saturated.any()
    too_much = u.copy()
    too_much[:, 0] *= 3.0  # beyond thrust-to-weight 2
    sat = mix(too_much, params)
    assert sat.saturated.all()
    assert np.all(sat.rotor_cmd_radps <= params.rotor_speed_max_radps[:, None] + 1e-9)


def test_roll_torque_produces_positive_roll_rate():
    """Sign check of mixer and Euler equations: +U2 gives +p (about FLU x), -U3 gives -q, +U4 gives +r."""
    params = params_for(rotor_inertia_kgm2=0.0)
    state = PlantState.hovering(np.array([[0.0, 0.0, 10.0]]), params)
    hover = hover_rotor_speed_radps(params)[0]
    u = np.array([[params.mass_kg[0] * 9.80665, 0.01, -0.02, 0.001]])
    cmd = mix(u, params).rotor_cmd_radps
    state.packed[:, 13:17] = cmd  # no lag transient
    end = run(state, cmd, params, 0.05)
    p, q, r = end.omega_flu_radps[0]
    assert p > 0 and q < 0 and r > 0
    assert hover > 0


def test_batch_steps_vehicles_independently():
    params = PlantParams.from_airframes([load_airframe("os4"), load_airframe("x500"), load_airframe("crazyflie")])
    state = PlantState.hovering(np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 5.0], [0.0, 10.0, 5.0]]), params)
    cmd = np.repeat(hover_rotor_speed_radps(params)[:, None], 4, axis=1)
    cmd[1] *= 1.02
    end = run(state, cmd, params, 1.0)
    assert abs(end.pos_enu_m[0, 2] - 5.0) < 1e-6
    assert end.pos_enu_m[1, 2] > 5.05
    assert abs(end.pos_enu_m[2, 2] - 5.0) < 1e-6


def test_wind_drag_pushes_vehicle_downwind():
    params = params_for()
    state = PlantState.hovering(np.array([[0.0, 0.0, 5.0]]), params)
    cmd = np.repeat(hover_rotor_speed_radps(params)[:, None], 4, axis=1)
    end = run(state, cmd, params, 1.0, wind_enu_mps=np.array([[5.0, 0.0, 0.0]]))
    assert end.vel_enu_mps[0, 0] > 0.1
    assert abs(end.vel_enu_mps[0, 1]) < 1e-9


def test_stopped_motors_spin_down_to_zero():
    """A zero command (disarmed) stops the rotors: the plant does not impose the armed idle."""
    params = params_for()
    state = PlantState.at_rest(np.zeros((1, 3)))
    state.packed[:, 13:17] = 100.0
    end = run(state, np.zeros((1, 4)), params, 1.0)
    assert np.all(end.rotor_radps < 1e-6)
    assert end.on_ground[0]


def test_gyroscopic_moment_sign():
    """SPEC §2: M_gyro = (-J_r q W_r, +J_r p W_r, 0); with W_r > 0 and p > 0 pitch rate grows positive."""
    params = params_for(rot_damping_nms=0.0)
    state = PlantState.hovering(np.array([[0.0, 0.0, 50.0]]), params)
    hover = hover_rotor_speed_radps(params)[0]
    state.packed[:, 13:17] = [hover * 0.9, hover * 1.1, hover * 0.9, hover * 1.1]  # W_r > 0, no roll/pitch torque
    cmd = state.rotor_radps.copy()
    state.packed[:, 10] = 1.0  # p
    end = step_rk4(state, cmd, params, 1e-3)
    w_r = 0.4 * hover
    expected_q_dot = params.rotor_inertia_kgm2[0] * 1.0 * w_r / params.inertia_kgm2[0, 1]
    q_dot = end.omega_flu_radps[0, 1] / 1e-3
    assert q_dot == pytest.approx(expected_q_dot, rel=0.05)
