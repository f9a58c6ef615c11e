"""One mission-wide frozen Dryden turbulence field, advected by the mean wind (SPEC §4).

Pure: no clock, no I/O. :class:`FrozenDrydenField` is the opt-in alternative
SPEC §4 calls more faithful for close formations: one frozen ``u, v, w`` field
synthesised by FFT from the isotropic spectra of :func:`plane_spectra`, carried
downwind and sampled at each vehicle's position, so that vehicles a few metres
apart feel correlated gusts. :class:`~vehicle_sim.wind.DrydenWind`
(independent gusts per vehicle) stays the default and provides the rotational
gusts here.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from vehicle_sim.wind.config import TurbulenceIntensity, WindConfig
from vehicle_sim.wind.dryden import DrydenWind, WindSample
from vehicle_sim.wind.kernels import _airspeed_kernel
from vehicle_sim.wind.scales import ALT_MAX_FT, ALT_MIN_FT, FT_TO_M, dryden_scales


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
        h_ft = min(max(alt_m[i] / FT_TO_M, ALT_MIN_FT), ALT_MAX_FT)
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
    Axes and signs as in :mod:`vehicle_sim.wind`.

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
        ref = dryden_scales(np.array([field_alt_m]), config.intensity)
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
            self._field,
            self._cell_m,
            pos,
            alt,
            shift,
            self._cos_h,
            self._sin_h,
            self._mean_enu,
            self._ref_base,
            vel,
            uvw,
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
