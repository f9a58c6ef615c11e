"""Mean wind plus Dryden turbulence, MIL-F-8785C low-altitude model (SPEC §4).

Pure numerical core: no clock, no I/O. One :class:`DrydenWind` steps the gusts
of ``n`` vehicles at once (batch-first, leading vehicle axis); each vehicle has
its own independent turbulence realisation, its own altitude and airspeed.

Model (SPEC §4, thesis §5 / ref. [79])
-------------------------------------
Altitude ``h`` in feet, clipped to ``10 <= h <= 1000``::

    L_w = h,   L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,   sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    W20 = 15 / 30 / 45 kt  (light / moderate / severe)

Shaping filters (``V`` airspeed, ``b`` rotor tip-to-tip span)::

    H_u = sigma_u sqrt(2 L_u/(pi V)) / (1 + (L_u/V) s)
    H_v = sigma_v sqrt(L_v/(pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2
    H_w = same form as H_v with sigma_w, L_w
    H_p = sigma_w sqrt(0.8/V) (pi/(4b))^(1/6) / (L_w^(1/3) (1 + (4b/(pi V)) s))
    H_q = +(s/V) / (1 + (4b/(pi V)) s) H_w
    H_r = -(s/V) / (1 + (3b/(pi V)) s) H_v

Every formula is dimensionally consistent, so everything here is evaluated in
SI (lengths in m, speeds in m/s); only the altitude clip and the L/sigma laws
use feet. ``|H(j w)|^2`` is the one-sided Dryden PSD in rad/s
(``integral_0^inf |H|^2 dw = sigma^2``), so the filters are driven by unit white
noise of two-sided PSD ``pi``: independent discrete samples of variance
``pi / dt`` held over each step (zero-order hold). ``u``, ``v``, ``w`` and
``p`` have their own noise; ``q`` is driven by the ``w`` filter's output and
``r`` by the ``v`` filter's output, as the model prescribes.

Axes and signs
--------------
Gust axes (subscript g): ``x_g`` horizontal along the mean wind, pointing
downwind (east when there is no mean wind); ``z_g`` up (ENU up; so ``w > 0``
is an updraft, unlike the FRD "w positive down" of MIL-F-8785C); ``y_g =
z_g x x_g`` horizontal, to the left of downwind. ``u, v, w`` are the gust
velocity components on these axes; ``vel_enu_mps`` is the mean wind plus the
gust rotated to ENU.

``p, q, r`` are the angular velocity of the air (the rigid rotation whose
velocity field matches the gust gradients along the axes), in the sense used
by ``M_aero = -C_M (omega - omega_gust)`` (SPEC §4): ``p = dw/dy_g``,
``q = -dw/dx_g``, ``r = +dv/dx_g`` (FLU-like axes, ``w`` up, ``v`` left).
With Taylor's frozen turbulence blown past a hovering vehicle by the mean
wind, ``d/dx_g = -(1/V) d/dt``; hence ``q = +(s/V)(...) w`` and
``r = -(s/V)(...) v``, which are the upper signs of SPEC §4's ``±`` / ``∓``.
The rates are returned in the vehicle's body FLU frame under a near-level
approximation: rotated about the vertical by ``heading(x_g) - yaw`` when the
caller passes ``yaw_enu_rad``, otherwise in the gust axes as they are (i.e.
as if the vehicle faced downwind).

Airspeed and its hover floor
----------------------------
``V`` is the vehicle's speed relative to the *mean* air mass,
``|vel_enu - mean_wind_enu|`` (see :meth:`DrydenWind.airspeed_mps`), not
including the gusts (they would make ``V`` chatter and the filters retune
constantly). A vehicle hovering in a mean wind therefore sees ``V`` = the
mean wind speed: the frozen field is blown past it. With no mean wind and no
motion ``V -> 0`` and the time constants ``L/V`` would grow without bound
(the frozen field would stand still), so ``V`` is floored at
``WindConfig.airspeed_floor_mps`` (default 1 m/s). At the floor the slowest
time constant is ``L_u / 1 m/s`` (23 s at 5 m altitude, ~300 s at 1000 ft):
gusts still evolve, on the time scale real low-altitude eddies take to pass
or decay, and the variances (which do not depend on ``V`` for u, v, w, p) are
unchanged.

Discretisation and retuning
---------------------------
Each vehicle's continuous filter (8 states: 1 for u, 2+1 for v and r, 2+1 for
w and q, 1 for p) is discretised exactly for zero-order-held noise (``expm``
of the augmented ``[[A, B], [0, 0]] dt``, block by block, batched). ``L`` and
``V`` change with altitude and airspeed, so the discretisations are cached on
a logarithmic grid: altitude 10..1000 ft and airspeed floor..200 m/s, in
relative steps of ``grid_step`` (default 3 %), per rotor span. Every
``retune_period_s`` (default 0.05 s, and on the first step) each vehicle's
(clipped) altitude and (floored) airspeed are snapped to the nearest grid
point, and vehicles whose grid cell changed pick up that cell's matrices from
the cache (discretising the cell once if it is new). The filters are thus
tuned to within 1.5 % of the true altitude and airspeed: time scales at most
1.5 % off, variances of u, v, w, p much less (they depend on h weakly and on
V not at all); a change takes effect at most 0.05 s late, short against
every filter time constant that matters. A vehicle whose airspeed chatters
across a cell boundary costs a gather, not a discretisation, and the result
does not depend on the order in which cells were visited. The realisation is
a cascade of first-order lags whose states are in gust units, so a switch of
cell leaves the gusts continuous.

Per step the cost is fixed and small: one noise draw for all vehicles and
one compiled (numba) loop that applies each vehicle's exact ZOH step,
packed to the ~40 non-zero coefficients of its block structure, and forms
the ENU gust, ``p, q, r`` and ``u, v, w``. No Python loop over vehicles; see
``bench/wind.py`` for figures.

The filter states start from their stationary distribution (discrete
Lyapunov equation) for the altitude and airspeed of the first step, so the
gusts are statistically stationary from the start; no warm-up is needed.
All randomness comes from the ``Generator`` passed in: the same seed gives
the same sequence. ZOH-held noise makes the sampled variance differ from
the continuous one; at 500 Hz the difference is below 0.01 % for u, v, w and
below 1 % for p, q, r even for a 0.1 m span at 20 m/s (tested).

:class:`FrozenDrydenField` is the opt-in mission-wide alternative SPEC §4
calls more faithful for close formations: one frozen ``u, v, w`` field
advected by the mean wind and sampled at each vehicle's position (see its
docstring). :class:`DrydenWind` (independent gusts per vehicle) stays the default.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numba import njit

FT_TO_M = 0.3048
KT_TO_MPS = 1852.0 / 3600.0
ALT_MIN_FT = 10.0  # SPEC §4: low-altitude model valid for 10 <= h <= 1000 ft
ALT_MAX_FT = 1000.0
DEFAULT_GRID_STEP = 0.03
DEFAULT_RETUNE_PERIOD_S = 0.05
AIRSPEED_GRID_MAX_MPS = 200.0  # airspeeds above are treated as this (quadrotors never get there)
_CACHE_MAX_CELLS = 4096

_SQRT3 = float(np.sqrt(3.0))
_N_STATES = 8
_N_NOISE = 4
_N_OUT = 6  # u, v, w, p, q, r (gust axes)


class TurbulenceIntensity(Enum):
    """Turbulence severity; selects W20, the wind speed at 20 ft (SPEC §4)."""

    NONE = "none"
    LIGHT = "light"
    MODERATE = "moderate"
    SEVERE = "severe"


_W20_KT = {
    TurbulenceIntensity.NONE: 0.0,
    TurbulenceIntensity.LIGHT: 15.0,
    TurbulenceIntensity.MODERATE: 30.0,
    TurbulenceIntensity.SEVERE: 45.0,
}


def w20_mps(intensity: TurbulenceIntensity) -> float:
    """Wind speed at 20 ft for this intensity, m/s (SPEC §4: 15 / 30 / 45 kt)."""
    return _W20_KT[intensity] * KT_TO_MPS


@dataclass(frozen=True)
class WindConfig:
    """Wind for a whole simulation (all vehicles)."""

    intensity: TurbulenceIntensity = TurbulenceIntensity.NONE
    """Dryden turbulence intensity; NONE leaves only the mean wind."""
    mean_speed_mps: float = 0.0
    """Mean (steady, horizontal) wind speed, m/s, >= 0."""
    mean_from_deg: float = 0.0
    """Direction the mean wind blows FROM, degrees clockwise from true north
    (meteorological convention: 0 = northerly wind, blowing towards south)."""
    airspeed_floor_mps: float = 1.0
    """Lower bound on the airspeed V used in the Dryden filters, m/s, > 0
    (keeps the time constants L/V finite for a vehicle hovering in still air)."""

    def __post_init__(self) -> None:
        if not isinstance(self.intensity, TurbulenceIntensity):
            raise ValueError(
                f"WindConfig.intensity: expected a TurbulenceIntensity, got {self.intensity!r}"
            )
        if not np.isfinite(self.mean_speed_mps) or self.mean_speed_mps < 0.0:
            raise ValueError(
                f"WindConfig.mean_speed_mps: must be finite and >= 0, got {self.mean_speed_mps!r}"
            )
        if not np.isfinite(self.mean_from_deg):
            raise ValueError(f"WindConfig.mean_from_deg: must be finite, got {self.mean_from_deg!r}")
        if not np.isfinite(self.airspeed_floor_mps) or self.airspeed_floor_mps <= 0.0:
            raise ValueError(
                "WindConfig.airspeed_floor_mps: must be finite and > 0, "
                f"got {self.airspeed_floor_mps!r}"
            )

    @property
    def mean_wind_enu_mps(self) -> np.ndarray:
        """(3,) mean wind velocity in world ENU, m/s (where the air goes)."""
        return mean_wind_enu_mps(self.mean_speed_mps, self.mean_from_deg)


def mean_wind_enu_mps(speed_mps: float, from_deg: float) -> np.ndarray:
    """(3,) ENU wind velocity for a wind of ``speed_mps`` blowing FROM ``from_deg``.

    ``from_deg`` is clockwise from north; the air moves towards ``from_deg + 180``,
    whose ENU unit vector is ``(sin, cos, 0)`` of that bearing.
    """
    from_rad = np.deg2rad(from_deg)
    return np.array([-speed_mps * np.sin(from_rad), -speed_mps * np.cos(from_rad), 0.0])


@dataclass(frozen=True)
class DrydenScales:
    """MIL-F-8785C low-altitude scale lengths and intensities, arrays (n,)."""

    alt_ft: np.ndarray
    """Altitude used by the model, ft, clipped to [10, 1000]."""
    length_u_m: np.ndarray
    length_v_m: np.ndarray
    length_w_m: np.ndarray
    sigma_u_mps: np.ndarray
    sigma_v_mps: np.ndarray
    sigma_w_mps: np.ndarray


def dryden_scales(alt_m: np.ndarray | float, intensity: TurbulenceIntensity) -> DrydenScales:
    """Scale lengths and RMS intensities at altitudes ``alt_m`` (m above ground), SPEC §4."""
    h_ft = np.clip(np.asarray(alt_m, dtype=float) / FT_TO_M, ALT_MIN_FT, ALT_MAX_FT)
    return _scales_from_ft(h_ft, intensity)


def _scales_from_ft(h_ft: np.ndarray, intensity: TurbulenceIntensity) -> DrydenScales:
    base = 0.177 + 0.000823 * h_ft
    length_uv_m = h_ft / base**1.2 * FT_TO_M  # SPEC §4: L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = np.full_like(h_ft, 0.1 * w20_mps(intensity))  # SPEC §4: sigma_w = 0.1 W20
    sigma_uv = sigma_w / base**0.4  # SPEC §4: sigma_u = sigma_v = sigma_w / (...)^0.4
    return DrydenScales(
        alt_ft=h_ft,
        length_u_m=length_uv_m,
        length_v_m=length_uv_m.copy(),
        length_w_m=h_ft * FT_TO_M,  # SPEC §4: L_w = h
        sigma_u_mps=sigma_uv,
        sigma_v_mps=sigma_uv.copy(),
        sigma_w_mps=sigma_w,
    )


def dryden_state_space(
    alt_m: np.ndarray,
    airspeed_mps: np.ndarray,
    intensity: TurbulenceIntensity,
    rotor_span_m: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous state-space ``x' = A x + B n``, ``y = C x`` of the SPEC §4 filters.

    ``alt_m`` (n,) m (clipped to 10..1000 ft inside), ``airspeed_mps`` (n,) m/s,
    used as given (no floor here, must be > 0), ``rotor_span_m`` scalar or (n,)
    m. Returns ``A`` (n, 8, 8), ``B``
    (n, 8, 4) for noise inputs ``(n_u, n_v, n_w, n_p)``, ``C`` (n, 6, 8) for
    outputs ``(u, v, w, p, q, r)`` in gust axes (m/s, rad/s). No feedthrough.
    """
    h_ft = np.clip(np.asarray(alt_m, dtype=float) / FT_TO_M, ALT_MIN_FT, ALT_MAX_FT)
    return _state_space_ft(h_ft, np.asarray(airspeed_mps, dtype=float), intensity, rotor_span_m)


def _state_space_ft(
    h_ft: np.ndarray, v_mps: np.ndarray, intensity: TurbulenceIntensity, span_m: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    sc = _scales_from_ft(h_ft, intensity)
    n = h_ft.shape[0]
    # Time constants, s, and gains (SPEC §4 filters).
    tau_u = sc.length_u_m / v_mps
    tau_v = sc.length_v_m / v_mps
    tau_w = sc.length_w_m / v_mps
    tau_pq = 4.0 * span_m / (np.pi * v_mps)
    tau_r = 3.0 * span_m / (np.pi * v_mps)
    k_u = sc.sigma_u_mps * np.sqrt(2.0 * sc.length_u_m / (np.pi * v_mps))
    k_v = sc.sigma_v_mps * np.sqrt(sc.length_v_m / (np.pi * v_mps))
    k_w = sc.sigma_w_mps * np.sqrt(sc.length_w_m / (np.pi * v_mps))
    k_p = (
        sc.sigma_w_mps
        * np.sqrt(0.8 / v_mps)
        * (np.pi / (4.0 * span_m)) ** (1.0 / 6.0)
        / sc.length_w_m ** (1.0 / 3.0)
    )

    a = np.zeros((n, _N_STATES, _N_STATES))
    b = np.zeros((n, _N_STATES, _N_NOISE))
    c = np.zeros((n, _N_OUT, _N_STATES))

    # State 0, u: tau_u x0' = -x0 + k_u n_u;  u = x0.
    a[:, 0, 0] = -1.0 / tau_u
    b[:, 0, 0] = k_u / tau_u
    c[:, 0, 0] = 1.0

    # H_v = k (1 + sqrt3 tau s)/(1 + tau s)^2 = k [sqrt3/(1+tau s) + (1-sqrt3)/(1+tau s)^2]:
    # tau x1' = -x1 + k n,  tau x2' = -x2 + x1,  v = sqrt3 x1 + (1 - sqrt3) x2.
    # r = -(s/V)/(1 + tau_r s) v:  tau_r x3' = -x3 + v,  r = -(v - x3)/(V tau_r).
    # Same for w (states 4, 5) and q (state 6) with the + sign.
    for i0, tau, k, tau_d, sign, i_noise, i_vel, i_rate in (
        (1, tau_v, k_v, tau_r, -1.0, 1, 1, 5),
        (4, tau_w, k_w, tau_pq, +1.0, 2, 2, 4),
    ):
        i1, i2 = i0 + 1, i0 + 2
        a[:, i0, i0] = -1.0 / tau
        b[:, i0, i_noise] = k / tau
        a[:, i1, i0] = 1.0 / tau
        a[:, i1, i1] = -1.0 / tau
        a[:, i2, i0] = _SQRT3 / tau_d
        a[:, i2, i1] = (1.0 - _SQRT3) / tau_d
        a[:, i2, i2] = -1.0 / tau_d
        c[:, i_vel, i0] = _SQRT3
        c[:, i_vel, i1] = 1.0 - _SQRT3
        gain = sign / (v_mps * tau_d)
        c[:, i_rate, i0] = gain * _SQRT3
        c[:, i_rate, i1] = gain * (1.0 - _SQRT3)
        c[:, i_rate, i2] = -gain

    # State 7, p: tau_pq x7' = -x7 + k_p n_p;  p = x7.
    a[:, 7, 7] = -1.0 / tau_pq
    b[:, 7, 3] = k_p / tau_pq
    c[:, 3, 7] = 1.0
    return a, b, c


def expm_batched(m: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack (k, d, d): scaling and squaring with a Taylor series.

    The matrices are scaled to a 1-norm <= 0.5 and the series is cut where the
    truncation bound ``norm^(q+1)/(q+1)!`` falls below 1e-17; accurate to
    rounding for the well-conditioned matrices of this module.
    """
    k, d, _ = m.shape
    if k == 0:
        return m.copy()
    norm = float(np.max(np.sum(np.abs(m), axis=-2)))
    squarings = int(np.ceil(np.log2(norm / 0.5))) if norm > 0.5 else 0
    x = m / 2.0**squarings
    scaled_norm = norm / 2.0**squarings
    order, bound = 1, scaled_norm
    while bound > 1e-17 and order < 30:
        order += 1
        bound *= scaled_norm / order
    eye = np.broadcast_to(np.eye(d), m.shape)
    t = eye + x / order
    for j in range(order - 1, 0, -1):
        t = eye + (x @ t) / j
    for _ in range(squarings):
        t = t @ t
    return t


# Block layout of the filter: (states, noise input) of each independent sub-filter.
_LAG_BLOCKS = ((0, 0), (7, 3))  # u and p: one first-order lag each
_CHAIN_BLOCKS = (((1, 2, 3), 1), ((4, 5, 6), 2))  # v -> r and w -> q: three states each


def zoh_discretise(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of stacks ``A`` (k, d, d), ``B`` (k, d, m).

    ``Ad = e^(A dt)``, ``Bd = integral_0^dt e^(A t) dt B``, from the exponential
    of the augmented matrix ``[[A, B], [0, 0]] dt``.
    """
    k, d, _ = a.shape
    m_in = b.shape[2]
    aug = np.zeros((k, d + m_in, d + m_in))
    aug[:, :d, :d] = a * dt_s
    aug[:, :d, d:] = b * dt_s
    e = expm_batched(aug)
    return e[:, :d, :d], e[:, :d, d:]


def _zoh_dryden(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`zoh_discretise` for the block-diagonal Dryden filter, block by block (cheaper)."""
    k = a.shape[0]
    ad = np.zeros_like(a)
    bd = np.zeros_like(b)
    for i, j in _LAG_BLOCKS:  # exact: x' = a x + b n -> e^(a dt), (e^(a dt) - 1) b / a
        decay = a[:, i, i] * dt_s
        ad[:, i, i] = np.exp(decay)
        bd[:, i, j] = np.expm1(decay) / a[:, i, i] * b[:, i, j]
    aug = np.zeros((len(_CHAIN_BLOCKS), k, 4, 4))
    for blk, (states, j) in enumerate(_CHAIN_BLOCKS):
        sl = slice(states[0], states[-1] + 1)
        aug[blk, :, :3, :3] = a[:, sl, sl] * dt_s
        aug[blk, :, :3, 3] = b[:, sl, j] * dt_s
    e = expm_batched(aug.reshape(-1, 4, 4)).reshape(aug.shape)
    for blk, (states, j) in enumerate(_CHAIN_BLOCKS):
        sl = slice(states[0], states[-1] + 1)
        ad[:, sl, sl] = e[blk, :, :3, :3]
        bd[:, sl, j] = e[blk, :, :3, 3]
    return ad, bd


def stationary_covariance(ad: np.ndarray, qd: np.ndarray, max_iter: int = 64) -> np.ndarray:
    """Solve ``P = Ad P Ad^T + Qd`` for stacks (k, d, d) by Smith's doubling."""
    p = qd.copy()
    a = ad.copy()
    for _ in range(max_iter):
        p = p + a @ p @ np.swapaxes(a, -1, -2)
        a = a @ a
        if float(np.max(np.abs(a), initial=0.0)) < 1e-14:
            break
    return 0.5 * (p + np.swapaxes(p, -1, -2))


# Packed per-vehicle step coefficients (exact ZOH of the realisation in
# _state_space_ft, exploiting its block structure): columns of the (n, 24) array.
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


@dataclass
class WindSample:
    """Wind at each vehicle for one physics step."""

    vel_enu_mps: np.ndarray
    """(n, 3) mean wind + gust velocity, world ENU, m/s."""
    omega_gust_flu_radps: np.ndarray
    """(n, 3) air angular velocity (p, q, r), body FLU under the near-level
    approximation (see module docstring), rad/s."""
    gust_uvw_mps: np.ndarray
    """(n, 3) gust velocity on the gust axes (downwind, left, up), m/s."""


class DrydenWind:
    """Mean wind plus per-vehicle Dryden gusts for ``n`` vehicles (SPEC §4).

    ``dt_s`` is the step the gusts advance by on every :meth:`step` call (the
    physics step). ``rng`` is the only source of randomness (drawn from on
    every step; the first step also draws the stationary initial state).
    ``rotor_span_m`` is the rotor tip-to-tip span ``b`` (scalar, or (n,) per
    vehicle). ``grid_step`` is the relative spacing of the altitude and
    airspeed grids the filter discretisations are cached on (values are
    snapped to the nearest grid point: at most half a step off);
    ``retune_period_s`` is how often the altitude and airspeed passed to
    :meth:`step` are read to pick each vehicle's grid point (also on the first step).
    """

    def __init__(
        self,
        config: WindConfig,
        n: int,
        dt_s: float,
        rng: np.random.Generator,
        rotor_span_m: float | np.ndarray,
        *,
        grid_step: float = DEFAULT_GRID_STEP,
        retune_period_s: float = DEFAULT_RETUNE_PERIOD_S,
    ) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"DrydenWind: n must be a positive integer, got {n!r}")
        if not np.isfinite(dt_s) or dt_s <= 0.0:
            raise ValueError(f"DrydenWind: dt_s must be finite and > 0, got {dt_s!r}")
        span = np.broadcast_to(np.asarray(rotor_span_m, dtype=float), (int(n),)).copy()
        if not np.all(np.isfinite(span)) or np.any(span <= 0.0):
            raise ValueError(f"DrydenWind: rotor_span_m must be finite and > 0, got {rotor_span_m!r}")
        if not np.isfinite(grid_step) or not 0.001 <= grid_step <= 0.5:
            raise ValueError(f"DrydenWind: grid_step must be in [0.001, 0.5], got {grid_step!r}")
        if not np.isfinite(retune_period_s) or retune_period_s < 0.0:
            raise ValueError(
                f"DrydenWind: retune_period_s must be finite and >= 0, got {retune_period_s!r}"
            )
        self._n = int(n)
        self._dt_s = float(dt_s)
        self._rng = rng
        self._spans_m, self._span_id = np.unique(span, return_inverse=True)
        self._span_id = self._span_id.astype(np.int64)
        self._log_step = float(np.log1p(grid_step))
        self._n_alt = int(np.ceil(np.log(ALT_MAX_FT / ALT_MIN_FT) / self._log_step)) + 1
        self._check_every = max(1, int(round(retune_period_s / dt_s)))
        self._steps_to_check = 0
        self._noise_scale = float(np.sqrt(np.pi / dt_s))  # SPEC §4: samples of variance pi/dt
        self._state = np.zeros((self._n, _N_STATES))
        self._no_yaw = np.zeros(self._n)
        # Per vehicle, the packed exact-ZOH step coefficients (noise scale included).
        self._coef = np.zeros((self._n, _N_PACKED))
        self._keys = np.full(self._n, -1, dtype=np.int64)  # grid cell each vehicle is tuned for
        self._cache_keys = np.empty(0, dtype=np.int64)  # sorted grid-cell keys
        self._cache_slots = np.empty(0, dtype=np.int64)  # their rows in the store
        self._cache_store = np.empty((64, _N_PACKED))
        self._retunes = 0
        self._cells_computed = 0
        self._needs_stationary_start = False
        self._config = config
        self._apply_config(config, initialise=True)

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        return self._n

    @property
    def dt_s(self) -> float:
        return self._dt_s

    @property
    def config(self) -> WindConfig:
        return self._config

    @property
    def mean_wind_enu_mps(self) -> np.ndarray:
        """(3,) mean wind, world ENU, m/s (a copy)."""
        return self._mean_enu.copy()

    @property
    def gust_heading_enu_rad(self) -> float:
        """ENU heading (from east, counter-clockwise) of the gust ``x_g`` axis (downwind)."""
        return self._gust_heading_rad

    @property
    def tuned_alt_ft(self) -> np.ndarray:
        """(n,) altitude grid point, ft, each vehicle's filter is currently discretised for."""
        return self._cell_values(self._keys)[0]

    @property
    def tuned_airspeed_mps(self) -> np.ndarray:
        """(n,) airspeed grid point, m/s, each vehicle's filter is currently discretised for."""
        return self._cell_values(self._keys)[1]

    @property
    def retune_count(self) -> int:
        """Number of times a vehicle switched to another grid cell (diagnostics, benches)."""
        return self._retunes

    @property
    def cells_computed(self) -> int:
        """Number of grid cells discretised so far (the rest came from the cache)."""
        return self._cells_computed

    # ------------------------------------------------------------------ API
    def airspeed_mps(self, vel_enu_mps: np.ndarray) -> np.ndarray:
        """(n,) speed relative to the mean air mass, ``|vel - mean wind|``, m/s.

        This is the ``V`` the Dryden filters expect (gusts excluded).
        """
        vel = np.asarray(vel_enu_mps, dtype=float)
        if vel.ndim != 2 or vel.shape[1] != 3:
            raise ValueError(f"DrydenWind.airspeed_mps: expected (n, 3) velocities, got shape {vel.shape}")
        out = np.empty(vel.shape[0])
        _airspeed_kernel(vel, self._mean_enu, out)
        return out

    def reconfigure(self, config: WindConfig) -> None:
        """Change mean wind and/or intensity live (e.g. from a parameter write).

        Takes effect on the next :meth:`step`. Gust states are kept (they relax
        to the new intensity within a time constant); turning turbulence on
        from NONE starts from the stationary distribution.
        """
        was_off = self._config.intensity is TurbulenceIntensity.NONE
        self._config = config
        self._apply_config(config, initialise=was_off)

    def step(
        self,
        alt_m: np.ndarray,
        airspeed_mps: np.ndarray,
        yaw_enu_rad: np.ndarray | None = None,
    ) -> WindSample:
        """Advance the gusts by ``dt_s`` and return the wind at the end of the step.

        ``alt_m`` (n,) height above ground, m; ``airspeed_mps`` (n,) speed
        relative to the mean wind, m/s (floored internally); both are read
        only every ``retune_period_s`` (and on the first step) to decide on
        retuning; raises ValueError if they are not finite then.
        ``yaw_enu_rad`` (n,) optional body yaw (ENU, from east,
        counter-clockwise) to turn the rotational gusts into the (near-level)
        body frame; without it they are returned on the gust axes.
        The returned arrays are fresh (not shared with the next step).
        """
        if self._off:
            return WindSample(
                vel_enu_mps=np.broadcast_to(self._mean_enu, (self._n, 3)).copy(),
                omega_gust_flu_radps=np.zeros((self._n, 3)),
                gust_uvw_mps=np.zeros((self._n, 3)),
            )
        self._steps_to_check -= 1
        if self._steps_to_check <= 0:
            self._steps_to_check = self._check_every
            self._check_retune(alt_m, airspeed_mps)

        noise = self._rng.standard_normal((self._n, _N_NOISE))
        vel = np.empty((self._n, 3))
        pqr = np.empty((self._n, 3))
        uvw = np.empty((self._n, 3))
        if yaw_enu_rad is None:
            yaw = self._no_yaw
        elif (
            isinstance(yaw_enu_rad, np.ndarray)
            and yaw_enu_rad.shape == (self._n,)
            and yaw_enu_rad.dtype == np.float64
        ):
            yaw = yaw_enu_rad
        else:
            yaw = np.broadcast_to(np.asarray(yaw_enu_rad, dtype=float), (self._n,))
        _step_kernel(
            self._state, noise, self._coef, self._mean_enu, self._cos_h, self._sin_h,
            yaw_enu_rad is not None, self._gust_heading_rad, yaw, vel, pqr, uvw,
        )
        return WindSample(vel_enu_mps=vel, omega_gust_flu_radps=pqr, gust_uvw_mps=uvw)

    # ------------------------------------------------------------------ fused stepping
    @property
    def turbulent(self) -> bool:
        """True when the gust filters run (intensity not NONE); else the wind is the mean wind alone."""
        return not self._off

    def retune_due(self) -> bool:
        """Whether the next step reads altitude and airspeed (a retune check, see :meth:`begin_steps`)."""
        return not self._off and self._steps_to_check <= 1

    def begin_steps(
        self, max_steps: int, alt_m: np.ndarray | None = None, airspeed_mps: np.ndarray | None = None
    ) -> tuple[int, np.ndarray]:
        """Plan up to ``max_steps`` gust steps that an external kernel will take (turbulent only).

        Equivalent to the first ``k`` calls of :meth:`step`: performs the retune
        check if the first step is due one (``alt_m``, ``airspeed_mps`` as for
        :meth:`step`, required then, see :meth:`retune_due`), and returns ``k``
        (1 <= k <= max_steps; the next check falls on the step after them) and
        the noise of those ``k`` steps, ``(k, n, 4)``, drawn as :meth:`step`
        would. The caller then advances the filters with
        :func:`wind_step_one` on :meth:`kernel_arrays`, ``noise[s]`` at step ``s``.
        """
        if self._off:
            raise ValueError("DrydenWind.begin_steps: no turbulence to step (intensity NONE)")
        if max_steps < 1:
            raise ValueError(f"DrydenWind.begin_steps: max_steps must be >= 1, got {max_steps!r}")
        c = self._steps_to_check - 1
        if c <= 0:
            if alt_m is None or airspeed_mps is None:
                raise ValueError("DrydenWind.begin_steps: a retune check is due, alt_m and airspeed_mps needed")
            c = self._check_every
            self._check_retune(alt_m, airspeed_mps)
        k = min(int(max_steps), c)
        self._steps_to_check = c - (k - 1)
        return k, self._draw_noise(k)

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, float]:
        """``(state, coef, mean_enu, cos_h, sin_h, heading_rad)`` for :func:`wind_step_one` (live arrays)."""
        return self._state, self._coef, self._mean_enu, self._cos_h, self._sin_h, self._gust_heading_rad

    def _draw_noise(self, k: int) -> np.ndarray:
        """(k, n, 4) noise, the same values as ``k`` successive ``rng.standard_normal((n, 4))``."""
        rng = self._rng
        if isinstance(rng, np.random.Generator):  # fills in C order: step by step
            return rng.standard_normal((k, self._n, _N_NOISE))
        steps = getattr(rng, "standard_normal_steps", None)
        if steps is not None:
            return steps(k, _N_NOISE)
        return np.stack([rng.standard_normal((self._n, _N_NOISE)) for _ in range(k)])

    # ------------------------------------------------------------------ internals
    def _check_retune(self, alt_m: np.ndarray, airspeed_mps: np.ndarray) -> None:
        hv = np.empty((self._n, 2))
        hv[:, 0] = alt_m
        hv[:, 1] = airspeed_mps
        if not np.isfinite(hv).all():
            raise ValueError("DrydenWind.step: alt_m and airspeed_mps must be finite")
        # Grid index: round(log(x / x_min) / log(1 + grid_step)), x_min = 10 ft and the
        # airspeed floor; SPEC §4 clip 10 <= h <= 1000 ft, V >= floor.
        hv[:, 0] *= 1.0 / (FT_TO_M * ALT_MIN_FT)
        hv[:, 1] *= 1.0 / self._config.airspeed_floor_mps
        np.maximum(hv, 1.0, out=hv)
        cells = np.rint(np.log(hv) / self._log_step).astype(np.int64)
        np.minimum(cells[:, 0], self._n_alt - 1, out=cells[:, 0])
        np.minimum(cells[:, 1], self._n_speed - 1, out=cells[:, 1])
        keys = (self._span_id * self._n_alt + cells[:, 0]) * self._n_speed + cells[:, 1]
        changed = keys != self._keys
        if changed.any():
            idx = np.flatnonzero(changed)
            self._coef[idx] = self._lookup(keys[idx])
            self._keys[idx] = keys[idx]
            self._retunes += idx.size
        if self._needs_stationary_start:
            self._stationary_start()

    def _cell_values(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(h_ft, V_mps, span_m) of grid cells ``keys`` (NaN for vehicles not tuned yet)."""
        valid = keys >= 0
        k = np.where(valid, keys, 0)
        speed_cell = k % self._n_speed
        alt_cell = (k // self._n_speed) % self._n_alt
        span_id = k // (self._n_speed * self._n_alt)
        h_ft = np.minimum(ALT_MIN_FT * np.exp(alt_cell * self._log_step), ALT_MAX_FT)
        v_mps = self._config.airspeed_floor_mps * np.exp(speed_cell * self._log_step)
        nan = np.nan
        return np.where(valid, h_ft, nan), np.where(valid, v_mps, nan), self._spans_m[span_id]

    def _lookup(self, keys: np.ndarray) -> np.ndarray:
        """(k, 24) packed step coefficients of grid cells ``keys``, discretising the missing ones.

        The cache is an append-only store of matrices plus a sorted key -> slot index.
        """
        uniq, inverse = np.unique(keys, return_inverse=True)
        pos = np.searchsorted(self._cache_keys, uniq)
        hit = pos < self._cache_keys.size
        hit[hit] = self._cache_keys[pos[hit]] == uniq[hit]
        if not hit.all():
            missing = uniq[~hit]
            g_new = self._discretise_cells(missing)
            self._cells_computed += missing.size
            used = self._cache_keys.size
            if used + missing.size > _CACHE_MAX_CELLS:  # forget everything, keep it bounded
                self._cache_keys = self._cache_keys[:0]
                self._cache_slots = self._cache_slots[:0]
                used = 0
            if used + missing.size > self._cache_store.shape[0]:
                grown = np.empty((max(2 * self._cache_store.shape[0], used + missing.size),
                                  *self._cache_store.shape[1:]))
                grown[:used] = self._cache_store[:used]
                self._cache_store = grown
            self._cache_store[used : used + missing.size] = g_new
            all_keys = np.concatenate((self._cache_keys, missing))
            all_slots = np.concatenate((self._cache_slots, np.arange(used, used + missing.size)))
            order = np.argsort(all_keys)
            self._cache_keys = all_keys[order]
            self._cache_slots = all_slots[order]
            pos = np.searchsorted(self._cache_keys, uniq)
        return self._cache_store[self._cache_slots[pos][inverse.reshape(-1)]]

    def _dense_cells(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ZOH ``Ad`` (k, 8, 8), ``Bd`` (k, 8, 4) (noise scale included), ``C`` (k, 6, 8)."""
        h_ft, v_mps, span_m = self._cell_values(keys)
        a, b, c = _state_space_ft(h_ft, v_mps, self._config.intensity, span_m)
        ad, bd = _zoh_dryden(a, b, self._dt_s)
        return ad, bd * self._noise_scale, c

    def _discretise_cells(self, keys: np.ndarray) -> np.ndarray:
        """(k, 24) packed step coefficients for grid cells ``keys``."""
        return _pack(*self._dense_cells(keys))

    def _apply_config(self, config: WindConfig, *, initialise: bool) -> None:
        self._mean_enu = config.mean_wind_enu_mps
        speed = float(np.hypot(self._mean_enu[0], self._mean_enu[1]))
        if speed > 0.0:
            self._gust_heading_rad = float(np.arctan2(self._mean_enu[1], self._mean_enu[0]))
        else:
            self._gust_heading_rad = 0.0  # east when there is no mean wind
        ch, sh = np.cos(self._gust_heading_rad), np.sin(self._gust_heading_rad)
        # Gust axes in ENU: x_g = (ch, sh, 0) downwind, y_g = z x x_g = (-sh, ch, 0) left, z up.
        self._cos_h, self._sin_h = float(ch), float(sh)
        self._off = config.intensity is TurbulenceIntensity.NONE
        self._n_speed = (
            int(np.ceil(np.log(AIRSPEED_GRID_MAX_MPS / config.airspeed_floor_mps) / self._log_step)) + 1
        )
        # The cached matrices depend on intensity, direction and floor: start afresh,
        # every vehicle picks its cell on the next step.
        self._cache_keys = self._cache_keys[:0]
        self._cache_slots = self._cache_slots[:0]
        self._keys[:] = -1
        self._steps_to_check = 0
        if self._off:
            self._state[:] = 0.0
        elif initialise:
            self._needs_stationary_start = True

    def _stationary_start(self) -> None:
        """Draw every vehicle's state from the stationary distribution of its current filter."""
        ad, bd, _ = self._dense_cells(self._keys)
        cov = stationary_covariance(ad, bd @ np.swapaxes(bd, -1, -2))
        evals, evecs = np.linalg.eigh(cov)
        root = evecs * np.sqrt(np.clip(evals, 0.0, None))[:, None, :]
        z = self._rng.standard_normal((self._n, _N_STATES))
        self._state = np.ascontiguousarray(np.matmul(root, z[:, :, None])[:, :, 0])
        self._needs_stationary_start = False


# ====================================================================== frozen field
def plane_spectra(
    k1: np.ndarray, k2: np.ndarray, length_m: float, sigma_mps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """2-D spectra on a horizontal plane of isotropic turbulence with Dryden 1-D spectra.

    The 3-D isotropic tensor ``Phi_ij = E(k)/(4 pi k^4) (k^2 delta_ij - k_i k_j)``
    with ``E(k) = (8/pi) sigma^2 L^5 k^4 / (1 + L^2 k^2)^3`` has exactly the
    Dryden longitudinal (u) and transverse (v, w) 1-D spectra. Integrating over
    the vertical wavenumber in closed form (``b = 1 + L^2 (k1^2 + k2^2)``)::

        F_11 = (2/pi^2) sigma^2 L^5 [k2^2 3 pi / (8 L b^(5/2)) + pi / (8 L^3 b^(3/2))]
        F_22 = same with k1 for k2
        F_33 = (2/pi^2) sigma^2 L^5 (k1^2 + k2^2) 3 pi / (8 L b^(5/2))

    two-sided in (k1, k2), rad/m; ``integral F_ii dk1 dk2 = sigma^2``. Returns
    ``(F_11, F_22, F_33)`` broadcast over ``k1``, ``k2``.
    """
    length = float(length_m)
    b = 1.0 + length**2 * (k1**2 + k2**2)
    c = 2.0 / np.pi**2 * sigma_mps**2 * length**5
    iso = c * np.pi / (8.0 * length**3 * b**1.5)
    aniso = c * 3.0 * np.pi / (8.0 * length * b**2.5)
    return k2**2 * aniso + iso, k1**2 * aniso + iso, (k1**2 + k2**2) * aniso


@njit(cache=True)
def _frozen_sample_kernel(field, cell_m, pos, alt_m, shift_m, cos_h, sin_h, mean_enu, ref_base, vel, uvw):
    """Sample :class:`FrozenDrydenField` for every vehicle.

    Bilinear periodic sample of ``field`` (N1, N2, 3) at the air-mass point
    ``(xi, eta) = (x_g . pos - shift, y_g . pos)``, sigma scaled for the
    vehicle's altitude; ``vel`` = mean + gust in ENU.
    """
    n1 = field.shape[0]
    n2 = field.shape[1]
    for i in range(pos.shape[0]):
        x = (cos_h * pos[i, 0] + sin_h * pos[i, 1] - shift_m) / cell_m[0]
        y = (-sin_h * pos[i, 0] + cos_h * pos[i, 1]) / cell_m[1]
        fx = np.floor(x)
        fy = np.floor(y)
        tx = x - fx
        ty = y - fy
        i0 = int(fx) % n1
        j0 = int(fy) % n2
        i1 = (i0 + 1) % n1
        j1 = (j0 + 1) % n2
        for c in range(3):
            uvw[i, c] = (1.0 - tx) * ((1.0 - ty) * field[i0, j0, c] + ty * field[i0, j1, c]) + tx * (
                (1.0 - ty) * field[i1, j0, c] + ty * field[i1, j1, c]
            )
        # SPEC §4: sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4, sigma_w constant.
        h_ft = min(max(alt_m[i] / 0.3048, 10.0), 1000.0)
        ratio = (ref_base / (0.177 + 0.000823 * h_ft)) ** 0.4
        uvw[i, 0] *= ratio
        uvw[i, 1] *= ratio
        vel[i, 0] = mean_enu[0] + cos_h * uvw[i, 0] - sin_h * uvw[i, 1]
        vel[i, 1] = mean_enu[1] + sin_h * uvw[i, 0] + cos_h * uvw[i, 1]
        vel[i, 2] = mean_enu[2] + uvw[i, 2]


def auto_field_grid(length_u_m: float, length_w_m: float) -> tuple[tuple[int, int], tuple[float, float]]:
    """Default frozen-field grid for scale lengths ``L_u``, ``L_w``, m.

    Square cells of ``L_w / 5`` (resolving ~91 % of the w variance and
    92-99 % of u, v); across the wind at least ``8 L_u`` (the discrete cross-wind
    wavenumbers then reproduce the Dryden 1-D spectra to ~2 %); along the
    wind at least ``max(2048 m, 16 L_u)`` (the gusts repeat after that
    distance / U). Powers of two, at most 2^22 cells (along-wind length is
    shortened first). Returns ``((n_along, n_across), (cell, cell))``.
    """
    cell = length_w_m / 5.0

    def pow2(x: float) -> int:
        return int(2 ** max(4, int(np.ceil(np.log2(max(x, 1.0))))))

    n_across = pow2(8.0 * length_u_m / cell)
    n_along = pow2(max(2048.0, 16.0 * length_u_m) / cell)
    while n_along * n_across > 2**22 and n_along > pow2(16.0 * length_u_m / cell):
        n_along //= 2
    return (n_along, n_across), (cell, cell)


class FrozenDrydenField:
    """One mission-wide frozen turbulence field, advected by the mean wind (SPEC §4).

    Opt-in alternative to :class:`DrydenWind` for close formations, where
    vehicles a few metres apart must feel correlated gusts. The gust velocity
    ``(u, v, w)`` is a Gaussian random field on a horizontal plane, frozen in
    the air mass (Taylor) and carried downwind at the advection speed
    ``U = max(mean_speed, airspeed_floor)`` (along the mean wind; east if
    there is none). Each component is the matching component of an isotropic
    field whose 1-D spectra are exactly Dryden's (see :func:`plane_spectra`),
    with the MIL-F-8785C ``L`` and ``sigma`` of ``field_alt_m``: so a vehicle
    hovering in the wind sees exactly the Dryden ``H_u``, ``H_v``, ``H_w``
    spectra at ``V = U``, and two vehicles see the isotropic correlations
    (``f(r) = exp(-r/L)`` along the separation, ``g(r) = (1 - r/2L) exp(-r/L)``
    across it). Away from ``field_alt_m`` the gusts are scaled by
    ``sigma(h) / sigma(field_alt_m)`` per component (the scale lengths stay).

    The field is synthesised once by FFT on a periodic grid (along wind,
    across wind); by default sized by :func:`auto_field_grid` (at 5 m:
    2048 x 512 cells of 1 m, 12 MB, the gusts repeat after 2048 m / U).
    Wavenumbers finer than a cell are absent, so the field's variance is
    ``resolved_variance_fraction`` of sigma^2 (about 0.91 for w, 0.92-0.99
    for u, v: RMS 4.5 % / 0.5-4 % low) while the resolved spectrum is exact;
    it is not renormalised, which would lift the whole spectrum instead. Sampling
    is bilinear and periodic: one compiled loop per step.

    Rotational gusts are rotor-span-scale quantities, far below the grid
    resolution, and stay per vehicle: ``p, q, r`` come from a per-vehicle
    :class:`DrydenWind` (same config, airspeed as passed, else ``U``), so they
    have the exact Dryden spectra but are not correlated with the shared
    ``v``, ``w`` (on a 0.5 m grid the field's own gradients would lose a
    quarter to a third of the q, r variance).
    Axes and signs as in :class:`DrydenWind`.

    Limits: positions must all be in one shared world ENU frame (not each
    vehicle's local origin); there is one plane, so vehicles stacked
    vertically at the same horizontal point see the same (sigma-scaled)
    gust; the configuration is fixed at construction (no ``reconfigure``:
    a new field needs a new synthesis).
    """

    def __init__(
        self,
        config: WindConfig,
        n: int,
        dt_s: float,
        rng: np.random.Generator,
        rotor_span_m: float | np.ndarray,
        *,
        field_alt_m: float = 5.0,
        grid_shape: tuple[int, int] | None = None,
        cell_m: tuple[float, float] | None = None,
    ) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"FrozenDrydenField: n must be a positive integer, got {n!r}")
        if not np.isfinite(dt_s) or dt_s <= 0.0:
            raise ValueError(f"FrozenDrydenField: dt_s must be finite and > 0, got {dt_s!r}")
        span = np.broadcast_to(np.asarray(rotor_span_m, dtype=float), (int(n),)).copy()
        if not np.all(np.isfinite(span)) or np.any(span <= 0.0):
            raise ValueError(f"FrozenDrydenField: rotor_span_m must be finite and > 0, got {rotor_span_m!r}")
        if not np.isfinite(field_alt_m) or field_alt_m < 0.0:
            raise ValueError(f"FrozenDrydenField: field_alt_m must be finite and >= 0, got {field_alt_m!r}")
        ref = _scales_from_ft(np.array([np.clip(field_alt_m / FT_TO_M, ALT_MIN_FT, ALT_MAX_FT)]), config.intensity)
        auto_shape, auto_cell = auto_field_grid(float(ref.length_u_m[0]), float(ref.length_w_m[0]))
        n1, n2 = (int(x) for x in (auto_shape if grid_shape is None else grid_shape))
        if n1 < 16 or n2 < 4:
            raise ValueError(f"FrozenDrydenField: grid_shape must be at least (16, 4), got {grid_shape!r}")
        d1, d2 = (float(x) for x in (auto_cell if cell_m is None else cell_m))
        if not (np.isfinite(d1) and np.isfinite(d2) and d1 > 0.0 and d2 > 0.0):
            raise ValueError(f"FrozenDrydenField: cell_m must be finite and > 0, got {cell_m!r}")
        self._n = int(n)
        self._dt_s = float(dt_s)
        self._rng = rng
        self._config = config
        self._step_count = 0
        self._cell_m = np.array([d1, d2])
        mean = config.mean_wind_enu_mps
        speed = float(np.hypot(mean[0], mean[1]))
        heading = float(np.arctan2(mean[1], mean[0])) if speed > 0.0 else 0.0
        self._mean_enu = mean
        self._gust_heading_rad = heading
        self._cos_h, self._sin_h = float(np.cos(heading)), float(np.sin(heading))
        self._advection_mps = max(speed, config.airspeed_floor_mps)
        self._off = config.intensity is TurbulenceIntensity.NONE
        self._ref = ref
        self._resolved = np.ones(3)
        self._field = np.zeros((1, 1, 3), dtype=np.float32)
        if self._off:
            return
        self._field = self._synthesise(n1, n2, d1, d2)
        self._ref_base = 0.177 + 0.000823 * float(self._ref.alt_ft[0])
        # Rotational gusts: per-vehicle Dryden filters (rotor-span scale, see class docstring).
        self._rotational = DrydenWind(config, self._n, dt_s, rng, span)
        self._advection_speeds = np.full(self._n, self._advection_mps)

    @property
    def n(self) -> int:
        return self._n

    @property
    def dt_s(self) -> float:
        return self._dt_s

    @property
    def advection_speed_mps(self) -> float:
        """Speed the frozen field is carried downwind at, m/s."""
        return self._advection_mps

    @property
    def mean_wind_enu_mps(self) -> np.ndarray:
        """(3,) mean wind, world ENU, m/s (a copy)."""
        return self._mean_enu.copy()

    def airspeed_mps(self, vel_enu_mps: np.ndarray) -> np.ndarray:
        """(n,) speed relative to the mean air mass, m/s (as :meth:`DrydenWind.airspeed_mps`)."""
        vel = np.asarray(vel_enu_mps, dtype=float)
        if vel.ndim != 2 or vel.shape[1] != 3:
            raise ValueError(f"FrozenDrydenField.airspeed_mps: expected (n, 3) velocities, got {vel.shape}")
        out = np.empty(vel.shape[0])
        _airspeed_kernel(vel, self._mean_enu, out)
        return out

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(along wind, across wind) number of field cells."""
        return int(self._field.shape[0]), int(self._field.shape[1])

    @property
    def cell_m(self) -> tuple[float, float]:
        """(along wind, across wind) cell size, m."""
        return float(self._cell_m[0]), float(self._cell_m[1])

    @property
    def resolved_variance_fraction(self) -> np.ndarray:
        """(3,) share of sigma^2 of u, v, w the grid resolves (the rest is finer than a cell)."""
        return self._resolved.copy()

    @property
    def field_uvw_mps(self) -> np.ndarray:
        """(N1, N2, 3) the synthesised gust field on the gust axes (float32, read-only view)."""
        view = self._field.view()
        view.flags.writeable = False
        return view

    def step(
        self,
        alt_m: np.ndarray,
        airspeed_mps: np.ndarray | None = None,
        yaw_enu_rad: np.ndarray | None = None,
        *,
        pos_enu_m: np.ndarray,
    ) -> WindSample:
        """Advance by ``dt_s`` and sample the field at ``pos_enu_m`` (n, 3), world ENU, m.

        ``alt_m`` (n,) height above ground (scales sigma); ``airspeed_mps`` (n,)
        for the rotational gusts' filters, as in :meth:`DrydenWind.step`
        (default: the advection speed); ``yaw_enu_rad`` as there.
        """
        self._step_count += 1
        if self._off:
            return WindSample(
                vel_enu_mps=np.broadcast_to(self._mean_enu, (self._n, 3)).copy(),
                omega_gust_flu_radps=np.zeros((self._n, 3)),
                gust_uvw_mps=np.zeros((self._n, 3)),
            )
        pos = np.ascontiguousarray(pos_enu_m, dtype=float)
        alt = np.ascontiguousarray(alt_m, dtype=float)
        if alt.shape != (self._n,):
            alt = np.ascontiguousarray(np.broadcast_to(alt, (self._n,)))
        if pos.shape != (self._n, 3) or not np.isfinite(pos.sum() + alt.sum()):
            raise ValueError("FrozenDrydenField.step: pos_enu_m must be finite (n, 3), alt_m finite (n,)")
        speed = self._advection_speeds if airspeed_mps is None else airspeed_mps
        omega = self._rotational.step(alt, speed, yaw_enu_rad).omega_gust_flu_radps
        # Air-mass coordinates: the field is frozen in air moving downwind at U.
        shift = self._advection_mps * self._step_count * self._dt_s
        vel = np.empty((self._n, 3))
        uvw = np.empty((self._n, 3))
        _frozen_sample_kernel(
            self._field, self._cell_m, pos, alt, shift, self._cos_h, self._sin_h, self._mean_enu,
            self._ref_base, vel, uvw,
        )
        return WindSample(vel_enu_mps=vel, omega_gust_flu_radps=omega, gust_uvw_mps=uvw)

    def _synthesise(self, n1: int, n2: int, d1: float, d2: float) -> np.ndarray:
        k1 = 2.0 * np.pi * np.fft.fftfreq(n1, d1)[:, None]
        k2 = 2.0 * np.pi * np.fft.fftfreq(n2, d2)[None, :]
        dk = (2.0 * np.pi / (n1 * d1)) * (2.0 * np.pi / (n2 * d2))
        ref = self._ref
        field = np.empty((n1, n2, 3), dtype=np.float32)
        for comp, (length, sigma) in enumerate(
            (
                (ref.length_u_m[0], ref.sigma_u_mps[0]),
                (ref.length_v_m[0], ref.sigma_v_mps[0]),
                (ref.length_w_m[0], ref.sigma_w_mps[0]),
            )
        ):
            spectrum = plane_spectra(k1, k2, length, sigma)[comp] * dk
            spectrum[0, 0] = 0.0  # zero-mean gusts
            self._resolved[comp] = spectrum.sum() / sigma**2 if sigma > 0.0 else 1.0
            noise = self._rng.standard_normal((n1, n2)) + 1j * self._rng.standard_normal((n1, n2))
            # E|noise|^2 = 2, so the real part of the sum has variance sum(spectrum).
            g = np.fft.ifft2(np.sqrt(spectrum) * noise) * (n1 * n2)
            field[:, :, comp] = g.real
        return field
