"""Multi-rate simulation of n quadrotors with their onboard controllers (SPEC §2-§4).

:class:`VehicleBatch` is a pure stepping core: no clock, no I/O. Each call to
:meth:`VehicleBatch.step` advances simulated time by whole physics steps:

* physics (``dynamics.step_rk4``) and wind (``DrydenWind.step``) every step,
  at ``Rates.physics_hz``;
* the attitude controller and the mixer every ``physics_hz / attitude_hz``
  steps, the position controller every ``physics_hz / position_hz`` steps;
  their outputs are held between runs (zero-order hold). On a step where both
  run, the position controller runs first and the attitude controller uses
  its new setpoint.

Everything is batched over the vehicle axis and compiled: :meth:`step` runs
all its physics steps, controllers, wind and RK4 for every vehicle, in one
call of :func:`vehicle_sim.fused.fused_steps` (split only where the Dryden
wind checks its tuning, every 0.05 s). ``fused=False`` selects the
step-by-step path instead (one call of the batch kernels of
:mod:`vehicle_sim.control.kernels`, the wind and :func:`dynamics.step_rk4`
per step): the same per-vehicle functions, the same numbers to the bit,
kept as the reference the fused path is tested against.

Arming: a disarmed vehicle's rotors are commanded to 0 (``dynamics.step_rk4``
clips commands to the airframe's idle speed), its integrators and command
filter are reset, and on the ground it stays there. Integrators also hold while a vehicle rests on the
ground or its mixer saturates (anti-windup).

The reference (:attr:`VehicleBatch.reference`), the attitude setpoint and the
thrust setpoint being tracked are exposed for telemetry
(POSITION_TARGET_LOCAL_NED / ATTITUDE_TARGET) and for the tracking errors of
SPEC §6.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from geoframes.frames import euler_from_quat_rows
from vehicle_sim import dynamics
from vehicle_sim.airframe import Airframe
from vehicle_sim.control.gains import IBGains, PIDGains, gains_to_params
from vehicle_sim.control.gains import set_param as _set_param
from vehicle_sim.control.kernels import ControllerBank, attitude_kernel, position_kernel
from vehicle_sim.control.reference import Reference
from vehicle_sim.fused import fused_steps
from vehicle_sim.wind import DrydenWind, TurbulenceIntensity, WindConfig


class ControllerKind(Enum):
    """Onboard controller of a vehicle (SPEC §3)."""

    IB = "ib"
    PID = "pid"


@dataclass(frozen=True)
class Rates:
    """Loop rates, Hz (SPEC §2: physics >= 500, attitude >= 250, position >= 50).

    ``attitude_hz`` and ``position_hz`` must divide ``physics_hz``.
    """

    physics_hz: float = 500.0
    attitude_hz: float = 250.0
    position_hz: float = 100.0

    def divisors(self) -> tuple[int, int]:
        """Physics steps per attitude step and per position step; ValueError if not whole."""
        out = []
        for name in ("attitude_hz", "position_hz"):
            rate = getattr(self, name)
            if not (np.isfinite(rate) and rate > 0.0 and rate <= self.physics_hz):
                raise ValueError(f"Rates.{name} = {rate}: must be in (0, physics_hz = {self.physics_hz}]")
            ratio = self.physics_hz / rate
            if abs(ratio - round(ratio)) > 1e-9:
                raise ValueError(f"Rates.{name} = {rate} does not divide physics_hz = {self.physics_hz}")
            out.append(int(round(ratio)))
        return out[0], out[1]


class VehicleBatch:
    """n simulated quadrotors with their onboard controllers, stepped together.

    ``airframe``: one :class:`Airframe` for all vehicles or one per vehicle.
    ``controller``: one kind for all, or one per vehicle (each vehicle runs
    only its own). ``wind``: None for calm air (see :meth:`set_wind`).
    ``start_pos_enu_m`` (n, 3) defaults to the origin for every vehicle;
    each vehicle's ground plane is at its start height. Vehicles start at
    rest on the ground, disarmed, with a hold reference at the start point.
    ``rng`` is the only source of randomness (the wind's). ``fused=False``
    steps one physics step at a time (the reference path, see the module
    docstring; also taken by any wind model other than :class:`DrydenWind`).

    Read-only by convention, updated in place by :meth:`step` (one row per
    vehicle): ``state`` (true :class:`~vehicle_sim.dynamics.PlantState`; the
    same object throughout, updated in place, ``state.copy()`` to keep one),
    ``armed``, ``landed``, ``reference`` (what the position loop tracks),
    ``attitude_setpoint_rad`` (n, 3) and ``thrust_setpoint_n`` (n,) (what the
    position loop asks of the attitude loop, held between its runs; the
    attitude loop rebuilds them at its own rate from the reference, SPEC §3.4,
    :attr:`attitude_reference_rad`),
    ``torque_setpoint_nm`` (n, 3), ``rotor_cmd_radps`` (n, 4), ``saturated``
    (n,) (mixer), ``wind_enu_mps`` (n, 3), ``omega_gust_flu_radps`` (n, 3).
    """

    def __init__(
        self,
        airframe: Airframe | Sequence[Airframe],
        n: int,
        *,
        rng: np.random.Generator,
        controller: ControllerKind | Sequence[ControllerKind] = ControllerKind.IB,
        wind: WindConfig | None = None,
        rates: Rates = Rates(),
        start_pos_enu_m: np.ndarray | None = None,
        start_yaw_enu_rad: np.ndarray | float | None = None,
        ib_gains: IBGains | Sequence[IBGains] | None = None,
        pid_gains: PIDGains | Sequence[PIDGains] | None = None,
        fused: bool = True,
    ) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"VehicleBatch: n must be a positive integer, got {n!r}")
        n = int(n)
        self.n = n
        airframes = [airframe] * n if isinstance(airframe, Airframe) else list(airframe)
        if len(airframes) != n:
            raise ValueError(f"VehicleBatch: {len(airframes)} airframes for n = {n} vehicles")
        self.airframes: tuple[Airframe, ...] = tuple(airframes)
        self.rates = rates
        self._att_div, self._pos_div = rates.divisors()
        self.dt_s = 1.0 / rates.physics_hz
        self._step_count = 0
        self._rows: list[list[float]] = []
        self._rows_step = -1
        self._ned: tuple[np.ndarray, np.ndarray] = (np.empty((0, 3)), np.empty((0, 3)))
        self._ned_step = -1

        kinds = [controller] * n if isinstance(controller, ControllerKind) else list(controller)
        if len(kinds) != n or not all(isinstance(k, ControllerKind) for k in kinds):
            raise ValueError("VehicleBatch: controller must be a ControllerKind or one per vehicle")
        self.controller_kinds: tuple[ControllerKind, ...] = tuple(kinds)
        self._use_pid = np.array([k is ControllerKind.PID for k in kinds])

        pos0 = np.zeros((n, 3)) if start_pos_enu_m is None else np.array(start_pos_enu_m, dtype=float).reshape(n, 3)
        yaw0 = (
            np.zeros(n)
            if start_yaw_enu_rad is None
            else np.broadcast_to(np.asarray(start_yaw_enu_rad, dtype=float), (n,)).copy()
        )
        _require_finite("start_pos_enu_m", pos0)
        _require_finite("start_yaw_enu_rad", yaw0)
        self._start_pos_enu_m = pos0.copy()
        self.params = dynamics.PlantParams.from_airframes(airframes, ground_z_m=pos0[:, 2])
        self.state = dynamics.PlantState.at_rest(pos0, yaw0)
        self.armed = np.zeros(n, dtype=bool)
        self.reference = Reference.hold(pos0, yaw0)
        self.attitude_setpoint_rad = np.zeros((n, 3))
        self.attitude_setpoint_rad[:, 2] = yaw0
        self.thrust_setpoint_n = np.zeros(n)
        self.torque_setpoint_nm = np.zeros((n, 3))
        self.wind_enu_mps = np.zeros((n, 3))
        self.omega_gust_flu_radps = np.zeros((n, 3))
        self.rotor_cmd_radps = np.zeros((n, 4))
        self.saturated = np.zeros(n, dtype=bool)

        self._ib_gains = _per_vehicle(ib_gains, IBGains, n, "ib_gains")
        self._pid_gains = _per_vehicle(pid_gains, PIDGains, n, "pid_gains")
        self._bank = ControllerBank.create(
            self.params,
            self._use_pid,
            self._ib_gains,
            self._pid_gains,
            attitude_dt_s=self._att_div * self.dt_s,
            position_dt_s=self._pos_div * self.dt_s,
        )
        self._bank.reset(np.arange(n), self.attitude_rad)
        self._weight_n = self.params.mass_kg * self.params.gravity_mps2
        self._next_state = self.state.copy()

        self._fused = bool(fused)
        self._calm = np.zeros((n, 3))  # wind and gust of calm air (read only by the kernel)
        self._uvw = np.empty((n, 3))  # gust on the gust axes (kernel scratch)
        self._scratch = np.empty((n, 7, dynamics.STATE_WIDTH))  # RK4 work rows, one per vehicle
        self._no_wind_state = np.zeros((n, 1))
        self._no_noise = np.zeros((0, n, 4))
        self._no_mean = np.zeros(3)

        self._rng = rng
        self._wind: DrydenWind | None = None
        self.wind_config = WindConfig()
        if wind is not None:
            self.set_wind(wind)

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        """Simulated time since the start, s (a whole number of physics steps)."""
        return self._step_count * self.dt_s

    @property
    def step_count(self) -> int:
        return self._step_count

    def state_rows(self, *, refresh: bool = False) -> list[list[float]]:
        """``state.packed.tolist()``, built once per physics step (per-vehicle Python code reads its row).

        One conversion for the whole batch instead of one per vehicle and field; the numbers are
        the packed state's exactly. Do not modify the lists. Keyed on :attr:`step_count`, like every
        per-step cache of the nodes; ``refresh`` rebuilds it (after the state was written other than
        by :meth:`step`).
        """
        if refresh or self._rows_step != self._step_count:
            self._rows = self.state.packed.tolist()
            self._rows_step = self._step_count
        return self._rows

    def local_ned_state(self, *, refresh: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(pos_ned_m, vel_ned_mps)``, each (n, 3): every vehicle's true position about its start point
        and velocity in local NED (SPEC §1: N = y, E = x, D = -z of world ENU), once per physics step.

        New arrays every step (a row handed out earlier keeps its step's numbers); keyed and
        refreshed as :meth:`state_rows`. Rows are writable but must not be written.
        """
        if refresh or self._ned_step != self._step_count:
            st, o = self.state, self._start_pos_enu_m
            pe, ve = st.pos_enu_m, st.vel_enu_mps
            pos = np.empty((self.n, 3))
            np.subtract(pe[:, 1], o[:, 1], out=pos[:, 0])
            np.subtract(pe[:, 0], o[:, 0], out=pos[:, 1])
            np.subtract(o[:, 2], pe[:, 2], out=pos[:, 2])
            vel = np.empty((self.n, 3))
            vel[:, 0] = ve[:, 1]
            vel[:, 1] = ve[:, 0]
            np.negative(ve[:, 2], out=vel[:, 2])
            self._ned = (pos, vel)
            self._ned_step = self._step_count
        return self._ned

    @property
    def start_pos_enu_m(self) -> np.ndarray:
        """(n, 3) start points in world ENU, m (the origins of :meth:`local_ned_state`); a copy."""
        return self._start_pos_enu_m.copy()

    # ------------------------------------------------------------------ views
    @property
    def attitude_rad(self) -> np.ndarray:
        """(n, 3) measured ZYX roll, pitch, yaw of the FLU body in ENU, rad."""
        return euler_from_quat_rows(self.state.quat_wxyz)

    @property
    def attitude_reference_rad(self) -> np.ndarray:
        """(n, 3) what the attitude loop tracked at its last step: roll, pitch, yaw, rad (SPEC §3.4).

        In flat mode the flat part of the reference at that step plus the filtered feedback part;
        it equals :attr:`attitude_setpoint_rad` (the position loop's raw desired attitude, what
        ATTITUDE_TARGET reports) up to the feedback part's filter lag. A copy."""
        return self._bank.att_ref[:, :, 0].copy()

    @property
    def landed(self) -> np.ndarray:
        """(n,) bool: resting on the ground and not commanding enough thrust to climb."""
        climbing = self.armed & (self.thrust_setpoint_n > self._weight_n)
        return self.state.on_ground & ~climbing

    def landed_of(self, i: int) -> bool:
        """``landed[i]`` without building the whole array (called per vehicle per tick)."""
        return bool(self.state.on_ground[i]) and not (
            bool(self.armed[i]) and float(self.thrust_setpoint_n[i]) > float(self._weight_n[i])
        )

    @property
    def ib_gains(self) -> tuple[IBGains, ...]:
        """Per-vehicle IB gains in use."""
        return tuple(self._ib_gains)

    @property
    def pid_gains(self) -> tuple[PIDGains, ...]:
        """Per-vehicle PID gains in use."""
        return tuple(self._pid_gains)

    # ------------------------------------------------------------------ commands
    def _indices(self, index) -> np.ndarray:
        """Vehicle index (int or int sequence) -> int array; IndexError if out of range."""
        idx = np.atleast_1d(np.asarray(index))
        if idx.dtype == bool or not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"vehicle index must be an int or int array, got {index!r}")
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise IndexError(f"vehicle index {index!r} out of range for n = {self.n}")
        return idx.astype(np.intp)

    def set_armed(self, index, armed: bool) -> None:
        """Arm or disarm vehicles ``index`` (int or int array).

        Either way their integrators and command filters restart from the
        current attitude. Disarmed rotors are commanded 0.
        """
        idx = self._indices(index)
        self.armed[idx] = bool(armed)
        self._bank.reset(idx, euler_from_quat_rows(np.ascontiguousarray(self.state.quat_wxyz[idx])))
        self.saturated[idx] = False
        if not armed:
            self.rotor_cmd_radps[idx] = 0.0
            self.thrust_setpoint_n[idx] = 0.0
            self.torque_setpoint_nm[idx] = 0.0

    def set_reference(
        self,
        index,
        pos_enu_m,
        vel_enu_mps,
        acc_enu_mps2,
        yaw_enu_rad,
        yaw_rate_enu_radps=0.0,
        jerk_enu_mps3=0.0,
        snap_enu_mps4=0.0,
    ) -> None:
        """Set what vehicles ``index`` track (world ENU; acceleration without gravity).

        ``index``: int or int array; each value broadcasts to the selected
        vehicles ((3,) or (k, 3) vectors, scalar or (k,) yaw). The jerk and
        snap (m/s^3, m/s^4) feed the flat attitude references (SPEC §3.4):
        give them with the acceleration they are the derivatives of. Raises
        ValueError (and changes nothing) if any value is not finite.
        """
        idx = self._indices(index)
        k = idx.shape[0]
        pos = np.broadcast_to(np.asarray(pos_enu_m, dtype=float), (k, 3))
        vel = np.broadcast_to(np.asarray(vel_enu_mps, dtype=float), (k, 3))
        acc = np.broadcast_to(np.asarray(acc_enu_mps2, dtype=float), (k, 3))
        jerk = np.broadcast_to(np.asarray(jerk_enu_mps3, dtype=float), (k, 3))
        snap = np.broadcast_to(np.asarray(snap_enu_mps4, dtype=float), (k, 3))
        yaw = np.broadcast_to(np.asarray(yaw_enu_rad, dtype=float), (k,))
        yaw_rate = np.broadcast_to(np.asarray(yaw_rate_enu_radps, dtype=float), (k,))
        for name, value in (
            ("pos_enu_m", pos),
            ("vel_enu_mps", vel),
            ("acc_enu_mps2", acc),
            ("jerk_enu_mps3", jerk),
            ("snap_enu_mps4", snap),
            ("yaw_enu_rad", yaw),
            ("yaw_rate_enu_radps", yaw_rate),
        ):
            _require_finite(name, value)
        ref = self.reference
        ref.pos_enu_m[idx] = pos
        ref.vel_enu_mps[idx] = vel
        ref.acc_enu_mps2[idx] = acc
        ref.jerk_enu_mps3[idx] = jerk
        ref.snap_enu_mps4[idx] = snap
        ref.yaw_enu_rad[idx] = yaw
        ref.yaw_rate_enu_radps[idx] = yaw_rate

    def set_gains(self, index: int, ib: IBGains | None = None, pid: PIDGains | None = None) -> None:
        """Replace vehicle ``index``'s IB and/or PID gains; effective from the next control step."""
        i = int(index)
        if ib is not None:
            self._ib_gains[i] = ib
            self._bank.set_ib_gains(i, ib)
        if pid is not None:
            self._pid_gains[i] = pid
            self._bank.set_pid_gains(i, pid)

    def params_of(self, index: int) -> dict[str, float]:
        """Flat ``{name: value}`` view of vehicle ``index``'s gains and limits (names in gains.py)."""
        return gains_to_params(self._ib_gains[int(index)], self._pid_gains[int(index)])

    def set_param(self, index: int, name: str, value: float) -> float:
        """Set one gain/limit of vehicle ``index`` by parameter name; returns the value now in force.

        Raises KeyError for an unknown name, ValueError for a bad value
        (nothing changes then).
        """
        i = int(index)
        ib, pid = _set_param(self._ib_gains[i], self._pid_gains[i], name, value)
        self.set_gains(i, ib=ib, pid=pid)
        return self.params_of(i)[name]

    def set_wind(self, config: WindConfig) -> None:
        """Change the wind for the whole batch, live (e.g. from a parameter write).

        Calm air (no turbulence, no mean wind) before the first windy config
        costs nothing; afterwards the gust states carry on (see
        :meth:`DrydenWind.reconfigure`). Randomness comes from the batch's ``rng``.
        """
        calm = config.intensity is TurbulenceIntensity.NONE and config.mean_speed_mps == 0.0
        if self._wind is None:
            if not calm:
                spans = np.array([a.rotor_span_m for a in self.airframes])
                self._wind = DrydenWind(config, self.n, self.dt_s, self._rng, spans)
        else:
            self._wind.reconfigure(config)
        if calm and self._wind is None:
            self.wind_enu_mps[:] = 0.0
            self.omega_gust_flu_radps[:] = 0.0
        self.wind_config = config

    # ------------------------------------------------------------------ stepping
    def step(self, n_steps: int = 1) -> None:
        """Advance ``n_steps`` physics steps, running each controller at its own rate.

        One compiled call runs them all (:mod:`vehicle_sim.fused`), split only
        where the Dryden wind checks its tuning (every 0.05 s); the
        step-by-step path (``fused=False``) gives the same numbers.
        """
        n_steps = int(n_steps)
        wind = self._wind
        if not self._fused or not (wind is None or type(wind) is DrydenWind):
            self._step_stepwise(n_steps)
            return
        while n_steps > 0:
            if wind is not None and wind.turbulent:
                alt = airspeed = None
                if wind.retune_due():
                    st = self.state
                    alt = np.maximum(st.pos_enu_m[:, 2] - self.params.ground_z_m, 0.0)
                    airspeed = wind.airspeed_mps(st.vel_enu_mps)
                k, noise = wind.begin_steps(n_steps, alt, airspeed)
                w_state, coef, mean, cos_h, sin_h, heading = wind.kernel_arrays()
                self._fused_call(
                    k,
                    True,
                    w_state,
                    noise,
                    coef,
                    mean,
                    cos_h,
                    sin_h,
                    heading,
                    np.empty((self.n, 3)),
                    np.empty((self.n, 3)),
                )
            else:
                k = n_steps
                if wind is None:
                    w_vel, w_gust = self._calm, self._calm
                else:  # mean wind only
                    w_vel = np.ascontiguousarray(np.broadcast_to(wind.mean_wind_enu_mps, (self.n, 3)))
                    w_gust = np.zeros((self.n, 3))
                self._fused_call(
                    k,
                    False,
                    self._no_wind_state,
                    self._no_noise,
                    self._no_wind_state,
                    self._no_mean,
                    1.0,
                    0.0,
                    0.0,
                    w_vel,
                    w_gust,
                )
            n_steps -= k

    def _fused_call(self, k, dryden, w_state, noise, coef, mean, cos_h, sin_h, heading, w_vel, w_gust) -> None:
        b, p, st, ref = self._bank, self.params, self.state, self.reference
        fused_steps(
            k,
            self._step_count,
            self._pos_div,
            self._att_div,
            b.use_pid,
            b.flat_ff,
            self.armed,
            self.saturated,
            st.packed,
            st.on_ground,
            ref.pos_enu_m,
            ref.vel_enu_mps,
            ref.acc_enu_mps2,
            ref.yaw_enu_rad,
            ref.jerk_enu_mps3,
            ref.snap_enu_mps4,
            b.ib_pos,
            b.ib_pos_chi,
            b.pid_pos,
            b.pid_pos_chi,
            b.mass_kg,
            b.limits,
            b.gravity_mps2,
            b.position_dt_s,
            b.ib_att,
            b.fcoef,
            b.filt,
            b.att_ref,
            b.ib_att_chi,
            b.pid_att,
            b.pid_att_chi,
            b.inertia_jr,
            b.mixer,
            b.motor_tau_s,
            b.rotor_prev,
            b.attitude_dt_s,
            self.thrust_setpoint_n,
            self.attitude_setpoint_rad,
            b.fb,
            self.torque_setpoint_nm,
            self.rotor_cmd_radps,
            p.mass_kg,
            p.inertia_kgm2,
            p.thrust_coeff,
            p.arm_length_m,
            p.drag_coeff,
            p.rotor_inertia_kgm2,
            p.rotor_speed_max_radps,
            p.motor_time_constant_s,
            p.drag_coeff_body,
            p.rot_damping_nms,
            p.ground_z_m,
            p.gravity_mps2,
            self.dt_s,
            dryden,
            w_state,
            noise,
            coef,
            mean,
            cos_h,
            sin_h,
            heading,
            w_vel,
            w_gust,
            self._uvw,
            self._scratch,
        )
        self._step_count += k
        if self._wind is not None:
            self.wind_enu_mps = w_vel
            self.omega_gust_flu_radps = w_gust

    def _step_stepwise(self, n_steps: int) -> None:
        """The reference path: one compiled call per controller run, wind step and RK4 step."""
        for _ in range(n_steps):
            k = self._step_count
            if k % self._pos_div == 0:
                self._position_step()
            if k % self._att_div == 0:
                self._attitude_step()
            wind = gust = None
            if self._wind is not None:
                st = self.state
                alt = np.maximum(st.pos_enu_m[:, 2] - self.params.ground_z_m, 0.0)
                sample = self._wind.step(alt, self._wind.airspeed_mps(st.vel_enu_mps), self.attitude_rad[:, 2])
                self.wind_enu_mps = wind = sample.vel_enu_mps
                self.omega_gust_flu_radps = gust = sample.omega_gust_flu_radps
            new = dynamics.step_rk4(
                self.state, self.rotor_cmd_radps, self.params, self.dt_s, wind, gust, out=self._next_state
            )
            self.state.packed[:] = new.packed  # the state object is updated in place
            self.state.on_ground[:] = new.on_ground
            self._step_count = k + 1

    def _position_step(self) -> None:
        b = self._bank
        ref = self.reference
        position_kernel(
            b.use_pid,
            self.armed,
            self.state.on_ground,
            self.saturated,
            self.state.packed,
            ref.pos_enu_m,
            ref.vel_enu_mps,
            ref.acc_enu_mps2,
            ref.yaw_enu_rad,
            b.ib_pos,
            b.ib_pos_chi,
            b.pid_pos,
            b.pid_pos_chi,
            b.mass_kg,
            b.limits,
            b.gravity_mps2,
            b.position_dt_s,
            self.thrust_setpoint_n,
            self.attitude_setpoint_rad,
            b.fb,
        )

    def _attitude_step(self) -> None:
        b = self._bank
        ref = self.reference
        attitude_kernel(
            b.use_pid,
            b.flat_ff,
            self.armed,
            self.state.on_ground,
            self.saturated,
            self.state.packed,
            self.attitude_setpoint_rad,
            b.fb,
            ref.acc_enu_mps2,
            ref.jerk_enu_mps3,
            ref.snap_enu_mps4,
            (self._step_count % self._pos_div) * self.dt_s,
            b.gravity_mps2,
            b.mass_kg,
            b.ib_att,
            b.fcoef,
            b.filt,
            b.att_ref,
            b.ib_att_chi,
            b.pid_att,
            b.pid_att_chi,
            b.inertia_jr,
            b.mixer,
            b.motor_tau_s,
            b.rotor_prev,
            b.attitude_dt_s,
            self.torque_setpoint_nm,
            self.rotor_cmd_radps,
        )


def _per_vehicle(value, cls, n: int, name: str) -> list:
    if value is None:
        return [cls()] * n
    if isinstance(value, cls):
        return [value] * n
    out = list(value)
    if len(out) != n or not all(isinstance(v, cls) for v in out):
        raise ValueError(f"VehicleBatch: {name} must be one {cls.__name__} or one per vehicle")
    return out


def _require_finite(name: str, value: np.ndarray) -> None:
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name}: NaN or infinite values are not accepted ({np.asarray(value).tolist()})")
