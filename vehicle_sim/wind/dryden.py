"""Mean wind plus independent Dryden gusts per vehicle, the wind field the simulator steps (SPEC §4).

Pure numerical core: no clock, no I/O. One :class:`DrydenWind` steps the gusts
of ``n`` vehicles at once (batch-first, leading vehicle axis); each vehicle has
its own independent turbulence realisation, its own altitude and airspeed, and
runs the filters of :mod:`vehicle_sim.wind.filters` (axes and signs as in
:mod:`vehicle_sim.wind`).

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
Each vehicle's continuous filter is discretised exactly for zero-order-held
noise (:mod:`vehicle_sim.wind.discretise`): the unit white noise of two-sided
PSD ``pi`` becomes independent samples of variance ``pi / dt`` held over each
step. ``L`` and ``V`` change with altitude and airspeed, so the
discretisations are cached on a logarithmic grid: altitude 10..1000 ft and
airspeed floor..200 m/s, in relative steps of ``grid_step`` (default 3 %), per
rotor span. Every ``retune_period_s`` (default 0.05 s, and on the first step)
each vehicle's (clipped) altitude and (floored) airspeed are snapped to the
nearest grid point, and vehicles whose grid cell changed pick up that cell's
matrices from the cache (discretising the cell once if it is new). The
filters are thus tuned to within 1.5 % of the true altitude and airspeed:
time scales at most 1.5 % off, variances of u, v, w, p much less (they depend
on h weakly and on V not at all); a change takes effect at most 0.05 s late,
short against every filter time constant that matters. A vehicle whose
airspeed chatters across a cell boundary costs a gather, not a
discretisation, and the result does not depend on the order in which cells
were visited. The filter states are in gust units, so a switch of cell leaves
the gusts continuous.

Per step the cost is fixed and small: one noise draw for all vehicles and
one compiled (numba) loop (:mod:`vehicle_sim.wind.kernels`) that applies each
vehicle's exact ZOH step, packed to the non-zero coefficients of its block
structure, and forms the ENU gust, ``p, q, r`` and ``u, v, w``. No Python
loop over vehicles; see ``bench/wind.py`` for figures.

The filter states start from their stationary distribution (discrete
Lyapunov equation) for the altitude and airspeed of the first step, so the
gusts are statistically stationary from the start; no warm-up is needed.
All randomness comes from the ``Generator`` passed in: the same seed gives
the same sequence. ZOH-held noise makes the sampled variance differ from
the continuous one; at 500 Hz the difference is below 0.01 % for u, v, w and
below 1 % for p, q, r even for a 0.1 m span at 20 m/s (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vehicle_sim.wind.config import TurbulenceIntensity, WindConfig
from vehicle_sim.wind.discretise import _zoh_dryden, stationary_covariance
from vehicle_sim.wind.filters import _N_NOISE, _N_STATES, _state_space_ft
from vehicle_sim.wind.kernels import _N_PACKED, _airspeed_kernel, _pack, _step_kernel
from vehicle_sim.wind.scales import ALT_MAX_FT, ALT_MIN_FT, FT_TO_M

DEFAULT_GRID_STEP = 0.03
DEFAULT_RETUNE_PERIOD_S = 0.05
AIRSPEED_GRID_MAX_MPS = 200.0  # airspeeds above are treated as this (quadrotors never get there)
_CACHE_MAX_CELLS = 4096


@dataclass
class WindSample:
    """Wind at each vehicle for one physics step."""

    vel_enu_mps: np.ndarray
    """(n, 3) mean wind + gust velocity, world ENU, m/s."""
    omega_gust_flu_radps: np.ndarray
    """(n, 3) air angular velocity (p, q, r), body FLU under the near-level
    approximation (see :mod:`vehicle_sim.wind`), rad/s."""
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
            raise ValueError(f"DrydenWind: retune_period_s must be finite and >= 0, got {retune_period_s!r}")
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
            isinstance(yaw_enu_rad, np.ndarray) and yaw_enu_rad.shape == (self._n,) and yaw_enu_rad.dtype == np.float64
        ):
            yaw = yaw_enu_rad
        else:
            yaw = np.broadcast_to(np.asarray(yaw_enu_rad, dtype=float), (self._n,))
        _step_kernel(
            self._state,
            noise,
            self._coef,
            self._mean_enu,
            self._cos_h,
            self._sin_h,
            yaw_enu_rad is not None,
            self._gust_heading_rad,
            yaw,
            vel,
            pqr,
            uvw,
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
        :func:`~vehicle_sim.wind.kernels.wind_step_one` on :meth:`kernel_arrays`, ``noise[s]`` at step ``s``.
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
        """``(state, coef, mean_enu, cos_h, sin_h, heading_rad)`` for
        :func:`~vehicle_sim.wind.kernels.wind_step_one` (live arrays)."""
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
                grown = np.empty(
                    (max(2 * self._cache_store.shape[0], used + missing.size), *self._cache_store.shape[1:])
                )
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
        self._n_speed = int(np.ceil(np.log(AIRSPEED_GRID_MAX_MPS / config.airspeed_floor_mps) / self._log_step)) + 1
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
        """Draw every vehicle's state from the stationary distribution of its current filter.

        The covariance is solved once per grid cell in use (vehicles sharing a cell share it).
        """
        cells, vehicle_cell = np.unique(self._keys, return_inverse=True)
        ad, bd, _ = self._dense_cells(cells)
        cov = stationary_covariance(ad, bd @ np.swapaxes(bd, -1, -2))
        evals, evecs = np.linalg.eigh(cov)
        root = (evecs * np.sqrt(np.clip(evals, 0.0, None))[:, None, :])[vehicle_cell.reshape(-1)]
        z = self._rng.standard_normal((self._n, _N_STATES))
        self._state = np.ascontiguousarray(np.matmul(root, z[:, :, None])[:, :, 0])
        self._needs_stationary_start = False
