"""Mean wind plus Dryden turbulence, MIL-F-8785C low-altitude model (SPEC §4, thesis §5 / ref. [79]).

Pure numerical cores: no clock, no I/O. One model per module:

* :mod:`~vehicle_sim.wind.config`: the turbulence intensity, :class:`WindConfig`
  and the mean wind it describes;
* :mod:`~vehicle_sim.wind.scales`: the MIL-F-8785C scale lengths and intensities
  against altitude;
* :mod:`~vehicle_sim.wind.filters`: the Dryden shaping filters as one
  continuous state-space model;
* :mod:`~vehicle_sim.wind.discretise`: their exact zero-order-hold
  discretisation and stationary covariance (scipy);
* :mod:`~vehicle_sim.wind.kernels`: the compiled per-step update of the
  discretised filters;
* :mod:`~vehicle_sim.wind.dryden`: :class:`DrydenWind`, mean wind plus
  independent gusts per vehicle, the field the simulator steps (the default);
* :mod:`~vehicle_sim.wind.frozen`: :class:`FrozenDrydenField`, one mission-wide
  frozen field advected by the mean wind, the opt-in alternative SPEC §4 calls
  more faithful for close formations.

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
"""

from vehicle_sim.wind.config import KT_TO_MPS, TurbulenceIntensity, WindConfig, mean_wind_enu_mps, w20_mps
from vehicle_sim.wind.discretise import stationary_covariance, zoh_discretise
from vehicle_sim.wind.dryden import (
    AIRSPEED_GRID_MAX_MPS,
    DEFAULT_GRID_STEP,
    DEFAULT_RETUNE_PERIOD_S,
    DrydenWind,
    WindSample,
)
from vehicle_sim.wind.filters import dryden_state_space
from vehicle_sim.wind.frozen import FrozenDrydenField, auto_field_grid, plane_spectra
from vehicle_sim.wind.kernels import wind_step_one
from vehicle_sim.wind.scales import ALT_MAX_FT, ALT_MIN_FT, FT_TO_M, DrydenScales, dryden_scales

__all__ = [
    "AIRSPEED_GRID_MAX_MPS",
    "ALT_MAX_FT",
    "ALT_MIN_FT",
    "DEFAULT_GRID_STEP",
    "DEFAULT_RETUNE_PERIOD_S",
    "FT_TO_M",
    "KT_TO_MPS",
    "DrydenScales",
    "DrydenWind",
    "FrozenDrydenField",
    "TurbulenceIntensity",
    "WindConfig",
    "WindSample",
    "auto_field_grid",
    "dryden_scales",
    "dryden_state_space",
    "mean_wind_enu_mps",
    "plane_spectra",
    "stationary_covariance",
    "w20_mps",
    "wind_step_one",
    "zoh_discretise",
]
