"""vehicle-sim's reference smoother, batched over vehicles (world ENU).

What a vehicle-sim vehicle's position controller tracks is not the raw setpoint but the output of
its smoother (``vehicle_sim.node.VehicleNode._smooth``, module docstring "Reference generation"),
advanced once per position step. The smoother has one definition,
:func:`vehicle_sim.refsmooth.smooth_rows`, compiled and batched over rows: the node calls it with
its one row in local NED, :class:`BatchSmoother` with every vehicle in world ENU (the law is the
same in either frame: horizontal limits are norms, the vertical speed limits are given per
direction of z, and the yaw law is odd in the yaw error). In short, per vehicle: an external
target (``cmd_age_s`` given) is first moved on by its own velocity and acceleration; the first
stage approaches the command under speed and acceleration limits; the jerk/snap stage
(:func:`vehicle_sim.refsmooth.smooth_flat`, SPEC §3.4) gives the reference the controllers fly
(position to snap); yaw approaches the commanded yaw at a bounded rate.

``tests/formation_mc/test_smoother.py`` checks that a batch of many rows gives, row by row, what
the kernel gives each row alone, and that the node's reference is that kernel's.
"""

from __future__ import annotations

import numpy as np

from vehicle_sim.refsmooth import (
    FLAT_ORDER,
    FLAT_SMOOTHER_OMEGA_RADPS,
    SCRATCH_ROWS,
    flat_smoother_gains,
    smooth_rows,
)


class BatchSmoother:
    """Reference state of ``n`` vehicles (world ENU), advanced by :meth:`step`.

    ``reference``: optional :class:`vehicle_sim.control.reference.Reference`
    whose arrays to write the reference into (then the controllers read it
    directly). Attributes (n, 3) ``pos_enu_m``, ``vel_enu_mps``,
    ``acc_enu_mps2``, ``jerk_enu_mps3``, ``snap_enu_mps4`` and (n,)
    ``yaw_enu_rad``, ``yaw_rate_enu_radps``: the reference the controllers
    track (the jerk/snap stage's output); ``stage1_pos_enu_m``,
    ``stage1_vel_enu_mps``, ``stage1_acc_enu_mps2``: the first stage's.
    """

    def __init__(self, pos_enu_m: np.ndarray, yaw_enu_rad: np.ndarray, reference=None) -> None:
        n = int(np.asarray(pos_enu_m).reshape(-1, 3).shape[0])
        if reference is None:
            self.pos_enu_m = np.zeros((n, 3))
            self.vel_enu_mps = np.zeros((n, 3))
            self.acc_enu_mps2 = np.zeros((n, 3))
            self.jerk_enu_mps3 = np.zeros((n, 3))
            self.snap_enu_mps4 = np.zeros((n, 3))
            self.yaw_enu_rad = np.zeros(n)
            self.yaw_rate_enu_radps = np.zeros(n)
        else:
            self.pos_enu_m, self.vel_enu_mps, self.acc_enu_mps2 = (
                reference.pos_enu_m,
                reference.vel_enu_mps,
                reference.acc_enu_mps2,
            )
            self.jerk_enu_mps3, self.snap_enu_mps4 = reference.jerk_enu_mps3, reference.snap_enu_mps4
            self.yaw_enu_rad, self.yaw_rate_enu_radps = reference.yaw_enu_rad, reference.yaw_rate_enu_radps
        self.stage1_pos_enu_m = np.zeros((n, 3))
        self.stage1_vel_enu_mps = np.zeros((n, 3))
        self.stage1_acc_enu_mps2 = np.zeros((n, 3))
        self._flat = np.zeros((n, FLAT_ORDER, 3))
        self._first_out = np.zeros((n, 3, 3))
        self._flat_gains: dict[float, np.ndarray] = {}
        self._scratch = np.zeros((SCRATCH_ROWS, 3))
        self._pin = np.zeros(3, dtype=np.bool_)
        self._no_age = np.full(n, np.nan)
        self._no_rate = np.full(n, np.nan)
        self._not_shaped = np.zeros(n, dtype=np.bool_)
        self.reset(np.arange(n), np.asarray(pos_enu_m, float).reshape(n, 3), yaw_enu_rad)

    def reset(self, rows: np.ndarray, pos_enu_m: np.ndarray, yaw_enu_rad: np.ndarray) -> None:
        """Reference of ``rows`` at rest at ``pos_enu_m`` (what a disarmed vehicle-sim vehicle holds)."""
        for arr in (self.pos_enu_m, self.stage1_pos_enu_m):
            arr[rows] = pos_enu_m
        for arr in (
            self.vel_enu_mps,
            self.acc_enu_mps2,
            self.jerk_enu_mps3,
            self.snap_enu_mps4,
            self.stage1_vel_enu_mps,
            self.stage1_acc_enu_mps2,
        ):
            arr[rows] = 0.0
        self._flat[rows] = 0.0
        self._flat[rows, 0] = pos_enu_m
        self.yaw_enu_rad[rows] = yaw_enu_rad
        self.yaw_rate_enu_radps[rows] = 0.0

    def step(
        self,
        rows: np.ndarray,
        cmd_pos: np.ndarray,
        cmd_vel: np.ndarray,
        cmd_acc: np.ndarray,
        cmd_yaw: np.ndarray,
        limits: np.ndarray,
        yaw_rate_max_radps: np.ndarray,
        actual_pos: np.ndarray,
        actual_vel: np.ndarray,
        on_ground: np.ndarray,
        dt_s: float,
        cmd_age_s: np.ndarray | None = None,
    ) -> None:
        """Advance the reference of vehicles ``rows`` (int array) by one position step.

        Every other argument is indexed by vehicle (n rows): ``cmd_*`` (n, 3),
        NaN = axis not commanded; ``cmd_yaw`` (n,), NaN = hold; ``limits`` (n, 3):
        horizontal speed, up speed, down speed (m/s, >= 0; ENU: up is +z);
        ``yaw_rate_max_radps`` (n,); ``actual_*`` (n, 3) true state; ``on_ground``
        (n,) bool; ``cmd_age_s`` (n,) the command's age if it is an external target
        (moved on by it), NaN (or None for all) if it is not.
        """
        dt_s = float(dt_s)
        gains = self._flat_gains.get(dt_s)
        if gains is None:
            gains = self._flat_gains[dt_s] = flat_smoother_gains(FLAT_SMOOTHER_OMEGA_RADPS, dt_s)
        smooth_rows(
            np.asarray(rows, dtype=np.int64),
            cmd_pos,
            cmd_vel,
            cmd_acc,
            self._no_age if cmd_age_s is None else cmd_age_s,
            cmd_yaw,
            self._no_rate,
            limits,
            yaw_rate_max_radps,
            actual_pos,
            actual_vel,
            on_ground,
            self._not_shaped,
            dt_s,
            gains,
            self.stage1_pos_enu_m,
            self.stage1_vel_enu_mps,
            self.stage1_acc_enu_mps2,
            self._first_out,
            self._flat,
            self.yaw_enu_rad,
            self.yaw_rate_enu_radps,
            self.pos_enu_m,
            self.vel_enu_mps,
            self.acc_enu_mps2,
            self.jerk_enu_mps3,
            self.snap_enu_mps4,
            self._scratch,
            self._pin,
        )


__all__ = ["BatchSmoother"]
