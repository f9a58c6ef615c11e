"""Wind configuration: the turbulence intensity and the mean wind (SPEC §4).

Pure: no clock, no I/O. :class:`WindConfig` is the wind of a whole simulation
(all vehicles); :func:`mean_wind_enu_mps` turns its steady horizontal wind,
given the meteorological way (speed and the direction it blows from), into an
ENU velocity.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

KT_TO_MPS = 1852.0 / 3600.0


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
            raise ValueError(f"WindConfig.intensity: expected a TurbulenceIntensity, got {self.intensity!r}")
        if not np.isfinite(self.mean_speed_mps) or self.mean_speed_mps < 0.0:
            raise ValueError(f"WindConfig.mean_speed_mps: must be finite and >= 0, got {self.mean_speed_mps!r}")
        if not np.isfinite(self.mean_from_deg):
            raise ValueError(f"WindConfig.mean_from_deg: must be finite, got {self.mean_from_deg!r}")
        if not np.isfinite(self.airspeed_floor_mps) or self.airspeed_floor_mps <= 0.0:
            raise ValueError(f"WindConfig.airspeed_floor_mps: must be finite and > 0, got {self.airspeed_floor_mps!r}")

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
