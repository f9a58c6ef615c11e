"""Tracking errors, SPEC §6: reference minus actual, in the thesis's frames (pure).

Per vehicle the reference is what its own controller was tracking, as the vehicle reports it
(ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED), against what it reports it did (ATTITUDE,
LOCAL_POSITION_NED). Errors are given as Euler angles of the FLU body in world ENU
(``phi, theta, psi``) and positions in ENU (``X`` east, ``Y`` north, ``Z`` up); the conversion from
MAVLink's NED/FRD only flips signs and offsets yaw (SPEC §1), so RMS values do not depend on it.

* :class:`LiveTrackingErrors`: message by message, as the ground station receives them (the live
  Foxglove channels);
* :func:`interp_at`, :func:`tracking_errors`, :func:`rms`: over whole series (the report).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from geoframes.frames import euler_from_quat_one, wrap_pi, wrap_pi_one

TRACKED_MESSAGES = frozenset({"ATTITUDE", "ATTITUDE_TARGET", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED"})
"""The messages :meth:`LiveTrackingErrors.update` looks at."""
_ATTITUDE_TARGET_IGNORE_ATTITUDE = 128
_POSITION_TARGET_IGNORE_POSITION = 0b111


class LiveTrackingErrors:
    """The latest reference of every vehicle, and the error of each actual against it."""

    def __init__(self) -> None:
        self._att_ref: dict[int, tuple[float, float, float]] = {}
        self._pos_ref: dict[int, tuple[float, float, float]] = {}

    def update(self, sysid: int, name: str, fields: Mapping[str, Any]):
        """Take one message of :data:`TRACKED_MESSAGES` (its fields): a reference is remembered; an
        actual gives ``(kind, time_boot_ms, (e1, e2, e3))`` against the latest reference --
        ``("attitude", ..., (phi, theta, psi))`` rad or ``("position", ..., (x, y, z))`` m -- or None
        before a reference."""
        if name == "ATTITUDE_TARGET":
            if not fields["type_mask"] & _ATTITUDE_TARGET_IGNORE_ATTITUDE:
                w, x, y, z = fields["q"]
                n = math.sqrt(w * w + x * x + y * y + z * z)
                if n > 1e-6 and math.isfinite(n):
                    self._att_ref[sysid] = euler_from_quat_one(w / n, x / n, y / n, z / n)
        elif name == "POSITION_TARGET_LOCAL_NED":
            if not fields["type_mask"] & _POSITION_TARGET_IGNORE_POSITION:
                self._pos_ref[sysid] = (fields["x"], fields["y"], fields["z"])
        elif name == "ATTITUDE":
            ref = self._att_ref.get(sysid)
            if ref is not None:
                return (
                    "attitude",
                    fields["time_boot_ms"],
                    (
                        wrap_pi_one(ref[0] - fields["roll"]),  # roll_flu = roll_frd
                        -(ref[1] - fields["pitch"]),  # pitch_flu = -pitch_frd
                        wrap_pi_one(-(ref[2] - fields["yaw"])),
                    ),
                )  # yaw_enu = pi/2 - yaw_ned
        elif name == "LOCAL_POSITION_NED":
            ref = self._pos_ref.get(sysid)
            if ref is not None:
                return (
                    "position",
                    fields["time_boot_ms"],
                    (
                        ref[1] - fields["y"],  # east = y_ned
                        ref[0] - fields["x"],  # north = x_ned
                        -(ref[2] - fields["z"]),
                    ),
                )  # up = -z_ned
        return None


def interp_at(t_query: np.ndarray, t: np.ndarray, values: np.ndarray, angular: bool = False) -> np.ndarray:
    """Linear interpolation of ``values`` (k, d) sampled at ``t`` (k,) onto ``t_query`` (m,).

    ``angular``: values are angles in rad; they are unwrapped along time
    first and the result wrapped to (-pi, pi]. Queries outside ``[t[0],
    t[-1]]`` give NaN. ``t`` must be non-decreasing.
    """
    t = np.asarray(t, dtype=float)
    v = np.asarray(values, dtype=float).reshape(len(t), -1)
    q = np.asarray(t_query, dtype=float)
    out = np.full((len(q), v.shape[1]), np.nan)
    if len(t) == 0:
        return out
    if angular:
        v = np.unwrap(v, axis=0)
    inside = (q >= t[0]) & (q <= t[-1])
    for j in range(v.shape[1]):
        out[inside, j] = np.interp(q[inside], t, v[:, j])
    return wrap_pi(out) if angular else out


def tracking_errors(reference: np.ndarray, actual: np.ndarray, angular: bool = False) -> np.ndarray:
    """Reference minus actual (SPEC §6), (m, d); angular errors wrapped to (-pi, pi]."""
    e = np.asarray(reference, dtype=float) - np.asarray(actual, dtype=float)
    return wrap_pi(e) if angular else e


def rms(errors: np.ndarray) -> np.ndarray:
    """Root mean square over the sample axis (0), ignoring NaN rows; NaN if no samples."""
    e = np.asarray(errors, dtype=float)
    if e.ndim == 1:
        e = e[:, None]
    ok = ~np.isnan(e).any(axis=1)
    if not ok.any():
        return np.full(e.shape[1], np.nan)
    return np.sqrt(np.mean(e[ok] ** 2, axis=0))


__all__ = ["TRACKED_MESSAGES", "LiveTrackingErrors", "interp_at", "rms", "tracking_errors"]
