"""What the position controller tracks.

A :class:`Reference` is the full setpoint of n vehicles in world ENU:
position, velocity, acceleration, jerk, snap and yaw (SPEC §3: both controllers
take position + velocity + acceleration + yaw; the MAVLink layer fills in what a
``type_mask`` leaves out; the jerk and snap feed the flat attitude references of
SPEC §3.4). Whoever fills it should keep it self-consistent (each the derivative
of the one before, SPEC §5): the vehicle node's reference smoother does
(:func:`vehicle_sim.refsmooth.smooth_flat`), and :mod:`vehicle_sim.trajectories`
has such trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Reference:
    """Setpoint of n vehicles, world ENU (mutable arrays, one row per vehicle)."""

    pos_enu_m: np.ndarray
    """(n, 3) desired position, m."""
    vel_enu_mps: np.ndarray
    """(n, 3) desired velocity, m/s (feed-forward)."""
    acc_enu_mps2: np.ndarray
    """(n, 3) desired acceleration without gravity, m/s^2 (feed-forward)."""
    yaw_enu_rad: np.ndarray
    """(n,) desired yaw, ENU (from east, counter-clockwise), rad."""
    yaw_rate_enu_radps: np.ndarray
    """(n,) desired yaw rate, rad/s. Kept for telemetry (the target echo); the
    controllers take the yaw rate from their command filter on ``yaw_enu_rad``,
    so a yaw-rate setpoint must be integrated into ``yaw_enu_rad`` by the caller."""
    jerk_enu_mps3: np.ndarray | None = None
    """(n, 3) derivative of ``acc_enu_mps2``, m/s^3 (zeros if not given)."""
    snap_enu_mps4: np.ndarray | None = None
    """(n, 3) derivative of ``jerk_enu_mps3``, m/s^4 (zeros if not given)."""

    def __post_init__(self) -> None:
        n = self.pos_enu_m.shape[0]
        if self.jerk_enu_mps3 is None:
            self.jerk_enu_mps3 = np.zeros((n, 3))
        if self.snap_enu_mps4 is None:
            self.snap_enu_mps4 = np.zeros((n, 3))

    @classmethod
    def hold(cls, pos_enu_m: np.ndarray, yaw_enu_rad: np.ndarray | float = 0.0) -> Reference:
        """Stand still at ``pos_enu_m`` (n, 3) with heading ``yaw_enu_rad``."""
        pos = np.array(pos_enu_m, dtype=float).reshape(-1, 3)
        n = pos.shape[0]
        return cls(
            pos,
            np.zeros((n, 3)),
            np.zeros((n, 3)),
            np.broadcast_to(np.asarray(yaw_enu_rad, dtype=float), (n,)).copy(),
            np.zeros(n),
        )

    def copy(self) -> Reference:
        return Reference(
            self.pos_enu_m.copy(),
            self.vel_enu_mps.copy(),
            self.acc_enu_mps2.copy(),
            self.yaw_enu_rad.copy(),
            self.yaw_rate_enu_radps.copy(),
            self.jerk_enu_mps3.copy(),
            self.snap_enu_mps4.copy(),
        )
