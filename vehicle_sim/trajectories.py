"""Reference trajectories for demos and tests, pure functions of time (world ENU).

Each function returns position, velocity and acceleration that are exact
derivatives of each other, so the reference is flyable and consistent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def quintic(t_s, t0_s: float, duration_s: float, start: float, end: float):
    """Quintic blend from ``start`` to ``end`` over ``[t0, t0 + duration]`` (SPEC §5).

    Zero velocity and acceleration at both ends. Returns ``(x, x_dot, x_ddot)``;
    before the window it holds ``start``, after it ``end``.
    """
    tau = np.clip((np.asarray(t_s, dtype=float) - t0_s) / duration_s, 0.0, 1.0)
    inside = (np.asarray(t_s) > t0_s) & (np.asarray(t_s) < t0_s + duration_s)
    delta = end - start
    x = start + delta * (10.0 * tau**3 - 15.0 * tau**4 + 6.0 * tau**5)
    xd = delta * (30.0 * tau**2 - 60.0 * tau**3 + 30.0 * tau**4) / duration_s * inside
    xdd = delta * (60.0 * tau - 180.0 * tau**2 + 120.0 * tau**3) / duration_s**2 * inside
    return x, xd, xdd


@dataclass(frozen=True)
class ClimbThenCircle:
    """The tracking demo's reference (``vehicle-sim demo``): quintic climb, then a horizontal circle.

    From rest at ``(cx + radius, cy, 0)`` the vehicle climbs to ``altitude_m``
    in ``climb_s``, then flies a circle of ``radius_m`` about ``(cx, cy)``
    counter-clockwise at ``speed_mps`` for ``circle_s``. The angular speed
    ramps up with a quintic over ``ramp_s`` so the acceleration has no step.
    """

    altitude_m: float = 5.0
    climb_s: float = 5.0
    radius_m: float = 2.0
    speed_mps: float = 0.5
    circle_s: float = 20.0
    ramp_s: float = 2.0
    centre_x_m: float = 0.0
    centre_y_m: float = 0.0

    @property
    def duration_s(self) -> float:
        return self.climb_s + self.circle_s

    @property
    def start_enu_m(self) -> np.ndarray:
        return np.array([self.centre_x_m + self.radius_m, self.centre_y_m, 0.0])

    def sample(self, t_s: float):
        """Reference at time ``t_s``: ``(pos_enu_m, vel_enu_mps, acc_enu_mps2)``, each (3,)."""
        z, zd, zdd = quintic(t_s, 0.0, self.climb_s, 0.0, self.altitude_m)
        # Angle theta(t): angular rate omega ramps 0 -> w over ramp_s by a quintic,
        # so theta is its integral; theta_dot = omega, theta_ddot = omega_dot.
        w = self.speed_mps / self.radius_m
        tc = max(0.0, t_s - self.climb_s)
        if tc < self.ramp_s:
            tau = tc / self.ramp_s
            # omega = w s(tau), s = 10 tau^3 - 15 tau^4 + 6 tau^5
            s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
            s_dot = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.ramp_s
            s_int = self.ramp_s * (2.5 * tau**4 - 3 * tau**5 + tau**6)
            theta, theta_d, theta_dd = w * s_int, w * s, w * s_dot
        else:
            theta = w * (0.5 * self.ramp_s + (tc - self.ramp_s))
            theta_d, theta_dd = w, 0.0
        r = self.radius_m
        c, s_ = np.cos(theta), np.sin(theta)
        pos = np.array([self.centre_x_m + r * c, self.centre_y_m + r * s_, z])
        vel = np.array([-r * s_ * theta_d, r * c * theta_d, zd])
        acc = np.array(
            [
                -r * c * theta_d**2 - r * s_ * theta_dd,
                -r * s_ * theta_d**2 + r * c * theta_dd,
                zdd,
            ]
        )
        return pos, vel, acc
