"""The compiled per-step kernels of :class:`~vehicle_sim.wind.DrydenWind` (SPEC §4).

Pure: no clock, no I/O. Each vehicle's exact ZOH step of the Dryden filters
(:mod:`vehicle_sim.wind.discretise`) is packed to the 24 coefficients its block
structure leaves non-zero (:func:`_pack`); one compiled loop applies them to
every vehicle and forms the ENU gust, ``p, q, r`` and ``u, v, w`` on the axes
of :mod:`vehicle_sim.wind`. The fused physics step calls :func:`wind_step_one`
per vehicle inside its own kernel.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Packed per-vehicle step coefficients (exact ZOH of the realisation in
# vehicle_sim.wind.filters, exploiting its block structure): columns of the (n, 24) array.
_P_U = 0  # ad_u, bd_u
_P_V = 2  # Ad of the v -> r chain (a11, a21, a22, a31, a32, a33), then Bd (b1, b2, b3)
_P_W = 11  # same for the w -> q chain
_P_P = 20  # ad_p, bd_p
_P_GAIN_R = 22  # r = gain_r (v - x3)
_P_GAIN_Q = 23  # q = gain_q (w - x6)
_N_PACKED = 24


@njit(cache=True, inline="always", _nrt=False)
def wind_step_one(i, state, noise, coef, mean_enu, cos_h, sin_h, rotate, heading_rad, yaw_i, vel, pqr, uvw):
    """:func:`_step_kernel` for vehicle ``i`` only (``yaw_i`` its yaw); the fused step calls it per vehicle."""
    sqrt3 = np.sqrt(3.0)
    c = coef[i]
    x0 = c[_P_U] * state[i, 0] + c[_P_U + 1] * noise[i, 0]
    x7 = c[_P_P] * state[i, 7] + c[_P_P + 1] * noise[i, 3]
    # v -> r chain (states 1..3, noise 1) and w -> q chain (states 4..6, noise 2).
    a = state[i, 1]
    b = state[i, 2]
    d = state[i, 3]
    nv = noise[i, 1]
    x1 = c[_P_V] * a + c[_P_V + 6] * nv
    x2 = c[_P_V + 1] * a + c[_P_V + 2] * b + c[_P_V + 7] * nv
    x3 = c[_P_V + 3] * a + c[_P_V + 4] * b + c[_P_V + 5] * d + c[_P_V + 8] * nv
    a = state[i, 4]
    b = state[i, 5]
    d = state[i, 6]
    nw = noise[i, 2]
    x4 = c[_P_W] * a + c[_P_W + 6] * nw
    x5 = c[_P_W + 1] * a + c[_P_W + 2] * b + c[_P_W + 7] * nw
    x6 = c[_P_W + 3] * a + c[_P_W + 4] * b + c[_P_W + 5] * d + c[_P_W + 8] * nw
    state[i, 0] = x0
    state[i, 1] = x1
    state[i, 2] = x2
    state[i, 3] = x3
    state[i, 4] = x4
    state[i, 5] = x5
    state[i, 6] = x6
    state[i, 7] = x7
    u = x0
    v = sqrt3 * x1 + (1.0 - sqrt3) * x2
    w = sqrt3 * x4 + (1.0 - sqrt3) * x5
    p = x7
    q = c[_P_GAIN_Q] * (w - x6)
    r = c[_P_GAIN_R] * (v - x3)
    uvw[i, 0] = u
    uvw[i, 1] = v
    uvw[i, 2] = w
    vel[i, 0] = mean_enu[0] + cos_h * u - sin_h * v
    vel[i, 1] = mean_enu[1] + sin_h * u + cos_h * v
    vel[i, 2] = mean_enu[2] + w
    if rotate:
        delta = heading_rad - yaw_i
        cd = np.cos(delta)
        sd = np.sin(delta)
        pqr[i, 0] = cd * p - sd * q
        pqr[i, 1] = sd * p + cd * q
    else:
        pqr[i, 0] = p
        pqr[i, 1] = q
    pqr[i, 2] = r


@njit(cache=True, _nrt=False)
def _step_kernel(state, noise, coef, mean_enu, cos_h, sin_h, rotate, heading_rad, yaw_rad, vel, pqr, uvw):
    """One exact filter step for every vehicle, in place on ``state`` (n, 8).

    Outputs at the end of the step: ``uvw`` on the gust axes, ``vel`` = mean +
    gust in ENU (gust axes turned by the downwind heading, cos_h/sin_h),
    ``pqr`` on the gust axes or, with ``rotate``, turned about the vertical by
    ``heading - yaw`` into the near-level body frame.
    """
    for i in range(state.shape[0]):
        wind_step_one(i, state, noise, coef, mean_enu, cos_h, sin_h, rotate, heading_rad, yaw_rad[i], vel, pqr, uvw)


def _pack(ad: np.ndarray, bd: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(k, 24) packed coefficients from dense ``Ad`` (k, 8, 8), ``Bd`` (k, 8, 4), ``C`` (k, 6, 8)."""
    out = np.empty((ad.shape[0], _N_PACKED))
    out[:, _P_U] = ad[:, 0, 0]
    out[:, _P_U + 1] = bd[:, 0, 0]
    for base, s0, j in ((_P_V, 1, 1), (_P_W, 4, 2)):
        out[:, base] = ad[:, s0, s0]
        out[:, base + 1] = ad[:, s0 + 1, s0]
        out[:, base + 2] = ad[:, s0 + 1, s0 + 1]
        out[:, base + 3] = ad[:, s0 + 2, s0]
        out[:, base + 4] = ad[:, s0 + 2, s0 + 1]
        out[:, base + 5] = ad[:, s0 + 2, s0 + 2]
        out[:, base + 6 : base + 9] = bd[:, s0 : s0 + 3, j]
    out[:, _P_P] = ad[:, 7, 7]
    out[:, _P_P + 1] = bd[:, 7, 3]
    out[:, _P_GAIN_R] = -c[:, 5, 3]
    out[:, _P_GAIN_Q] = -c[:, 4, 6]
    return out


@njit(cache=True)
def _airspeed_kernel(vel, mean_enu, out):
    """out[i] = |vel[i] - mean_enu| (speed relative to the mean air mass)."""
    for i in range(vel.shape[0]):
        dx = vel[i, 0] - mean_enu[0]
        dy = vel[i, 1] - mean_enu[1]
        dz = vel[i, 2] - mean_enu[2]
        out[i] = np.sqrt(dx * dx + dy * dy + dz * dz)
