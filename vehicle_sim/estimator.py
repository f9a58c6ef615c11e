"""The onboard state estimate: the true state plus a modelled estimation error (SPEC §7.1).

Pure numerical core: no clock, no I/O. One :class:`Estimator` holds the estimation errors of the
``n`` vehicles of a process (batch-first, leading vehicle axis), advanced in whole
position-controller ticks of ``tick_s``. Randomness comes from one seeded numpy Generator per
vehicle (:meth:`Estimator.seeded`), so a vehicle's errors are the same whichever process or batch
it flies in, and the same seed gives the same run.

Model (SPEC §7.1)
-----------------
Four channels per vehicle -- north, east, down (m) and heading (rad) -- each the output of a
GNSS/baro/compass-aided EKF, as its error::

    b_j  = a_b b_(j-1) + sqrt(1 - a_b^2) sigma_b xi_j     bias: first-order Gauss-Markov,
                                                          a_b = exp(-T / tau_b), stationary sigma_b
    g_j  = b_j + sigma_w eta_j                            the j-th measurement's error (white noise
                                                          on the bias), held for one sample period T
    s_k  = a_f s_(k-1) + (1 - a_f) g                      two first-order stages of tau_f per tick dt
    e_k  = a_f e_(k-1) + (1 - a_f) s_k                    (a_f = exp(-dt / tau_f)): the EKF's blend
                                                          of IMU prediction and measurement

``e`` is the error of the reported position (heading): it moves smoothly between the samples (no
steps at the GPS rate). The reported velocity error is its derivative ``(e_k - e_(k-1)) / dt``
plus a small noise ``n`` (white ``sigma_v`` at the sample rate through one stage of ``tau_v``).
Horizontal axes share the horizontal channel's parameters; down has the barometer's (slow drift,
larger white noise, slower fusion); heading the compass's.

At rest on the ground -- in ground contact, or within :data:`REST_HEIGHT_M` of the ground and
slower than :data:`REST_SPEED_MPS` vertically (a landed vehicle whose contact flickers for a
step is still at rest) -- the estimators fuse zero velocity
(PX4 EKF2's zero-velocity update, ArduPilot EKF3 on the ground): the reported error stops where
it was when the vehicle came to rest, with no velocity error, so a landed vehicle's estimate does
not wander and never spins its motors up. Off the ground again, the reported error returns to
the model's with time constant ``rest_release_tau_s`` (no step).

The stationary statistics follow exactly from the linear model (:func:`stationary_stats`, a
discrete Lyapunov equation over one sample period, averaged over the ticks of the period); every
vehicle starts from that stationary distribution, so the errors have their full spread from boot.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numba import njit
from scipy.linalg import solve_discrete_lyapunov

#: Entropy mixed into every vehicle's seed: the estimator's stream never equals the wind's
#: (``np.random.default_rng(seed)``) for the same seed.
SEED_STREAM = 0x45_53_54  # "EST"
CHANNELS = 4
"""North, east, down, heading."""
REST_HEIGHT_M = 0.05
"""A vehicle this close to the ground (and slower than REST_SPEED_MPS vertically) is at rest, m."""
REST_SPEED_MPS = 0.2
_NOISE_BLOCK = 64
"""Samples of noise drawn per vehicle at a time (one Generator call per vehicle per block)."""
_NOISE_PER_SAMPLE = 2 * CHANNELS + 3
"""Per sample and vehicle: bias and measurement noise of each channel, velocity noise of three axes."""


@dataclass(frozen=True)
class ChannelModel:
    """One channel of the error model (module docstring): units of the channel (m or rad)."""

    bias_sigma: float
    """Stationary 1-sigma of the slowly wandering bias ``b``."""
    bias_tau_s: float
    """Correlation time of the bias, s."""
    noise_sigma: float
    """1-sigma of the white noise on each measurement sample."""
    filter_tau_s: float
    """Time constant of each of the two smoothing stages (the EKF's fusion), s."""

    def scaled(self, factor: float) -> ChannelModel:
        """The same model with both amplitudes multiplied by ``factor`` (the error scales with them)."""
        return dataclasses.replace(self, bias_sigma=self.bias_sigma * factor, noise_sigma=self.noise_sigma * factor)


@dataclass(frozen=True)
class EstimatorConfig:
    """Parameters of the error model (defaults: SPEC §7.1, chosen from PX4 and ArduPilot SITL)."""

    horizontal: ChannelModel = ChannelModel(bias_sigma=0.017, bias_tau_s=30.0, noise_sigma=0.012, filter_tau_s=0.5)
    """North and east: GPS wander (bias) and GPS noise, fused at ``sample_rate_hz``."""
    vertical: ChannelModel = ChannelModel(bias_sigma=0.03, bias_tau_s=60.0, noise_sigma=0.1, filter_tau_s=2.0)
    """Down: barometer drift (bias) and barometer noise (ArduPilot SITL ``SIM_BARO_RND`` 0.2 m)."""
    heading: ChannelModel = ChannelModel(
        bias_sigma=math.radians(0.3), bias_tau_s=60.0, noise_sigma=math.radians(0.1), filter_tau_s=1.0
    )
    """Heading: a small, slow compass/EKF yaw error, rad."""
    velocity_noise_sigma_mps: float = 0.02
    """White noise of the velocity measurement per sample, m/s (PX4's simulated GPS: ~0.024 m/s)."""
    velocity_noise_tau_s: float = 0.5
    """Smoothing of the velocity noise, s."""
    sample_rate_hz: float = 5.0
    """Measurement (GPS) rate, Hz (ArduPilot SITL ``SIM_GPS1_HZ`` 5; PX4's simulated GPS 8)."""
    rest_release_tau_s: float = 2.0
    """After leaving the ground, the reported error returns from its at-rest value to the model's
    with this time constant, s."""

    def __post_init__(self) -> None:
        for name in ("horizontal", "vertical", "heading"):
            ch = getattr(self, name)
            for field_name in ("bias_sigma", "noise_sigma"):
                v = getattr(ch, field_name)
                if not (math.isfinite(v) and v >= 0.0):
                    raise ValueError(f"EstimatorConfig.{name}.{field_name} = {v}: must be finite and >= 0")
            for field_name in ("bias_tau_s", "filter_tau_s"):
                v = getattr(ch, field_name)
                if not (math.isfinite(v) and v > 0.0):
                    raise ValueError(f"EstimatorConfig.{name}.{field_name} = {v}: must be finite and > 0")
        if not (math.isfinite(self.velocity_noise_sigma_mps) and self.velocity_noise_sigma_mps >= 0.0):
            raise ValueError(f"velocity_noise_sigma_mps = {self.velocity_noise_sigma_mps}: must be >= 0")
        if not (math.isfinite(self.velocity_noise_tau_s) and self.velocity_noise_tau_s > 0.0):
            raise ValueError(f"velocity_noise_tau_s = {self.velocity_noise_tau_s}: must be > 0")
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0.0):
            raise ValueError(f"sample_rate_hz = {self.sample_rate_hz}: must be > 0")
        if not (math.isfinite(self.rest_release_tau_s) and self.rest_release_tau_s > 0.0):
            raise ValueError(f"rest_release_tau_s = {self.rest_release_tau_s}: must be > 0")

    def channels(self) -> tuple[ChannelModel, ChannelModel, ChannelModel, ChannelModel]:
        """The models of north, east, down, heading."""
        return self.horizontal, self.horizontal, self.vertical, self.heading

    def with_accuracy(
        self, tick_s: float, *, horizontal_drms_m: float | None = None, vertical_sigma_m: float | None = None
    ) -> EstimatorConfig:
        """This model with the horizontal and/or vertical amplitudes scaled so that the reported position's
        stationary error is ``horizontal_drms_m`` (horizontal 1-sigma radius, sqrt(sigma_n^2 + sigma_e^2))
        and ``vertical_sigma_m`` (1-sigma down). 0 turns a channel's error off."""
        out = self
        stats = stationary_stats(self, tick_s)
        for target, name, now in (
            (horizontal_drms_m, "horizontal", stats.pos_horizontal_drms_m),
            (vertical_sigma_m, "vertical", stats.pos_sigma_ned_m[2]),
        ):
            if target is None:
                continue
            if not (math.isfinite(target) and target >= 0.0):
                raise ValueError(f"{name} accuracy {target}: must be finite and >= 0")
            if target > 0.0 and now <= 0.0:
                raise ValueError(f"{name} accuracy {target}: the {name} model has no error to scale")
            out = dataclasses.replace(out, **{name: getattr(out, name).scaled(target / now if now > 0.0 else 0.0)})
        return out


@dataclass(frozen=True)
class EstimatorStats:
    """Stationary 1-sigma figures of an :class:`EstimatorConfig` (per tick, averaged over a sample period)."""

    pos_sigma_ned_m: tuple[float, float, float]
    """Error of the reported position per axis, m."""
    vel_sigma_ned_mps: tuple[float, float, float]
    """Error of the reported velocity per axis, m/s."""
    yaw_sigma_rad: float
    """Error of the reported heading, rad."""
    gps_sigma_ned_m: tuple[float, float, float]
    """Error of the raw measurement (``g``) per axis, m."""
    heading_meas_sigma_rad: float
    """Error of the raw heading measurement, rad."""

    @property
    def pos_horizontal_drms_m(self) -> float:
        """Horizontal 1-sigma radius of the reported position's error, m."""
        return math.hypot(self.pos_sigma_ned_m[0], self.pos_sigma_ned_m[1])

    @property
    def gps_horizontal_drms_m(self) -> float:
        """Horizontal 1-sigma radius of the raw measurement's error, m."""
        return math.hypot(self.gps_sigma_ned_m[0], self.gps_sigma_ned_m[1])

    @property
    def vel_horizontal_drms_mps(self) -> float:
        return math.hypot(self.vel_sigma_ned_mps[0], self.vel_sigma_ned_mps[1])


def _ticks_per_sample(config: EstimatorConfig, tick_s: float) -> int:
    if not (math.isfinite(tick_s) and tick_s > 0.0):
        raise ValueError(f"tick_s = {tick_s}: must be > 0")
    return max(1, int(round(1.0 / (config.sample_rate_hz * tick_s))))


def _channel_maps(ch: ChannelModel, tick_s: float, m: int):
    """Linear maps of one channel's state z = (b, g, s, e): the sample's (S, W) and the tick's (T)."""
    a_b = math.exp(-m * tick_s / ch.bias_tau_s)
    q = math.sqrt(max(0.0, 1.0 - a_b * a_b)) * ch.bias_sigma
    a = math.exp(-tick_s / ch.filter_tau_s)
    s_map = np.array([[a_b, 0, 0, 0], [a_b, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    w_map = np.array([[q, 0.0], [q, ch.noise_sigma], [0, 0], [0, 0]], dtype=float)
    t_map = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 1 - a, a, 0], [0, (1 - a) ** 2, a * (1 - a), a]], dtype=float)
    return s_map, w_map, t_map


def _periodic_covariances(s_map, w_map, t_map, m: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """(stationary covariance just before a sample, covariances after the sample and each of the m ticks)."""
    t_m = np.linalg.matrix_power(t_map, m)
    phi = t_m @ s_map
    gamma = t_m @ w_map
    p_pre = solve_discrete_lyapunov(phi, gamma @ gamma.T)
    p = s_map @ p_pre @ s_map.T + w_map @ w_map.T
    out = [p]
    for _ in range(m):
        p = t_map @ p @ t_map.T
        out.append(p)
    return p_pre, out


def stationary_stats(config: EstimatorConfig, tick_s: float) -> EstimatorStats:
    """The stationary 1-sigma errors of ``config`` stepped every ``tick_s`` (exact for the linear model)."""
    m = _ticks_per_sample(config, tick_s)
    pos, vel_d, gps = [], [], []
    yaw = yaw_meas = 0.0
    for c, ch in enumerate(config.channels()):
        s_map, w_map, t_map = _channel_maps(ch, tick_s, m)
        _, ps = _periodic_covariances(s_map, w_map, t_map, m)
        e_var = float(np.mean([p[3, 3] for p in ps[1:]]))
        r = (t_map - np.eye(4))[3]
        d_var = float(np.mean([r @ p @ r for p in ps[:-1]])) / (tick_s * tick_s)
        if c == 3:
            yaw = math.sqrt(max(e_var, 0.0))
            yaw_meas = math.hypot(ch.bias_sigma, ch.noise_sigma)
        else:
            pos.append(math.sqrt(max(e_var, 0.0)))
            vel_d.append(d_var)
            gps.append(math.hypot(ch.bias_sigma, ch.noise_sigma))
    n_var = _velocity_noise_variance(config, tick_s, m)
    vel = tuple(math.sqrt(max(v + n_var, 0.0)) for v in vel_d)
    return EstimatorStats(tuple(pos), vel, yaw, tuple(gps), yaw_meas)  # type: ignore[arg-type]


def _velocity_noise_maps(config: EstimatorConfig, tick_s: float):
    """Linear maps of the velocity noise's state (held input, output): sample (S, W) and tick (T)."""
    beta = math.exp(-tick_s / config.velocity_noise_tau_s)
    s_map = np.array([[0.0, 0.0], [0.0, 1.0]])
    w_map = np.array([[config.velocity_noise_sigma_mps], [0.0]])
    t_map = np.array([[1.0, 0.0], [1.0 - beta, beta]])
    return s_map, w_map, t_map


def _velocity_noise_variance(config: EstimatorConfig, tick_s: float, m: int) -> float:
    s_map, w_map, t_map = _velocity_noise_maps(config, tick_s)
    _, ps = _periodic_covariances(s_map, w_map, t_map, m)
    return float(np.mean([p[1, 1] for p in ps[1:]]))


def _sqrt_psd(p: np.ndarray) -> np.ndarray:
    """A matrix L with L L^T = p for a symmetric positive semi-definite p (singular allowed)."""
    w, v = np.linalg.eigh(0.5 * (p + p.T))
    return v * np.sqrt(np.clip(w, 0.0, None))


@njit(cache=True, _nrt=False)
def _filter_ticks(
    n_ticks, g, gv, s, e, vn, a, beta, inv_dt, live, x, ground_z, on_ground, resting, rest, offset, release, out
):
    """Advance every vehicle's smoothing stages ``n_ticks`` ticks with the held inputs; write ``out``.

    ``g`` (n, 4) held measurement errors, ``gv`` (n, 3) held velocity-noise inputs; ``s``, ``e``
    (n, 4) the two stages, ``vn`` (n, 3) the velocity noise, all updated in place; ``a`` (4,) the
    stages' coefficients. ``live`` (n, 7): the model's errors -- position (3), velocity (3),
    heading. ``out`` (n, 7): the reported ones: ``live``, except for a vehicle at rest (module
    docstring; from the packed plant state ``x`` (n, 17), ENU position 0:3 and velocity 3:6,
    ``ground_z`` (n,) and ``on_ground`` (n,); empty ``x``: none rests) the value it had when it came
    to rest (``resting``, ``rest``, no velocity error), and after it left the ground ``live`` plus
    an ``offset`` decaying by ``release`` per tick.
    """
    n = g.shape[0]
    for i in range(n):
        if n_ticks > 0:
            for _ in range(n_ticks):
                for c in range(4):
                    ac = a[c]
                    s[i, c] = ac * s[i, c] + (1.0 - ac) * g[i, c]
                    e_new = ac * e[i, c] + (1.0 - ac) * s[i, c]
                    if c < 3:
                        live[i, 3 + c] = (e_new - e[i, c]) * inv_dt
                    e[i, c] = e_new
                for c in range(3):
                    vn[i, c] = beta * vn[i, c] + (1.0 - beta) * gv[i, c]
            for c in range(3):
                live[i, c] = e[i, c]
                live[i, 3 + c] += vn[i, c]
            live[i, 6] = e[i, 3]
        at_rest = x.shape[0] > 0 and (
            on_ground[i] or (x[i, 2] - ground_z[i] < REST_HEIGHT_M and abs(x[i, 5]) < REST_SPEED_MPS)
        )
        if at_rest:
            if not resting[i]:  # came to rest: the estimate stops where it is
                resting[i] = True
                for c in range(7):
                    rest[i, c] = 0.0 if 3 <= c < 6 else out[i, c]
            for c in range(7):
                out[i, c] = rest[i, c]
                offset[i, c] = rest[i, c] - live[i, c]
        else:
            resting[i] = False
            d = release**n_ticks
            for c in range(7):
                offset[i, c] *= d
                out[i, c] = live[i, c] + offset[i, c]


class Estimator:
    """Estimation errors of ``n`` vehicles (module docstring); advance with :meth:`advance_to`.

    ``rngs``: one Generator per vehicle (the only randomness). Read after advancing (every array
    with a leading vehicle axis, updated in place; read-only by convention):
    :attr:`pos_err_ned_m` (n, 3), :attr:`vel_err_ned_mps` (n, 3), :attr:`yaw_err_rad` (n,) --
    estimate minus truth -- and :attr:`gps_err_ned_m` (n, 3), :attr:`heading_meas_err_rad` (n,),
    the last measurement's errors. :attr:`stats`: the model's stationary 1-sigma figures.
    """

    def __init__(self, config: EstimatorConfig, rngs: Sequence[np.random.Generator], tick_s: float) -> None:
        self.config = config
        self.n = n = len(rngs)
        if n < 1:
            raise ValueError("Estimator: at least one vehicle")
        self.tick_s = float(tick_s)
        self._m = _ticks_per_sample(config, tick_s)
        self.stats = stationary_stats(config, tick_s)
        self._rngs = list(rngs)
        chans = config.channels()
        maps = [_channel_maps(ch, self.tick_s, self._m) for ch in chans]
        self._a_bias = np.array([s[0, 0] for s, _, _ in maps])
        self._q_bias = np.array([w[0, 0] for _, w, _ in maps])
        self._sigma_w = np.array([ch.noise_sigma for ch in chans])
        self._a = np.array([math.exp(-self.tick_s / ch.filter_tau_s) for ch in chans])
        self._beta = math.exp(-self.tick_s / config.velocity_noise_tau_s)
        self._sigma_v = config.velocity_noise_sigma_mps
        self._inv_dt = 1.0 / self.tick_s
        # Start every vehicle from the stationary distribution just before a sample.
        roots = [_sqrt_psd(_periodic_covariances(*m_, self._m)[0]) for m_ in maps]
        v_maps = _velocity_noise_maps(config, self.tick_s)
        v_root = _sqrt_psd(_periodic_covariances(*v_maps, self._m)[0])
        self._bias = np.empty((n, CHANNELS))
        self._g = np.empty((n, CHANNELS))
        self._s = np.empty((n, CHANNELS))
        self._e = np.empty((n, CHANNELS))
        self._gv = np.empty((n, 3))
        self._vn = np.empty((n, 3))
        for i, rng in enumerate(self._rngs):
            xi = rng.standard_normal(4 * CHANNELS + 2 * 3)
            for c in range(CHANNELS):
                z = roots[c] @ xi[4 * c : 4 * c + 4]
                self._bias[i, c], self._g[i, c], self._s[i, c], self._e[i, c] = z
            for c in range(3):
                self._gv[i, c], self._vn[i, c] = v_root @ xi[4 * CHANNELS + 2 * c : 4 * CHANNELS + 2 * c + 2]
        self._noise = np.empty((n, _NOISE_BLOCK, _NOISE_PER_SAMPLE))
        self._noise_used = _NOISE_BLOCK
        self._out = np.zeros((n, 7))
        self._out[:, 0:3] = self._e[:, 0:3]
        self._out[:, 3:6] = self._vn
        self._out[:, 6] = self._e[:, 3]
        self._live = self._out.copy()
        self._resting = np.zeros(n, dtype=bool)
        self.resting = self._resting
        """(n,) bool: the vehicles at rest on the ground (their estimate stands still) at this tick."""
        self._rest = np.zeros((n, 7))
        self._offset = np.zeros((n, 7))
        self._no_state = (np.zeros((0, 17)), np.zeros(0), np.zeros(0, dtype=bool))
        self._release = math.exp(-self.tick_s / config.rest_release_tau_s)
        self.pos_err_ned_m = self._out[:, 0:3]
        self.vel_err_ned_mps = self._out[:, 3:6]
        self.yaw_err_rad = self._out[:, 6]
        self.gps_err_ned_m = self._g[:, 0:3]
        self.heading_meas_err_rad = self._g[:, 3]
        self.tick = 0
        """Ticks advanced since the start."""
        self._rows: list[list[float]] | None = None
        self._applied: tuple | None = None

    @classmethod
    def seeded(cls, config: EstimatorConfig, seeds: Sequence[int], tick_s: float) -> Estimator:
        """One Generator per vehicle from its seed (``vehicle-sim run``: the run's seed + the vehicle's index)."""
        return cls(config, [np.random.default_rng([SEED_STREAM, int(s)]) for s in seeds], tick_s)

    def advance_to(self, tick: int, state=None, ground_z_m: np.ndarray | None = None) -> None:
        """Advance to ``tick`` (a no-op if already there); a measurement is sampled on every
        ``sample period / tick_s``-th tick, before that tick's smoothing.

        ``state``: the vehicles' :class:`~vehicle_sim.dynamics.PlantState` now, and ``ground_z_m``
        (n,) their ground heights (world ENU, m): who rests on the ground over these ticks (module
        docstring); None: nobody.
        """
        tick = int(tick)
        if state is None:
            x, gz, og = self._no_state
        else:
            x, gz, og = state.packed, ground_z_m, state.on_ground
        while self.tick < tick:
            phase = self.tick % self._m
            if phase == 0:
                self._sample()
            k = min(tick - self.tick, self._m - phase)
            _filter_ticks(
                k,
                self._g,
                self._gv,
                self._s,
                self._e,
                self._vn,
                self._a,
                self._beta,
                self._inv_dt,
                self._live,
                x,
                gz,
                og,
                self._resting,
                self._rest,
                self._offset,
                self._release,
                self._out,
            )
            self.tick += k
            self._rows = None

    def settle(self, state, ground_z_m: np.ndarray) -> None:
        """Apply the at-rest rule now, without advancing (``state``, ``ground_z_m`` as for
        :meth:`advance_to`): a vehicle resting on the ground at boot reports no velocity error and a
        still estimate from the first tick on."""
        _filter_ticks(
            0,
            self._g,
            self._gv,
            self._s,
            self._e,
            self._vn,
            self._a,
            self._beta,
            self._inv_dt,
            self._live,
            state.packed,
            ground_z_m,
            state.on_ground,
            self._resting,
            self._rest,
            self._offset,
            self._release,
            self._out,
        )
        self._rows = None
        self._applied = None

    def _sample(self) -> None:
        if self._noise_used == _NOISE_BLOCK:
            for i, rng in enumerate(self._rngs):
                rng.standard_normal(out=self._noise[i])
            self._noise_used = 0
        xi = self._noise[:, self._noise_used]
        self._noise_used += 1
        c = CHANNELS
        self._bias *= self._a_bias
        self._bias += self._q_bias * xi[:, 0:c]
        np.multiply(self._sigma_w, xi[:, c : 2 * c], out=self._g)
        self._g += self._bias
        np.multiply(self._sigma_v, xi[:, 2 * c : 2 * c + 3], out=self._gv)

    def apply(self, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The estimate of true (n, 3) local NED positions and velocities: truth plus the errors now.

        New arrays, computed once per tick and pair of inputs (the vehicle nodes of a batch share
        them; their rows must not be written).
        """
        cached = self._applied
        if cached is not None and cached[0] == self.tick and cached[1] is pos_ned_m and cached[2] is vel_ned_mps:
            return cached[3], cached[4]
        pos = pos_ned_m + self.pos_err_ned_m
        vel = vel_ned_mps + self.vel_err_ned_mps
        self._applied = (self.tick, pos_ned_m, vel_ned_mps, pos, vel)
        return pos, vel

    def rows(self) -> list[list[float]]:
        """Per vehicle ``[pos_err n, e, d (m), vel_err n, e, d (m/s), yaw_err (rad)]`` as Python floats, built
        once per tick (the vehicle nodes' per-tick code reads its row)."""
        rows = self._rows
        if rows is None:
            rows = self._rows = self._out.tolist()
        return rows
