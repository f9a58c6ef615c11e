"""Fly a reference trajectory on a :class:`VehicleBatch` and measure SPEC §6 tracking errors.

Pure: no clock, no I/O. Used by the ``vehicle-sim demo`` command and by the
tracking tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from geoframes.frames import wrap_pi
from vehicle_sim.sim import VehicleBatch


class Trajectory(Protocol):
    """A reference as a function of time (world ENU)."""

    @property
    def duration_s(self) -> float: ...

    @property
    def start_enu_m(self) -> np.ndarray: ...

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class TrackingErrors:
    """Reference minus actual at every physics step (SPEC §6)."""

    pos_err_enu_m: np.ndarray
    """(steps, n, 3) position reference in use minus true position."""
    att_err_rad: np.ndarray
    """(steps, n, 3) attitude setpoint of the position loop minus true roll, pitch, yaw (yaw wrapped)."""

    def rms_pos_m(self) -> np.ndarray:
        """(n, 3) per-vehicle RMS of e_X, e_Y, e_Z."""
        return np.sqrt(np.mean(self.pos_err_enu_m**2, axis=0))

    def rms_att_rad(self) -> np.ndarray:
        """(n, 3) per-vehicle RMS of e_phi, e_theta, e_psi."""
        return np.sqrt(np.mean(self.att_err_rad**2, axis=0))


def fly(
    vb: VehicleBatch, traj: Trajectory, duration_s: float | None = None, yaw_enu_rad: float = 0.0
) -> TrackingErrors:
    """Fly ``traj`` on every vehicle of ``vb`` (offset by each vehicle's start point).

    The reference is updated at the position-loop rate, as a setpoint stream
    would; errors are sampled at every physics step. Blocks for the whole
    flight (pure computation).
    """
    duration = traj.duration_s if duration_s is None else duration_s
    steps = int(round(duration / vb.dt_s))
    offset = vb.state.pos_enu_m.copy() - traj.start_enu_m
    pos_div = int(round(vb.rates.physics_hz / vb.rates.position_hz))
    everyone = np.arange(vb.n)
    pos_err = np.empty((steps, vb.n, 3))
    att_err = np.empty((steps, vb.n, 3))
    for k in range(steps):
        if k % pos_div == 0:
            p, v, a = traj.sample(vb.t_s)
            vb.set_reference(everyone, p + offset, v, a, yaw_enu_rad)
        pos_err[k] = vb.reference.pos_enu_m - vb.state.pos_enu_m
        e = vb.attitude_setpoint_rad - vb.attitude_rad
        e[:, 2] = wrap_pi(e[:, 2])
        att_err[k] = e
        vb.step(1)
    return TrackingErrors(pos_err, att_err)
