"""MIL-F-8785C low-altitude turbulence scale lengths and intensities (SPEC §4, thesis §5 / ref. [79]).

Pure: no clock, no I/O. Altitude ``h`` in feet, clipped to ``10 <= h <= 1000``::

    L_w = h,   L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,   sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    W20 = 15 / 30 / 45 kt  (light / moderate / severe)

Only the altitude clip and these laws use feet; the lengths and intensities
come out in SI (m, m/s), in which the shaping filters are evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vehicle_sim.wind.config import TurbulenceIntensity, w20_mps

FT_TO_M = 0.3048
ALT_MIN_FT = 10.0  # SPEC §4: low-altitude model valid for 10 <= h <= 1000 ft
ALT_MAX_FT = 1000.0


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


def _clipped_alt_ft(alt_m: np.ndarray | float) -> np.ndarray:
    """Altitudes ``alt_m`` (m above ground) in ft, clipped to the model's 10..1000 ft (SPEC §4)."""
    return np.clip(np.asarray(alt_m, dtype=float) / FT_TO_M, ALT_MIN_FT, ALT_MAX_FT)


def dryden_scales(alt_m: np.ndarray | float, intensity: TurbulenceIntensity) -> DrydenScales:
    """Scale lengths and RMS intensities at altitudes ``alt_m`` (m above ground), SPEC §4."""
    return _scales_from_ft(_clipped_alt_ft(alt_m), intensity)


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
