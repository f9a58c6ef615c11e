"""The onboard reference smoother's translational step, compiled (pure; see ``vehicle_sim.node``, "Reference generation").

One position-controller period (``dt_s``) of a vehicle's reference toward a
setpoint, in local NED. It runs for every vehicle at the position rate
(100 Hz), so at hundreds of vehicles per process it is compiled: the same
arithmetic as the NumPy version it replaces, a few microseconds a call.

Per axis (NaN in the command = not commanded):

* position given: desired velocity ``v_ff + sign(e) min(K |e|, sqrt(a_lim |e|))``
  (stops without overshoot under the acceleration limit), never stepping
  past the target when no velocity feed-forward is given;
* velocity only: the commanded velocity, the position kept within
  ``leash_m`` of the true position;
* acceleration only: position and velocity follow the true state;
* none: zero velocity.

The desired velocity is saturated at the speed limits (horizontal norm;
vertical in [-up, +down], NED z down), and the reference velocity changes by
at most ``acc_lim * dt`` per step (horizontal norm, vertical alone), so the
reference is always flyable. While ``hold_xy`` (on the ground) the horizontal
reference stays at the true position.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SMOOTHER_GAIN_PER_S = 1.5
"""K of the position smoother, 1/s."""
YAW_GAIN_PER_S = 2.0
"""Yaw reference gain, 1/s."""
ACCEL_LIMIT_XY_MPS2 = 3.0
"""Largest horizontal acceleration of the reference, m/s^2 (keeps it flyable for every airframe)."""
ACCEL_LIMIT_Z_MPS2 = 2.0
"""Largest vertical acceleration of the reference, m/s^2."""
VELOCITY_LEASH_M = 2.0
"""Velocity-only axes: the integrated position reference stays within this of the true position."""


@njit(cache=True)
def smooth_translation(ref_pos, ref_vel, cmd_pos, cmd_vel, cmd_acc, actual_pos, actual_vel, hold_xy,
                       h_max_mps, up_max_mps, down_max_mps, acc_xy_mps2, acc_z_mps2, gain_per_s, leash_m, dt_s,
                       out_pos, out_vel, out_acc):
    """Write the next reference position/velocity/acceleration (each (3,) NED) into ``out_*``.

    ``ref_pos``/``ref_vel`` are read only (except their horizontal part is
    set to the true position / zero while ``hold_xy``, as the caller's state).
    """
    acc_lim = (acc_xy_mps2, acc_xy_mps2, acc_z_mps2)
    v_des = np.zeros(3)
    for i in range(3):
        pos_given = math.isfinite(cmd_pos[i])
        vel_given = math.isfinite(cmd_vel[i])
        ff_vel = cmd_vel[i] if vel_given else 0.0
        if pos_given:
            e = cmd_pos[i] - ref_pos[i]
            mag = min(gain_per_s * abs(e), math.sqrt(acc_lim[i] * abs(e)))
            v_des[i] = ff_vel + (mag if e > 0.0 else (-mag if e < 0.0 else 0.0))
        elif vel_given:
            v_des[i] = ff_vel
    if hold_xy:
        v_des[0] = 0.0
        v_des[1] = 0.0
        ref_pos[0] = actual_pos[0]
        ref_pos[1] = actual_pos[1]
        ref_vel[0] = 0.0
        ref_vel[1] = 0.0
    hn = math.hypot(v_des[0], v_des[1])
    if hn > h_max_mps and h_max_mps > 0.0:
        v_des[0] *= h_max_mps / hn
        v_des[1] *= h_max_mps / hn
    v_des[2] = min(max(v_des[2], -up_max_mps), down_max_mps)
    dv0 = v_des[0] - ref_vel[0]
    dv1 = v_des[1] - ref_vel[1]
    dv2 = v_des[2] - ref_vel[2]
    dvn = math.hypot(dv0, dv1)
    if dvn > acc_xy_mps2 * dt_s:
        dv0 *= acc_xy_mps2 * dt_s / dvn
        dv1 *= acc_xy_mps2 * dt_s / dvn
    dv2 = min(max(dv2, -acc_z_mps2 * dt_s), acc_z_mps2 * dt_s)
    dv = (dv0, dv1, dv2)
    for i in range(3):
        vel = ref_vel[i] + dv[i]
        new_pos = ref_pos[i] + vel * dt_s
        pos_given = math.isfinite(cmd_pos[i])
        vel_given = math.isfinite(cmd_vel[i])
        acc_given = math.isfinite(cmd_acc[i])
        out_acc[i] = cmd_acc[i] if acc_given else dv[i] / dt_s
        if pos_given and not vel_given:
            target = cmd_pos[i]
            if (target - ref_pos[i]) * (target - new_pos) < 0.0:  # never step past the target
                new_pos = target
                vel = 0.0
        if not pos_given and vel_given:  # keep the integrated reference on a leash around the true position
            new_pos = min(max(new_pos, actual_pos[i] - leash_m), actual_pos[i] + leash_m)
        if not pos_given and not vel_given and acc_given:
            new_pos = actual_pos[i]
            vel = actual_vel[i]
        out_pos[i] = new_pos
        out_vel[i] = vel


def ensure_compiled() -> None:
    """Compile (or load from numba's cache) :func:`smooth_translation` now.

    It first runs on a vehicle's first armed tick; compiling it there stalls the simulator for a
    second or two (a fresh checkout has no cache), long enough for a ground station's take-off
    command to time out. Vehicle nodes call this when they are built, before the loop starts.
    """
    z = np.zeros(3)
    smooth_translation(z.copy(), z.copy(), z, z, z, z, z, False, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.01,
                       np.empty(3), np.empty(3), np.empty(3))
