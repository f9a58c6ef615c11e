"""The altitude reference: the quintic rest-to-rest climb of SPEC §5 (thesis §4.1), pure.

The horizontal law (:mod:`gcs.formation.law`) and this profile are separate; whether climb and
formation overlap is the mission's choice (step the law during the climb, or hold it).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["QUINTIC_PEAK_ACCEL", "QUINTIC_PEAK_JERK", "QUINTIC_PEAK_SPEED", "quintic_profile"]

#: Peaks of :func:`quintic_profile` for a climb of height ``h`` over ``T``: speed ``15 h / (8 T)``
#: (at ``u = 1/2``), acceleration ``10 h / (sqrt(3) T^2)`` (at ``u = 1/2 -+ sqrt(3)/6``) and jerk
#: ``60 h / T^3`` (at both ends).
QUINTIC_PEAK_SPEED = 15.0 / 8.0  # x h / T
QUINTIC_PEAK_ACCEL = 10.0 / math.sqrt(3.0)  # x h / T^2
QUINTIC_PEAK_JERK = 60.0  # x h / T^3


def quintic_profile(t_s, start_m, end_m, duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic rest-to-rest profile from ``start_m`` to ``end_m`` over ``duration_s``.

    Thesis §4.1 / SPEC §5: zero velocity and acceleration at both ends.
    ``z = z0 + (z1 - z0)(10 u^3 - 15 u^4 + 6 u^5)``, ``u = clip(t / T, 0, 1)``;
    before 0 it holds ``start_m``, after ``duration_s`` it holds ``end_m``.
    ``t_s`` is time since the start of the profile, s. Arrays broadcast (e.g.
    start (n,) altitudes, scalar end). Returns (z m, zdot m/s, zddot m/s^2).
    """
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s: must be a finite number > 0, got {duration_s!r}")
    z0 = np.asarray(start_m, float)
    dz = np.asarray(end_m, float) - z0
    if type(t_s) is float:  # the setpoint loop's case (50 Hz): the polynomial on one float, not arrays
        u = min(max(t_s / duration_s, 0.0), 1.0)  # NaN stays NaN, as with np.clip
        if u == 1.0:  # the climb is over (most of a flight): the polynomials at 1 are 1, 0 and 0
            return z0 + dz, dz * 0.0, dz * 0.0
    else:
        u = np.clip(np.asarray(t_s, float) / duration_s, 0.0, 1.0)
    u2 = u * u
    u3 = u2 * u
    z = z0 + dz * (10.0 * u3 - 15.0 * u3 * u + 6.0 * u3 * u2)
    zd = dz / duration_s * (30.0 * u2 - 60.0 * u3 + 30.0 * u2 * u2)
    zdd = dz / duration_s**2 * (60.0 * u - 180.0 * u2 + 120.0 * u3)
    return z, zd, zdd
