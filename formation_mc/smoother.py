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

_ACC_LIM = np.array([ACCEL_LIMIT_XY_MPS2, ACCEL_LIMIT_XY_MPS2, ACCEL_LIMIT_Z_MPS2])


@njit(cache=True)
def _wrap1(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, _nrt=False)  # no reference counting (nothing allocates): ~2x faster per vehicle
def _smooth_kernel(
    rows,
    cmd_pos,
    cmd_vel,
    cmd_acc,
    cmd_yaw,
    limits,
    yaw_rate_max,
    actual_pos,
    actual_vel,
    on_ground,
    dt,
    acc_lim,
    gain,
    yaw_gain,
    leash,
    ref_pos,
    ref_vel,
    ref_acc,
    ref_yaw,
    ref_yaw_rate,
    v_des,
):
    """Per-vehicle loop of :meth:`BatchSmoother.step` (arrays indexed by the row numbers in ``rows``);
    ``v_des`` (3,) scratch."""
    for r in rows:
        for ax in range(3):
            pg = math.isfinite(cmd_pos[r, ax])
            vg = math.isfinite(cmd_vel[r, ax])
            ff_vel = cmd_vel[r, ax] if vg else 0.0
            if pg:
                e = cmd_pos[r, ax] - ref_pos[r, ax]
                ae = abs(e)
                approach = math.copysign(min(gain * ae, math.sqrt(acc_lim[ax] * ae)), e) if ae > 0.0 else 0.0
                v_des[ax] = ff_vel + approach
            elif vg:
                v_des[ax] = ff_vel
            else:
                v_des[ax] = 0.0
        if on_ground[r]:
            v_des[0] = 0.0
            v_des[1] = 0.0
            ref_pos[r, 0] = actual_pos[r, 0]
            ref_pos[r, 1] = actual_pos[r, 1]
            ref_vel[r, 0] = 0.0
            ref_vel[r, 1] = 0.0
        # Speed limits: horizontal norm; vertical (ENU up) in [-down, +up].
        hn = math.hypot(v_des[0], v_des[1])
        h_max = limits[r, 0]
        if hn > h_max and h_max > 0.0:
            v_des[0] *= h_max / hn
            v_des[1] *= h_max / hn
        v_des[2] = min(max(v_des[2], -limits[r, 2]), limits[r, 1])
        # Acceleration limit on the reference velocity.
        dv0 = v_des[0] - ref_vel[r, 0]
        dv1 = v_des[1] - ref_vel[r, 1]
        dv2 = v_des[2] - ref_vel[r, 2]
        dvn = math.hypot(dv0, dv1)
        cap = acc_lim[0] * dt
        if dvn > cap:
            dv0 *= cap / dvn
            dv1 *= cap / dvn
        capz = acc_lim[2] * dt
        dv2 = min(max(dv2, -capz), capz)
        dvs = (dv0, dv1, dv2)
        for ax in range(3):
            pg = math.isfinite(cmd_pos[r, ax])
            vg = math.isfinite(cmd_vel[r, ax])
            ag = math.isfinite(cmd_acc[r, ax])
            p_old = ref_pos[r, ax]
            vel = ref_vel[r, ax] + dvs[ax]
            new_pos = p_old + vel * dt
            if pg and not vg:  # never step past a position target given without a velocity
                target = cmd_pos[r, ax]
                if (target - p_old) * (target - new_pos) < 0.0:
                    new_pos = target
                    vel = 0.0
            if not pg and vg:  # keep the integrated reference on a leash around the true position
                new_pos = min(max(new_pos, actual_pos[r, ax] - leash), actual_pos[r, ax] + leash)
            if not pg and not vg and ag:
                new_pos = actual_pos[r, ax]
                vel = actual_vel[r, ax]
            ref_pos[r, ax] = new_pos
            ref_vel[r, ax] = vel
            ref_acc[r, ax] = cmd_acc[r, ax] if ag else dvs[ax] / dt
        # Yaw (ENU; the node works in NED, the same law with the signs flipped).
        yaw = ref_yaw[r]
        e = _wrap1(cmd_yaw[r] - yaw) if math.isfinite(cmd_yaw[r]) else 0.0
        rate = min(max(yaw_gain * e, -yaw_rate_max[r]), yaw_rate_max[r])
        if abs(rate * dt) > abs(e):
            rate = e / dt
        ref_yaw[r] = _wrap1(yaw + rate * dt)
        ref_yaw_rate[r] = rate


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
    ) -> None:
        """Advance the reference of vehicles ``rows`` (int array) by one position step.

        Every other argument is indexed by vehicle (n rows): ``cmd_*`` (n, 3),
        NaN = axis not commanded; ``cmd_yaw`` (n,), NaN = hold; ``limits`` (n, 3):
        horizontal speed, up speed, down speed (m/s, >= 0; ENU: up is +z);
        ``yaw_rate_max_radps`` (n,); ``actual_*`` (n, 3) true state; ``on_ground``
        (n,) bool; ``cmd_age_s`` (n,) the command's age if it is an external target
        (moved on by it), NaN (or None for all) if it is not.
        """
        _smooth_kernel(
            np.asarray(rows, dtype=np.int64),
            cmd_pos,
            cmd_vel,
            cmd_acc,
            cmd_yaw,
            limits,
            yaw_rate_max_radps,
            actual_pos,
            actual_vel,
            on_ground,
            float(dt_s),
            _ACC_LIM,
            SMOOTHER_GAIN_PER_S,
            YAW_GAIN_PER_S,
            VELOCITY_LEASH_M,
            self.pos_enu_m,
            self.vel_enu_mps,
            self.acc_enu_mps2,
            self.yaw_enu_rad,
            self.yaw_rate_enu_radps,
            self._v_des,
        )


__all__ = ["BatchSmoother"]
