"""The Dryden shaping filters of SPEC §4 (MIL-F-8785C) as one continuous state-space model.

Pure: no clock, no I/O. ``V`` is the airspeed, ``b`` the rotor tip-to-tip span,
``L`` and ``sigma`` the scale lengths and intensities of
:mod:`vehicle_sim.wind.scales`::

    H_u = sigma_u sqrt(2 L_u/(pi V)) / (1 + (L_u/V) s)
    H_v = sigma_v sqrt(L_v/(pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2
    H_w = same form as H_v with sigma_w, L_w
    H_p = sigma_w sqrt(0.8/V) (pi/(4b))^(1/6) / (L_w^(1/3) (1 + (4b/(pi V)) s))
    H_q = +(s/V) / (1 + (4b/(pi V)) s) H_w
    H_r = -(s/V) / (1 + (3b/(pi V)) s) H_v

Every formula is dimensionally consistent, so they are evaluated in SI
(lengths in m, speeds in m/s). ``|H(j w)|^2`` is the one-sided Dryden PSD in
rad/s (``integral_0^inf |H|^2 dw = sigma^2``), so the filters are driven by unit
white noise of two-sided PSD ``pi``. ``u``, ``v``, ``w`` and ``p`` have their own
noise; ``q`` is driven by the ``w`` filter's output and ``r`` by the ``v``
filter's output, as the model prescribes.

The signs of ``H_q`` and ``H_r`` are the upper ones of SPEC §4's ``±`` / ``∓``,
those of the gust axes of :mod:`vehicle_sim.wind` (where they are derived).

The realisation has 8 states: 1 for u, 2+1 for v and r, 2+1 for w and q, 1 for
p. It is a cascade of first-order lags whose states are in gust units, so
changing ``L`` or ``V`` between steps leaves the gusts continuous.
"""

from __future__ import annotations

import numpy as np

from vehicle_sim.wind.config import TurbulenceIntensity
from vehicle_sim.wind.scales import _clipped_alt_ft, _scales_from_ft

_SQRT3 = float(np.sqrt(3.0))
_N_STATES = 8
_N_NOISE = 4
_N_OUT = 6  # u, v, w, p, q, r (gust axes)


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
    return _state_space_ft(_clipped_alt_ft(alt_m), np.asarray(airspeed_mps, dtype=float), intensity, rotor_span_m)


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
    k_p = sc.sigma_w_mps * np.sqrt(0.8 / v_mps) * (np.pi / (4.0 * span_m)) ** (1.0 / 6.0) / sc.length_w_m ** (1.0 / 3.0)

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
