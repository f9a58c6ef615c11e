"""ENU/FLU <-> NED/FRD conversions round-trip and agree with each other (SPEC §1)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from geoframes.frames import (
    enu_to_ned,
    euler_enu_to_ned,
    euler_from_quat_wxyz,
    euler_ned_to_enu,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_from_euler_wxyz,
    quat_ned_frd_to_enu_flu,
    rotation_matrix_from_quat_wxyz,
    wrap_pi,
    yaw_enu_to_ned,
)

finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
roll = st.floats(min_value=-3.1, max_value=3.1)
pitch = st.floats(min_value=-1.5, max_value=1.5)  # away from gimbal lock
yaw = st.floats(min_value=-3.14, max_value=3.14)


@given(vec3)
def test_position_and_velocity_round_trip(v):
    assert np.allclose(ned_to_enu(enu_to_ned(v)), v)
    assert np.allclose(frd_to_flu(flu_to_frd(v)), v)


def test_enu_ned_axes():
    assert np.allclose(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    assert np.allclose(flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    assert yaw_enu_to_ned(0.0) == np.pi / 2  # facing east
    assert yaw_enu_to_ned(np.pi / 2) == 0.0  # facing north


@given(roll, pitch, yaw)
def test_euler_round_trip(r, p, y):
    back = euler_ned_to_enu(*euler_enu_to_ned(r, p, y))
    assert np.allclose(wrap_pi(np.array(back) - np.array([r, p, y])), 0.0, atol=1e-9)


@given(roll, pitch, yaw)
def test_quaternion_euler_round_trip(r, p, y):
    q = quat_from_euler_wxyz(r, p, y)
    assert np.isclose(np.linalg.norm(q), 1.0)
    back = euler_from_quat_wxyz(q)
    assert np.allclose(wrap_pi(np.array(back) - np.array([r, p, y])), 0.0, atol=1e-7)


@given(roll, pitch, yaw)
def test_quaternion_frame_change_round_trips_and_matches_euler(r, p, y):
    q_enu = quat_from_euler_wxyz(r, p, y)
    q_ned = quat_enu_flu_to_ned_frd(q_enu)
    back = quat_ned_frd_to_enu_flu(q_ned)
    sign = 1.0 if q_enu[0] >= 0 else -1.0
    assert np.allclose(back, sign * q_enu, atol=1e-12)
    # The NED/FRD quaternion is the one of the NED/FRD Euler angles.
    r2, p2, y2 = euler_enu_to_ned(r, p, y)
    assert np.allclose(q_ned, quat_enu_flu_to_ned_frd(q_enu), atol=1e-12)
    expected = quat_from_euler_wxyz(r2, p2, y2)
    expected = expected if expected[0] >= 0 else -expected
    assert np.allclose(q_ned, expected, atol=1e-9)


@settings(max_examples=50)
@given(roll, pitch, yaw, vec3)
def test_rotated_vectors_agree_across_frames(r, p, y, v_body_flu):
    """R_ned_frd applied to a body vector in FRD equals ENU->NED of R_enu_flu applied in FLU."""
    q_enu = quat_from_euler_wxyz(r, p, y)
    world_enu = rotation_matrix_from_quat_wxyz(q_enu) @ v_body_flu
    world_ned = rotation_matrix_from_quat_wxyz(quat_enu_flu_to_ned_frd(q_enu)) @ flu_to_frd(v_body_flu)
    assert np.allclose(enu_to_ned(world_enu), world_ned, atol=1e-6 * (1 + np.linalg.norm(v_body_flu)))


def test_batch_shapes():
    v = np.arange(12.0).reshape(4, 3)
    assert enu_to_ned(v).shape == (4, 3)
    q = quat_from_euler_wxyz(np.zeros(5), np.zeros(5), np.linspace(0, 1, 5))
    assert q.shape == (5, 4)
    assert quat_enu_flu_to_ned_frd(q).shape == (5, 4)


def test_wrap_fast_path_equals_the_modulo_form():
    from geoframes.frames import TWO_PI, wrap_pi, wrap_pi_one

    rng = np.random.default_rng(0)
    values = np.concatenate(
        [
            rng.uniform(-4.0, 4.0, 2000),
            rng.uniform(-50.0, 50.0, 200),
            [
                -np.pi,
                np.pi,
                np.nextafter(np.pi, 0.0),
                np.nextafter(-np.pi, 0.0),
                0.0,
                -0.0,
                1e-300,
                3 * np.pi,
                -3 * np.pi,
                np.inf,
                np.nan,
            ],
        ]
    )
    got = np.array([wrap_pi_one(v) for v in values])
    with np.errstate(invalid="ignore"):  # inf % x is NaN, as in the kernel
        want = np.pi - (np.pi - values) % TWO_PI
    np.testing.assert_array_equal(got, want)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(wrap_pi(values), want)  # the array form is the same function
    assert wrap_pi(np.pi) == np.pi and wrap_pi(-np.pi) == np.pi  # one range: (-pi, pi]
