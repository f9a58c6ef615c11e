"""vehicle-sim's reference smoother, batched over vehicles (world ENU).

What a vehicle-sim vehicle's position controller tracks is not the raw
setpoint but the output of its smoother (``vehicle_sim.node.VehicleNode._smooth``,
module docstring "Reference generation"), advanced once per position step.
That method is per-vehicle scalar code; :class:`BatchSmoother` restates it
for ``(n, 3)`` arrays so the in-process simulator feeds the controllers the
same reference. Per axis:

* position given: desired velocity ``v_ff + sign(e) min(K |e|, sqrt(a_lim |e|))``,
  ``e = p_cmd - p_ref`` (never stepping past the target unless a velocity is given);
* velocity only: the commanded velocity, the integrated position kept within
  ``VELOCITY_LEASH_M`` of the true position;
* horizontal speed limit (norm) and vertical limits ``[-down, +up]`` (ENU up);
  the reference velocity changes by at most ``ACCEL_LIMIT * dt`` per step;
* acceleration: the commanded one if given, else the velocity change / dt;
* on the ground the horizontal reference stays at the true position;
* yaw: rate ``YAW_GAIN * e`` clipped to the yaw-rate limit, never overshooting.

The constants are vehicle-sim's own (imported, not copied).
``tests/formation_mc/test_smoother.py`` compares a run against the node's
scalar method.
"""

from __future__ import annotations

import numpy as np

from vehicle_sim.node import (
    ACCEL_LIMIT_XY_MPS2,
    ACCEL_LIMIT_Z_MPS2,
    SMOOTHER_GAIN_PER_S,
    VELOCITY_LEASH_M,
    YAW_GAIN_PER_S,
)

_ACC_LIM = np.array([ACCEL_LIMIT_XY_MPS2, ACCEL_LIMIT_XY_MPS2, ACCEL_LIMIT_Z_MPS2])


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class BatchSmoother:
    """Reference state of ``n`` vehicles (world ENU), advanced by :meth:`step`.

    Attributes (n, 3) ``pos_enu_m``, ``vel_enu_mps``, ``acc_enu_mps2`` and (n,)
    ``yaw_enu_rad``, ``yaw_rate_enu_radps``: the reference the controllers track.
    """

    def __init__(self, pos_enu_m: np.ndarray, yaw_enu_rad: np.ndarray) -> None:
        n = len(pos_enu_m)
        self.pos_enu_m = np.array(pos_enu_m, dtype=float).reshape(n, 3)
        self.vel_enu_mps = np.zeros((n, 3))
        self.acc_enu_mps2 = np.zeros((n, 3))
        self.yaw_enu_rad = np.broadcast_to(np.asarray(yaw_enu_rad, float), (n,)).copy()
        self.yaw_rate_enu_radps = np.zeros(n)

    def reset(self, rows: np.ndarray, pos_enu_m: np.ndarray, yaw_enu_rad: np.ndarray) -> None:
        """Reference of ``rows`` at rest at ``pos_enu_m`` (what a disarmed vehicle-sim vehicle holds)."""
        self.pos_enu_m[rows] = pos_enu_m
        self.vel_enu_mps[rows] = 0.0
        self.acc_enu_mps2[rows] = 0.0
        self.yaw_enu_rad[rows] = yaw_enu_rad
        self.yaw_rate_enu_radps[rows] = 0.0

    def step(self, rows: np.ndarray, cmd_pos: np.ndarray, cmd_vel: np.ndarray, cmd_acc: np.ndarray,
             cmd_yaw: np.ndarray, limits: np.ndarray, yaw_rate_max_radps: np.ndarray,
             actual_pos: np.ndarray, actual_vel: np.ndarray, on_ground: np.ndarray, dt_s: float) -> None:
        """Advance the reference of ``rows`` (bool (n,) or index array) by one position step.

        ``cmd_*`` (k, 3) for those rows, NaN = axis not commanded; ``cmd_yaw`` (k,), NaN = hold.
        ``limits`` (k, 3): horizontal speed, up speed, down speed (m/s, >= 0).
        ``yaw_rate_max_radps`` (k,). ``actual_*`` (k, 3) true state; ``on_ground`` (k,) bool.
        """
        p_ref = self.pos_enu_m[rows]
        v_ref = self.vel_enu_mps[rows]
        pos_given = np.isfinite(cmd_pos)
        vel_given = np.isfinite(cmd_vel)
        acc_given = np.isfinite(cmd_acc)
        ff_vel = np.where(vel_given, cmd_vel, 0.0)
        ff_acc = np.where(acc_given, cmd_acc, 0.0)
        err = np.where(pos_given, cmd_pos - p_ref, 0.0)
        abs_err = np.abs(err)
        approach = np.sign(err) * np.minimum(SMOOTHER_GAIN_PER_S * abs_err, np.sqrt(_ACC_LIM * abs_err))
        vel_only = ~pos_given & vel_given
        acc_only = ~pos_given & ~vel_given & acc_given
        v_des = np.where(pos_given, ff_vel + approach, np.where(vel_only, ff_vel, 0.0))
        if on_ground.any():
            g = on_ground
            v_des[g, :2] = 0.0
            p_ref[g, :2] = actual_pos[g, :2]
            v_ref[g, :2] = 0.0
        # Speed limits: horizontal norm; vertical (ENU up) in [-down, +up].
        hn = np.hypot(v_des[:, 0], v_des[:, 1])
        h_max = limits[:, 0]
        over = (hn > h_max) & (h_max > 0.0)
        v_des[over, :2] *= (h_max[over] / hn[over])[:, None]
        v_des[:, 2] = np.clip(v_des[:, 2], -limits[:, 2], limits[:, 1])
        # Acceleration limit on the reference velocity.
        dv = v_des - v_ref
        dvn = np.hypot(dv[:, 0], dv[:, 1])
        cap = ACCEL_LIMIT_XY_MPS2 * dt_s
        big = dvn > cap
        dv[big, :2] *= (cap / dvn[big])[:, None]
        dv[:, 2] = np.clip(dv[:, 2], -ACCEL_LIMIT_Z_MPS2 * dt_s, ACCEL_LIMIT_Z_MPS2 * dt_s)
        vel = v_ref + dv
        new_pos = p_ref + vel * dt_s
        acc = np.where(acc_given, ff_acc, dv / dt_s)
        # Never step past a position target given without a velocity.
        pos_only = pos_given & ~vel_given
        if pos_only.any():
            target = np.where(pos_only, cmd_pos, 0.0)
            past = pos_only & ((target - p_ref) * (target - new_pos) < 0.0)
            new_pos = np.where(past, target, new_pos)
            vel = np.where(past, 0.0, vel)
        if vel_only.any():  # keep the integrated reference on a leash around the true position
            leashed = np.clip(new_pos, actual_pos - VELOCITY_LEASH_M, actual_pos + VELOCITY_LEASH_M)
            new_pos = np.where(vel_only, leashed, new_pos)
        if acc_only.any():
            new_pos = np.where(acc_only, actual_pos, new_pos)
            vel = np.where(acc_only, actual_vel, vel)
        self.pos_enu_m[rows] = new_pos
        self.vel_enu_mps[rows] = vel
        self.acc_enu_mps2[rows] = acc
        # Yaw (ENU; the node works in NED, the same law with the signs flipped).
        yaw = self.yaw_enu_rad[rows]
        e = _wrap(np.where(np.isfinite(cmd_yaw), cmd_yaw, yaw) - yaw)
        rate = np.clip(YAW_GAIN_PER_S * e, -yaw_rate_max_radps, yaw_rate_max_radps)
        rate = np.where(np.abs(rate * dt_s) > np.abs(e), e / dt_s, rate)
        self.yaw_enu_rad[rows] = _wrap(yaw + rate * dt_s)
        self.yaw_rate_enu_radps[rows] = rate


__all__ = ["BatchSmoother"]
