"""Frame conventions shared by the ground station and the simulator (SPEC §1).

World frame ENU (x east, y north, z up), body frame FLU (x forward, y left,
z up). MAVLink speaks NED / FRD. Every function here is pure and
batch-first: arrays may carry any number of leading axes, the last axis is
the vector (3), the quaternion (4, scalar first: ``wxyz``) or absent for
scalar angles.

Euler angles are ZYX: ``R = Rz(yaw) Ry(pitch) Rx(roll)`` maps body to world
(SPEC §1). For the FLU/ENU pair and the FRD/NED pair the same physical
attitude has ``roll_frd = roll_flu``, ``pitch_frd = -pitch_flu`` and
``yaw_ned = pi/2 - yaw_enu``.

This package is imported by both ``gcs`` and ``vehicle_sim``; it holds only
conventions, never protocol or simulation state.
"""

from __future__ import annotations

import numpy as np

# Rotation taking ENU world coordinates to NED (a symmetric involution).
_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Rotation taking FLU body coordinates to FRD (also an involution).
_FLU_FRD = np.diag([1.0, -1.0, -1.0])

# q_ned_frd = Q_ENU_TO_NED ⊗ q_enu_flu ⊗ Q_FLU_TO_FRD^-1 (scalar first).
# R_ENU_NED is a rotation of pi about the axis (1, 1, 0)/sqrt 2;
# R_FLU_FRD a rotation of pi about x.
_Q_ENU_NED_WXYZ = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
_Q_FLU_FRD_WXYZ = np.array([0.0, 1.0, 0.0, 0.0])


def wrap_pi(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-pi, pi]."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle_rad, dtype=float), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def enu_to_ned(vec_enu: np.ndarray) -> np.ndarray:
    """(..., 3) ENU vector (position, velocity, acceleration) -> NED."""
    v = np.asarray(vec_enu, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(vec_ned: np.ndarray) -> np.ndarray:
    """(..., 3) NED vector -> ENU (the map is its own inverse)."""
    return enu_to_ned(vec_ned)


def flu_to_frd(vec_flu: np.ndarray) -> np.ndarray:
    """(..., 3) body FLU vector (e.g. body rates) -> FRD."""
    v = np.asarray(vec_flu, dtype=float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def frd_to_flu(vec_frd: np.ndarray) -> np.ndarray:
    """(..., 3) body FRD vector -> FLU (the map is its own inverse)."""
    return flu_to_frd(vec_frd)


def yaw_enu_to_ned(yaw_enu_rad):
    """Heading from ENU (from east, counter-clockwise) to NED (from north, clockwise)."""
    return wrap_pi(np.pi / 2.0 - np.asarray(yaw_enu_rad, dtype=float))


def yaw_ned_to_enu(yaw_ned_rad):
    """Heading from NED to ENU (the map is its own inverse)."""
    return yaw_enu_to_ned(yaw_ned_rad)


def euler_enu_to_ned(roll_rad, pitch_rad, yaw_rad):
    """ZYX Euler angles of a FLU body in ENU -> the same attitude as FRD in NED.

    Returns ``(roll_frd_rad, pitch_frd_rad, yaw_ned_rad)`` (SPEC §1).
    """
    return (
        wrap_pi(np.asarray(roll_rad, dtype=float)),
        -np.asarray(pitch_rad, dtype=float),
        yaw_enu_to_ned(yaw_rad),
    )


def euler_ned_to_enu(roll_rad, pitch_rad, yaw_rad):
    """ZYX Euler angles of a FRD body in NED -> FLU body in ENU (inverse of the above)."""
    return euler_enu_to_ned(roll_rad, pitch_rad, yaw_rad)


def quat_multiply_wxyz(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (..., 4) scalar-first quaternions."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate_wxyz(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse for unit quaternions) of (..., 4) scalar-first quaternions."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_enu_flu_to_ned_frd(quat_wxyz: np.ndarray) -> np.ndarray:
    """Attitude quaternion body FLU -> world ENU  to  body FRD -> world NED.

    Both scalar first (``wxyz``), Hamilton. The result is normalised to a
    non-negative scalar part so round trips compare equal.
    """
    q = quat_multiply_wxyz(
        quat_multiply_wxyz(_Q_ENU_NED_WXYZ, quat_wxyz), quat_conjugate_wxyz(_Q_FLU_FRD_WXYZ)
    )
    return _canonical(q)


def quat_ned_frd_to_enu_flu(quat_wxyz: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_enu_flu_to_ned_frd` (scalar first)."""
    q = quat_multiply_wxyz(
        quat_multiply_wxyz(quat_conjugate_wxyz(_Q_ENU_NED_WXYZ), quat_wxyz), _Q_FLU_FRD_WXYZ
    )
    return _canonical(q)


def _canonical(q: np.ndarray) -> np.ndarray:
    sign = np.where(q[..., :1] < 0.0, -1.0, 1.0)
    return q * sign


def quat_from_euler_wxyz(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """ZYX Euler angles -> (..., 4) scalar-first unit quaternion (R = Rz Ry Rx)."""
    hr = 0.5 * np.asarray(roll_rad, dtype=float)
    hp = 0.5 * np.asarray(pitch_rad, dtype=float)
    hy = 0.5 * np.asarray(yaw_rad, dtype=float)
    cr, sr = np.cos(hr), np.sin(hr)
    cp, sp = np.cos(hp), np.sin(hp)
    cy, sy = np.cos(hy), np.sin(hy)
    return np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        axis=-1,
    )


def euler_from_quat_wxyz(quat_wxyz: np.ndarray):
    """(..., 4) scalar-first quaternion -> ZYX Euler ``(roll, pitch, yaw)`` in rad.

    Pitch is clipped to [-pi/2, pi/2] at the gimbal-lock singularity.
    """
    q = np.asarray(quat_wxyz, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rotation_matrix_from_quat_wxyz(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) scalar-first unit quaternion -> (..., 3, 3) body-to-world rotation."""
    q = np.asarray(quat_wxyz, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[..., 0, 1] = 2.0 * (x * y - w * z)
    r[..., 0, 2] = 2.0 * (x * z + w * y)
    r[..., 1, 0] = 2.0 * (x * y + w * z)
    r[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[..., 1, 2] = 2.0 * (y * z - w * x)
    r[..., 2, 0] = 2.0 * (x * z - w * y)
    r[..., 2, 1] = 2.0 * (y * z + w * x)
    r[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r
