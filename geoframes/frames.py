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

The angle wrap and the quaternion/Euler conversions have one definition each: a compiled scalar
function (``*_one``, callable from the simulator's numba kernels and from Python alike), from which
the array forms are made.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, vectorize

TWO_PI = 2.0 * math.pi

# Rotation taking ENU world coordinates to NED (a symmetric involution).
_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Rotation taking FLU body coordinates to FRD (also an involution).
_FLU_FRD = np.diag([1.0, -1.0, -1.0])

# q_ned_frd = Q_ENU_TO_NED ⊗ q_enu_flu ⊗ Q_FLU_TO_FRD^-1 (scalar first).
# R_ENU_NED is a rotation of pi about the axis (1, 1, 0)/sqrt 2;
# R_FLU_FRD a rotation of pi about x.
_Q_ENU_NED_WXYZ = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
_Q_FLU_FRD_WXYZ = np.array([0.0, 1.0, 0.0, 0.0])


# Signatures given: compiled (or loaded from numba's cache) at import, so no caller pays for it later.
@njit("float64(float64)", cache=True)
def wrap_pi_one(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi], rad (the project's one range)."""
    t = math.pi - angle_rad
    if not (0.0 <= t < TWO_PI):  # the modulo only when needed: the same result, cheaper in range
        t = t % TWO_PI
    return math.pi - t


_wrap_pi_ufunc = vectorize(["float64(float64)"], cache=True)(wrap_pi_one.py_func)


def wrap_pi(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-pi, pi] (:func:`wrap_pi_one` on every element; a float for a scalar)."""
    wrapped = _wrap_pi_ufunc(np.asarray(angle_rad, dtype=float))
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def enu_to_ned(vec_enu: np.ndarray) -> np.ndarray:
    """(..., 3) ENU vector (position, velocity, acceleration) -> NED."""
    v = np.asarray(vec_enu, dtype=float)
    out = np.empty(v.shape)  # three assignments: half the cost of np.stack on the small arrays of a tick
    out[..., 0] = v[..., 1]
    out[..., 1] = v[..., 0]
    out[..., 2] = -v[..., 2]
    return out


def ned_to_enu(vec_ned: np.ndarray) -> np.ndarray:
    """(..., 3) NED vector -> ENU (the map is its own inverse)."""
    return enu_to_ned(vec_ned)


def flu_to_frd(vec_flu: np.ndarray) -> np.ndarray:
    """(..., 3) body FLU vector (e.g. body rates) -> FRD."""
    v = np.asarray(vec_flu, dtype=float)
    out = np.empty(v.shape)
    out[..., 0] = v[..., 0]
    out[..., 1] = -v[..., 1]
    out[..., 2] = -v[..., 2]
    return out


def frd_to_flu(vec_frd: np.ndarray) -> np.ndarray:
    """(..., 3) body FRD vector -> FLU (the map is its own inverse)."""
    return flu_to_frd(vec_frd)


def yaw_enu_to_ned(yaw_enu_rad):
    """Heading from ENU (from east, counter-clockwise) to NED (from north, clockwise); the map is its
    own inverse, so it also takes a NED heading to ENU."""
    return wrap_pi(np.pi / 2.0 - np.asarray(yaw_enu_rad, dtype=float))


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
    q = quat_multiply_wxyz(quat_multiply_wxyz(_Q_ENU_NED_WXYZ, quat_wxyz), quat_conjugate_wxyz(_Q_FLU_FRD_WXYZ))
    return _canonical(q)


def quat_ned_frd_to_enu_flu(quat_wxyz: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_enu_flu_to_ned_frd` (scalar first)."""
    q = quat_multiply_wxyz(quat_multiply_wxyz(quat_conjugate_wxyz(_Q_ENU_NED_WXYZ), quat_wxyz), _Q_FLU_FRD_WXYZ)
    return _canonical(q)


def _canonical(q: np.ndarray) -> np.ndarray:
    sign = np.where(q[..., :1] < 0.0, -1.0, 1.0)
    return q * sign


@njit("UniTuple(float64, 4)(float64, float64, float64)", cache=True)
def quat_from_euler_one(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles -> scalar-first unit quaternion ``(w, x, y, z)`` (R = Rz Ry Rx)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )


@njit("UniTuple(float64, 3)(float64, float64, float64, float64)", cache=True)
def euler_from_quat_one(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """Scalar-first unit quaternion -> ZYX Euler ``(roll, pitch, yaw)``, rad; pitch clipped to
    [-pi/2, pi/2] at the gimbal-lock singularity."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = math.asin(min(1.0, max(-1.0, 2.0 * (qw * qy - qz * qx))))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


@njit("float64[:, :](float64[:, :])", cache=True)
def quat_from_euler_rows(euler_rad: np.ndarray) -> np.ndarray:
    """(n, 3) ZYX (roll, pitch, yaw) -> (n, 4) scalar-first quaternions (:func:`quat_from_euler_one`)."""
    out = np.empty((euler_rad.shape[0], 4))
    for i in range(euler_rad.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = quat_from_euler_one(
            euler_rad[i, 0], euler_rad[i, 1], euler_rad[i, 2]
        )
    return out


@njit("float64[:, :](float64[:, :])", cache=True)
def euler_from_quat_rows(quat_wxyz: np.ndarray) -> np.ndarray:
    """(n, 4) scalar-first quaternions -> (n, 3) ZYX (roll, pitch, yaw), rad (:func:`euler_from_quat_one`)."""
    out = np.empty((quat_wxyz.shape[0], 3))
    for i in range(quat_wxyz.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = euler_from_quat_one(
            quat_wxyz[i, 0], quat_wxyz[i, 1], quat_wxyz[i, 2], quat_wxyz[i, 3]
        )
    return out


def quat_from_euler_wxyz(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """ZYX Euler angles (broadcast together) -> (..., 4) scalar-first unit quaternion (R = Rz Ry Rx)."""
    r, p, y = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll_rad, pitch_rad, yaw_rad)))
    if r.ndim == 0:
        return np.array(quat_from_euler_one(float(r), float(p), float(y)))
    rows = np.ascontiguousarray(np.stack([r.ravel(), p.ravel(), y.ravel()], axis=-1))
    return quat_from_euler_rows(rows).reshape(r.shape + (4,))


def euler_from_quat_wxyz(quat_wxyz: np.ndarray):
    """(..., 4) scalar-first quaternion -> ZYX Euler ``(roll, pitch, yaw)`` in rad (arrays of the
    leading shape; pitch clipped to [-pi/2, pi/2] at the gimbal-lock singularity)."""
    q = np.asarray(quat_wxyz, dtype=float)
    if q.ndim == 1:
        return euler_from_quat_one(q[0], q[1], q[2], q[3])
    e = euler_from_quat_rows(np.ascontiguousarray(q.reshape(-1, 4))).reshape(q.shape[:-1] + (3,))
    return e[..., 0], e[..., 1], e[..., 2]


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
