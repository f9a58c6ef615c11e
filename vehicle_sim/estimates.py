"""The batch's state as its autopilots report it, in MAVLink frames, once per physics step for all vehicles.

Every node's telemetry, failsafe checks and reference smoother read its vehicle's attitude, heading
and local position in the frames MAVLink speaks (SPEC §1: FRD body, NED local frame, heading from
north), the estimate where the batch has an estimator (SPEC §7.1: the true state plus the modelled
error). :class:`EstimateTable` works them out for the whole batch in one compiled pass per step
instead of once per vehicle in Python; a node reads its row.

Columns of :attr:`EstimateTable.angles` (rad, rad/s)::

    roll_frd, pitch_frd, true_yaw_ned, p_frd, q_frd, r_frd, yaw_ned

``yaw_ned`` is the estimated heading (the true one without an estimator), all headings in
(-pi, pi]. Positions (:attr:`EstimateTable.pos_ned_m`, ...) are local NED about each vehicle's
start point (:meth:`vehicle_sim.sim.VehicleBatch.local_ned_state`).
"""

from __future__ import annotations

import math
import weakref

import numpy as np
from numba import njit

from geoframes.frames import euler_from_quat_one, wrap_pi_one
from vehicle_sim.estimator import Estimator
from vehicle_sim.sim import VehicleBatch

ROLL, PITCH, TRUE_YAW, RATE_P, RATE_Q, RATE_R, YAW = range(7)
"""Columns of :attr:`EstimateTable.angles`."""


@njit(cache=True)
def mavlink_angles_kernel(packed: np.ndarray, yaw_err_rad: np.ndarray, out: np.ndarray) -> None:
    """(n, 13) packed batch state (ENU/FLU: pos, vel, quaternion wxyz, body rates) -> (n, 7) ``out``
    (module docstring's columns): ZYX Euler of the FLU body in ENU, then SPEC §1 (roll kept, pitch
    negated, yaw_ned = pi/2 - yaw_enu, rates (p, -q, -r)); ``yaw_err_rad`` (n,) the estimate's
    heading error (empty: none)."""
    with_error = yaw_err_rad.shape[0] > 0
    for i in range(packed.shape[0]):
        roll, pitch, yaw_enu = euler_from_quat_one(packed[i, 6], packed[i, 7], packed[i, 8], packed[i, 9])
        true_yaw = wrap_pi_one(math.pi / 2.0 - yaw_enu)
        out[i, 0] = roll
        out[i, 1] = -pitch
        out[i, 2] = true_yaw
        out[i, 3] = packed[i, 10]
        out[i, 4] = -packed[i, 11]
        out[i, 5] = -packed[i, 12]
        out[i, 6] = wrap_pi_one(true_yaw + yaw_err_rad[i]) if with_error else true_yaw


_NO_ERROR = np.zeros(0)


class EstimateTable:
    """The state of every vehicle of a batch as its autopilot estimates it, kept for the current step.

    :meth:`at` brings it up to date (once per physics step; ``refresh`` after the state was written
    other than by stepping). The arrays are new every step and must not be written.
    """

    def __init__(self, batch: VehicleBatch, estimator: Estimator | None) -> None:
        self.batch = batch
        self.estimator = estimator
        self.step = -1
        self._steps_per_tick = batch.rates.divisors()[1]
        self.angles = np.zeros((batch.n, 7))
        self.rows: list[list[float]] = []
        """:attr:`angles` as Python floats (per-vehicle code reads its row)."""
        self.pos_ned_m = self.vel_ned_mps = self.true_pos_ned_m = self.true_vel_ned_mps = np.zeros((batch.n, 3))

    def at(self, step: int, *, refresh: bool = False) -> EstimateTable:
        """The table of physics step ``step`` (the batch's current one)."""
        if step == self.step and not refresh:
            return self
        batch, est = self.batch, self.estimator
        pos, vel = batch.local_ned_state(refresh=refresh)
        self.true_pos_ned_m, self.true_vel_ned_mps = pos, vel
        yaw_err = _NO_ERROR
        if est is not None:
            tick = step // self._steps_per_tick
            if est.tick != tick:
                est.advance_to(tick, batch.state, batch.params.ground_z_m)
            pos, vel = est.apply(pos, vel)
            yaw_err = est.yaw_err_rad
        self.pos_ned_m, self.vel_ned_mps = pos, vel
        angles = np.empty((batch.n, 7))
        mavlink_angles_kernel(batch.state.packed, yaw_err, angles)
        self.angles = angles
        self.rows = angles.tolist()
        self.step = step
        return self


_TABLES: weakref.WeakKeyDictionary[VehicleBatch, EstimateTable] = weakref.WeakKeyDictionary()


def estimate_table(batch: VehicleBatch, estimator: Estimator | None) -> EstimateTable:
    """The one table of ``batch`` (shared by its nodes; they share its estimator too)."""
    table = _TABLES.get(batch)
    if table is None or table.estimator is not estimator:
        table = _TABLES[batch] = EstimateTable(batch, estimator)
    return table


@njit(cache=True)
def write_references_kernel(
    rows,
    index,
    state_index,
    ref_ned,
    ref_yaw_ned,
    ref_yaw_rate_ned,
    spawn_enu_m,
    with_estimator,
    pos_err_ned_m,
    vel_err_ned_mps,
    yaw_err_rad,
    resting,
    true_pos_ned_m,
    est_pos_ned_m,
    angles,
    pos_enu_m,
    vel_enu_mps,
    acc_enu_mps2,
    jerk_enu_mps3,
    snap_enu_mps4,
    yaw_enu_rad,
    yaw_rate_enu_radps,
    yaw_offset_rad,
    written,
    bad,
) -> None:
    """The smoothers' references (local NED of the estimate; ``ref_ned`` (5, rows, 3) position to snap,
    ``ref_yaw_ned``, ``ref_yaw_rate_ned`` by smoother row) written into the batch's reference arrays
    (world ENU, by batch index), for smoother rows ``rows`` of vehicles ``index``; each vehicle's
    estimation errors, rest flag and state (``pos_err_ned_m`` to ``angles``) are row ``state_index`` of
    theirs (the batch index, or a vehicle's own one-row arrays: :meth:`VehicleNode.finish_step`).

    The controllers fly on the estimate (SPEC §7.1): they see only errors, reference minus state,
    so tracking the reference shifted by minus the estimation error from the true state is
    tracking the reference from the estimate; acceleration, jerk, snap and yaw rate are the same in
    both frames. At rest the estimate stands still: the position is written as truth + (reference
    - estimate), so a reference on the estimate (a vehicle holding on the ground) is the true
    state to the bit and cannot lift it. ``yaw_offset_rad`` (by row) gets the heading error the
    reference was shifted by and ``written`` (by row) is set. A row whose reference is not finite
    anywhere is left unwritten and flagged in ``bad`` (its node holds instead).
    """
    for k in range(rows.shape[0]):
        r, i, e = rows[k], index[k], state_index[k]
        p0, p1, p2 = ref_ned[0, r, 0], ref_ned[0, r, 1], ref_ned[0, r, 2]
        v0, v1, v2 = ref_ned[1, r, 0], ref_ned[1, r, 1], ref_ned[1, r, 2]
        yaw, yaw_rate = ref_yaw_ned[r], ref_yaw_rate_ned[r]
        # The same sum as the per-vehicle check (an overflow to inf counts as non-finite there too).
        total = 0.0 + p0 + p1 + p2
        total = total + (0.0 + v0 + v1 + v2)
        for stage in range(2, 5):
            total = total + (0.0 + ref_ned[stage, r, 0] + ref_ned[stage, r, 1] + ref_ned[stage, r, 2])
        if not math.isfinite(total + yaw + yaw_rate):
            bad[k] = True
            continue
        bad[k] = False
        if with_estimator:
            yaw_offset_rad[r] = yaw_err_rad[e]
            written[r] = True
            if resting[e]:
                p0 = true_pos_ned_m[e, 0] + (p0 - est_pos_ned_m[e, 0])
                p1 = true_pos_ned_m[e, 1] + (p1 - est_pos_ned_m[e, 1])
                p2 = true_pos_ned_m[e, 2] + (p2 - est_pos_ned_m[e, 2])
                yaw = angles[e, TRUE_YAW] + wrap_pi_one(yaw - angles[e, YAW])
            else:
                p0, p1, p2 = p0 - pos_err_ned_m[e, 0], p1 - pos_err_ned_m[e, 1], p2 - pos_err_ned_m[e, 2]
                yaw = yaw - yaw_err_rad[e]
            v0, v1, v2 = v0 - vel_err_ned_mps[e, 0], v1 - vel_err_ned_mps[e, 1], v2 - vel_err_ned_mps[e, 2]
        sp = spawn_enu_m[k]
        pos_enu_m[i, 0], pos_enu_m[i, 1], pos_enu_m[i, 2] = p1 + sp[0], p0 + sp[1], sp[2] - p2
        vel_enu_mps[i, 0], vel_enu_mps[i, 1], vel_enu_mps[i, 2] = v1, v0, -v2
        for dst, stage in ((acc_enu_mps2, 2), (jerk_enu_mps3, 3), (snap_enu_mps4, 4)):
            dst[i, 0], dst[i, 1], dst[i, 2] = ref_ned[stage, r, 1], ref_ned[stage, r, 0], -ref_ned[stage, r, 2]
        yaw_enu_rad[i] = wrap_pi_one(math.pi / 2.0 - yaw)
        yaw_rate_enu_radps[i] = -yaw_rate
