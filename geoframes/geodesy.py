"""WGS-84 geodesy: geodetic <-> ECEF <-> local ENU, and vehicle-local <-> world maps (SPEC §1).

Every vehicle reports its position in its own local NED frame, relative to its
own EKF origin (GPS_GLOBAL_ORIGIN / HOME_POSITION); the ground station owns
one world ENU frame anchored at the mission's geodetic origin. This module
maps between them through Earth-centred, Earth-fixed (ECEF) coordinates on the
WGS-84 ellipsoid, so the rotation between two tangent planes a few hundred
metres apart is kept (a flat-earth shortcut drops it, and with it centimetres
per hundred metres of height and the curvature drop ``d^2 / 2R``).

Conventions
-----------
* Geodetic coordinates are ``lat_deg`` (north positive, [-90, 90]),
  ``lon_deg`` (east positive) and ``alt_m``, the height **above the WGS-84
  ellipsoid**. MAVLink's GLOBAL_POSITION_INT ``alt`` and GPS_GLOBAL_ORIGIN
  ``altitude`` are AMSL; the difference (the geoid undulation, tens of metres)
  is constant over a field, so it cancels from relative positions as long as
  every origin uses the same datum. Whoever feeds AMSL in must feed AMSL
  everywhere.
* ECEF ``(x, y, z)`` in metres: x through (0 N, 0 E), z through the north pole.
* Local ENU about an origin: x east, y north, z up along the ellipsoid normal
  at the origin (SPEC §1 world frame). Local NED is its permutation, via
  :mod:`geoframes.frames`.
* Batch-first: every argument broadcasts; positions carry a trailing axis of
  3, angles and altitudes none. An *origin* is a :class:`GeodeticPoint` (whose
  fields may themselves be arrays, one origin per vehicle) or an array
  ``(..., 3)`` of ``[lat_deg, lon_deg, alt_m]`` rows.

All functions are pure numpy: no I/O, no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

# WGS-84 defining constants (NIMA TR8350.2) and derived values.
WGS84_A_M = 6378137.0
"""Semi-major axis (equatorial radius), m."""
WGS84_F = 1.0 / 298.257223563
"""Flattening."""
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
"""Semi-minor axis (polar radius), m (6356752.314245...)."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""First eccentricity squared."""
STANDARD_GRAVITY_MPS2 = 9.80665
"""Standard gravity g_n (CGPM 1901; ISO 80000-3), m/s^2: one value for every side of the project."""

__all__ = [
    "WGS84_A_M",
    "WGS84_B_M",
    "WGS84_E2",
    "WGS84_F",
    "GeodeticPoint",
    "LocalToWorld",
    "ecef_from_enu",
    "ecef_from_geodetic",
    "enu_from_ecef",
    "enu_from_geodetic",
    "enu_rotation_from_ecef",
    "geodetic_from_ecef",
    "geodetic_from_enu",
    "local_to_world",
    "vehicle_ned_from_world_enu",
    "world_enu_from_vehicle_ned",
]


@dataclass(frozen=True)
class GeodeticPoint:
    """A geodetic position on WGS-84 (fields may be arrays of equal shape for a batch)."""

    lat_deg: float
    """Latitude, degrees north, [-90, 90]."""
    lon_deg: float
    """Longitude, degrees east."""
    alt_m: float = 0.0
    """Height above the WGS-84 ellipsoid, m."""

    def as_array(self) -> np.ndarray:
        """``(..., 3)`` array of ``[lat_deg, lon_deg, alt_m]``."""
        return np.stack(
            np.broadcast_arrays(
                np.asarray(self.lat_deg, dtype=float),
                np.asarray(self.lon_deg, dtype=float),
                np.asarray(self.alt_m, dtype=float),
            ),
            axis=-1,
        )


Origin = GeodeticPoint | np.ndarray


def _origin_parts(origin: Origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split an origin into ``(lat_deg, lon_deg, alt_m)`` arrays."""
    if isinstance(origin, GeodeticPoint):
        return (
            np.asarray(origin.lat_deg, dtype=float),
            np.asarray(origin.lon_deg, dtype=float),
            np.asarray(origin.alt_m, dtype=float),
        )
    arr = np.asarray(origin, dtype=float)
    if arr.shape[-1:] != (3,):
        raise ValueError(f"origin must be a GeodeticPoint or (..., 3) [lat_deg, lon_deg, alt_m], got shape {arr.shape}")
    return arr[..., 0], arr[..., 1], arr[..., 2]


def ecef_from_geodetic(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """Geodetic (deg, deg, m above ellipsoid) -> ``(..., 3)`` ECEF, m.

    ``N = a / sqrt(1 - e^2 sin^2 lat)`` is the prime-vertical radius of
    curvature; ``x = (N + h) cos lat cos lon``, ``y = (N + h) cos lat sin lon``,
    ``z = (N (1 - e^2) + h) sin lat``.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    h = np.asarray(alt_m, dtype=float)
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    x = (n + h) * cos_lat * np.cos(lon)
    y = (n + h) * cos_lat * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * sin_lat
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def geodetic_from_ecef(ecef_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(..., 3)`` ECEF, m -> ``(lat_deg, lon_deg, alt_m)``, exact closed form.

    Vermeille's closed-form solution (J. Geodesy 76, 2002, 451-454): no
    iteration, accurate to well below 1e-9 deg and 0.1 mm everywhere from the
    Earth's surface to far beyond geostationary orbit, poles and equator
    included. Valid for points more than ~45 km from the Earth's centre
    (outside the ellipsoid's evolute), i.e. any altitude above -6300 km.
    ``lon_deg`` is in (-180, 180]; at the poles it is 0.
    """
    p_ecef = np.asarray(ecef_m, dtype=float)
    x, y, z = p_ecef[..., 0], p_ecef[..., 1], p_ecef[..., 2]
    a2 = WGS84_A_M * WGS84_A_M
    e2 = WGS84_E2
    e4 = e2 * e2
    rho2 = x * x + y * y
    rho = np.sqrt(rho2)
    p = rho2 / a2
    q = (1.0 - e2) / a2 * z * z
    r = (p + q - e4) / 6.0
    s = e4 * p * q / (4.0 * r * r * r)
    t = np.cbrt(1.0 + s + np.sqrt(s * (2.0 + s)))
    u = r * (1.0 + t + 1.0 / t)
    v = np.sqrt(u * u + e4 * q)
    w = e2 * (u + v - q) / (2.0 * v)
    k = np.sqrt(u + v + w * w) - w
    d = k * rho / (k + e2)
    dz = np.sqrt(d * d + z * z)
    lat = 2.0 * np.arctan2(z, d + dz)
    alt = (k + e2 - 1.0) / k * dz
    lon = np.arctan2(y, x)
    return np.degrees(lat), np.degrees(lon), alt


def geodetic_from_ecef_scalar(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """:func:`geodetic_from_ecef` of one point in scalar maths (``math``, no arrays): the same
    closed form (Vermeille 2002), for per-message code where numpy's overhead dominates."""
    a2 = WGS84_A_M * WGS84_A_M
    e2 = WGS84_E2
    e4 = e2 * e2
    rho2 = x_m * x_m + y_m * y_m
    rho = math.sqrt(rho2)
    p = rho2 / a2
    q = (1.0 - e2) / a2 * z_m * z_m
    r = (p + q - e4) / 6.0
    s = e4 * p * q / (4.0 * r * r * r)
    t = (1.0 + s + math.sqrt(s * (2.0 + s))) ** (1.0 / 3.0)
    u = r * (1.0 + t + 1.0 / t)
    v = math.sqrt(u * u + e4 * q)
    w = e2 * (u + v - q) / (2.0 * v)
    k = math.sqrt(u + v + w * w) - w
    d = k * rho / (k + e2)
    dz = math.sqrt(d * d + z_m * z_m)
    lat = 2.0 * math.atan2(z_m, d + dz)
    alt = (k + e2 - 1.0) / k * dz
    return math.degrees(lat), math.degrees(math.atan2(y_m, x_m)), alt


def enu_rotation_from_ecef(lat_deg, lon_deg) -> np.ndarray:
    """``(..., 3, 3)`` rotation taking ECEF vectors to the local ENU frame at (lat, lon).

    Rows are the east, north and up unit vectors expressed in ECEF; the
    transpose takes ENU vectors back to ECEF.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    lat, lon = np.broadcast_arrays(lat, lon)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    r = np.empty(lat.shape + (3, 3))
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = -so, co, 0.0
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = -sl * co, -sl * so, cl
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = cl * co, cl * so, sl
    return r


def _apply(rot: np.ndarray, vec: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", rot, vec)


def _apply_transpose(rot: np.ndarray, vec: np.ndarray) -> np.ndarray:
    return np.einsum("...ji,...j->...i", rot, vec)


#: NED <-> ENU axis swap as a matrix (SPEC §1: E = y_ned, N = x_ned, U = -z_ned); its own inverse.
_NED_ENU_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _apply_3x3(mat: np.ndarray, vec) -> np.ndarray:
    """``mat @ vec`` for one (3, 3) map and one (3,) vector (the common case), batched otherwise."""
    v = np.asarray(vec, dtype=float)
    if mat.ndim == 2 and v.ndim == 1:
        return mat @ v
    return np.einsum("...ij,...j->...i", mat, v)


def _enu_frame(origin: Origin) -> tuple[np.ndarray, np.ndarray]:
    """``(ECEF of origin, ENU-from-ECEF rotation)``; remembered for a single (scalar) GeodeticPoint.

    A mission's origin is converted about at every 10 Hz record (the vehicles' LocationFix): its two
    terms cost more than the conversion of five points.
    """
    if isinstance(origin, GeodeticPoint) and all(
        isinstance(v, (int, float)) for v in (origin.lat_deg, origin.lon_deg, origin.alt_m)
    ):
        return _enu_frame_of(float(origin.lat_deg), float(origin.lon_deg), float(origin.alt_m))
    lat0, lon0, alt0 = _origin_parts(origin)
    return ecef_from_geodetic(lat0, lon0, alt0), enu_rotation_from_ecef(lat0, lon0)


@lru_cache(maxsize=256)
def _enu_frame_of(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[np.ndarray, np.ndarray]:
    ecef0 = ecef_from_geodetic(lat_deg, lon_deg, alt_m)
    rot = enu_rotation_from_ecef(lat_deg, lon_deg)
    ecef0.setflags(write=False)  # shared by every later call
    rot.setflags(write=False)
    return ecef0, rot


def enu_from_ecef(ecef_m: np.ndarray, origin: Origin) -> np.ndarray:
    """``(..., 3)`` ECEF, m -> ``(..., 3)`` local ENU about ``origin``, m."""
    ecef0, rot = _enu_frame(origin)
    return _apply(rot, np.asarray(ecef_m, dtype=float) - ecef0)


def ecef_from_enu(enu_m: np.ndarray, origin: Origin) -> np.ndarray:
    """``(..., 3)`` local ENU about ``origin``, m -> ``(..., 3)`` ECEF, m."""
    ecef0, rot = _enu_frame(origin)
    return ecef0 + _apply_transpose(rot, np.asarray(enu_m, dtype=float))


def enu_from_geodetic(lat_deg, lon_deg, alt_m, origin: Origin) -> np.ndarray:
    """Geodetic (deg, deg, m above ellipsoid) -> ``(..., 3)`` ENU about ``origin``, m."""
    return enu_from_ecef(ecef_from_geodetic(lat_deg, lon_deg, alt_m), origin)


def geodetic_from_enu(enu_m: np.ndarray, origin: Origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(..., 3)`` ENU about ``origin``, m -> ``(lat_deg, lon_deg, alt_m)``."""
    return geodetic_from_ecef(ecef_from_enu(enu_m, origin))


@dataclass(frozen=True)
class LocalToWorld:
    """Rigid map from a vehicle's local NED frame to the mission world ENU frame.

    ``pos_world_enu = rot_world_from_local_enu @ ned_to_enu(pos_local_ned) + offset_world_enu_m``.
    Built once per vehicle origin by :func:`local_to_world` and applied at the
    setpoint rate; fields may carry a leading vehicle axis ``(n, 3, 3)`` /
    ``(n, 3)`` for a batch of vehicles with different origins.
    """

    rot_world_from_local_enu: np.ndarray
    """``(..., 3, 3)`` rotation from the vehicle's local ENU axes to world ENU axes."""
    offset_world_enu_m: np.ndarray
    """``(..., 3)`` the vehicle origin's position in world ENU, m."""

    @cached_property
    def _world_enu_from_local_ned(self) -> np.ndarray:
        # rot @ P with P the NED <-> ENU axis swap (its own inverse): one matrix per direction, so a
        # single-vehicle map at the setpoint rate is one 3x3 product (the map is applied per message).
        return np.matmul(self.rot_world_from_local_enu, _NED_ENU_SWAP)

    @cached_property
    def _local_ned_from_world_enu(self) -> np.ndarray:
        return np.swapaxes(self._world_enu_from_local_ned, -1, -2)  # orthonormal: inverse = transpose

    def pos_world_enu_from_local_ned(self, pos_local_ned_m: np.ndarray) -> np.ndarray:
        """``(..., 3)`` vehicle-local NED position, m -> world ENU position, m."""
        return _apply_3x3(self._world_enu_from_local_ned, pos_local_ned_m) + self.offset_world_enu_m

    def state_world_enu_from_local_ned(
        self, x_m: float, y_m: float, z_m: float, vx_mps: float, vy_mps: float, vz_mps: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """One vehicle's local NED position (m) and velocity (m/s), given as floats (a telemetry
        message's fields) -> its ``(3,)`` world ENU position and velocity: the products of
        :meth:`pos_world_enu_from_local_ned` and :meth:`vec_world_enu_from_local_ned`, bit for bit,
        without their checks (a single-vehicle map; called per received position)."""
        m = self._world_enu_from_local_ned
        return m @ np.array((x_m, y_m, z_m)) + self.offset_world_enu_m, m @ np.array((vx_mps, vy_mps, vz_mps))

    def rows_local_ned_from_world_enu(self, pos_world_enu_m: np.ndarray, *vecs_world_enu: np.ndarray) -> np.ndarray:
        """A position and free vectors at once (a setpoint's position, velocity, acceleration).

        ``(..., 3)`` each -> ``(..., 1 + len(vecs), 3)``: row 0 is
        :meth:`pos_local_ned_from_world_enu`, row ``j`` :meth:`vec_local_ned_from_world_enu` of
        ``vecs[j - 1]``; one matrix product for all of them (``rows @ M^T``, ``M^T`` the inverse map).
        """
        delta = np.asarray(pos_world_enu_m, dtype=float) - self.offset_world_enu_m
        rows = np.stack([delta, *(np.asarray(v, dtype=float) for v in vecs_world_enu)], axis=-2)
        return np.matmul(rows, self._world_enu_from_local_ned)

    def pos_local_ned_from_world_enu(self, pos_world_enu_m: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world ENU position, m -> vehicle-local NED position (a setpoint), m."""
        delta = np.asarray(pos_world_enu_m, dtype=float) - self.offset_world_enu_m
        return _apply_3x3(self._local_ned_from_world_enu, delta)

    def vec_world_enu_from_local_ned(self, vec_local_ned: np.ndarray) -> np.ndarray:
        """Free vector (velocity, acceleration) local NED -> world ENU (rotation only)."""
        return _apply_3x3(self._world_enu_from_local_ned, vec_local_ned)

    def vec_local_ned_from_world_enu(self, vec_world_enu: np.ndarray) -> np.ndarray:
        """Free vector (velocity, acceleration) world ENU -> local NED (rotation only)."""
        return _apply_3x3(self._local_ned_from_world_enu, vec_world_enu)

    def yaw_rotation_rad(self) -> np.ndarray:
        """Angle (rad, ENU, counter-clockwise) of the local east axis seen in the world frame.

        The tangent planes of two origins differ mostly by meridian
        convergence, ``~ Δlon sin(lat)``: a yaw measured in the vehicle's local
        frame equals the world yaw minus this angle (to first order). Zero for
        a shared origin.
        """
        rot = self.rot_world_from_local_enu
        return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def local_to_world(vehicle_origin: Origin, world_origin: Origin) -> LocalToWorld:
    """Build the :class:`LocalToWorld` map of a vehicle (or batch) whose local origin is ``vehicle_origin``.

    The rotation is ``R_world_enu<-ecef @ R_ecef<-local_enu`` and the offset the
    vehicle origin expressed in world ENU: the two tangent planes are related
    exactly on the ellipsoid, not by a flat-earth translation.
    """
    v_lat, v_lon, v_alt = _origin_parts(vehicle_origin)
    w_lat, w_lon, _ = _origin_parts(world_origin)
    rot_local = enu_rotation_from_ecef(v_lat, v_lon)
    rot_world = enu_rotation_from_ecef(w_lat, w_lon)
    rot = np.einsum("...ij,...kj->...ik", rot_world, rot_local)  # R_w @ R_v^T
    offset = enu_from_geodetic(v_lat, v_lon, v_alt, world_origin)
    return LocalToWorld(rot_world_from_local_enu=rot, offset_world_enu_m=offset)


def world_enu_from_vehicle_ned(pos_local_ned_m: np.ndarray, vehicle_origin: Origin, world_origin: Origin) -> np.ndarray:
    """``(..., 3)`` a vehicle's LOCAL_POSITION_NED (about its own origin), m -> world ENU, m."""
    return local_to_world(vehicle_origin, world_origin).pos_world_enu_from_local_ned(pos_local_ned_m)


def vehicle_ned_from_world_enu(pos_world_enu_m: np.ndarray, vehicle_origin: Origin, world_origin: Origin) -> np.ndarray:
    """``(..., 3)`` world ENU target, m -> the vehicle's local NED setpoint about its own origin, m."""
    return local_to_world(vehicle_origin, world_origin).pos_local_ned_from_world_enu(pos_world_enu_m)
