"""The vehicle node: one simulated autopilot driving one vehicle of a :class:`VehicleBatch`.

A :class:`VehicleNode` owns the autopilot-side state of vehicle ``index``
(mode, arming, estimator start-up, home, the external setpoint, failsafes)
and wires it to the MAVLink services around it (:mod:`vehicle_sim.services`:
commands, setpoints, parameters, missions, time sync, telemetry), to the
lockstep gate (:mod:`vehicle_sim.lockstep`) and to the behaviours of its
autonomous modes (:mod:`vehicle_sim.behaviours`); docs/architecture.md
draws the whole. It talks MAVLink through one or more
:class:`~vehicle_sim.mavlink.session.LinkSession`. It never steps the
physics: the runtime (:mod:`vehicle_sim.runtime`) steps the shared batch and
calls, for every node, :meth:`VehicleNode.handle_inbound` (drain links),
:meth:`VehicleNode.before_step` (write the reference the controllers track)
and :meth:`VehicleNode.after_step` (state machine, telemetry) -- so N nodes
can share one process and one batch, each with its own links.

Every autopilot difference is asked of the personality
(:class:`~vehicle_sim.autopilots.base.Personality`); this module has no
``if autopilot == ...``.

Frames: the batch is world ENU; the vehicle's local NED frame has its origin
at the spawn point (= home at boot, the EKF origin), converted once here
(SPEC §1). Time: ``t_s`` is simulated seconds since boot; ``time_boot_ms``
and ``time_usec`` in messages are simulated.

State estimate (SPEC §7.1): with an :class:`~vehicle_sim.estimator.Estimator`, what the
autopilot knows of its state is an estimate -- the true state plus the estimation error -- and
everything it reports in its local frame (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE's
heading) and decides on (holds, take-off points, home, the smoother's state) is that estimate.
The controllers fly on it: they see only reference-minus-state errors, so the reference written
into the batch is the autopilot's shifted by minus the estimation error (position, velocity,
heading). Ground contact (the land detector) and the physics stay true. Without an estimator
the estimate is the true state.

Reference generation (what the controllers are given each position step):
the commanded target is passed through a smoother -- per axis, position
axes approach the target with ``v = v_ff + K (p_cmd - p_ref)`` saturated at
the personality's speed limits (PX4 ``MPC_XY_VEL_MAX`` ... / ArduPilot
``WPNAV_SPEED`` ...), velocity-only axes integrate a position reference kept
within a leash of the true position, acceleration-only axes track the true
state with the acceleration as feed-forward, uncommanded axes hold. A smooth
trajectory with consistent feed-forward (the formation coordinator's) passes
through unchanged apart from a sub-centimetre lag. A personality whose
autopilot shapes its external targets itself (ArduPilot GUIDED: its motion
limits carry a :class:`~vehicle_sim.autopilots.base.TargetShaping`) has them
shaped by :func:`~vehicle_sim.refsmooth.shape_translation` under its limits
instead (SPEC §7.2); what POSITION_TARGET_LOCAL_NED then reports, the target
as received or the reference, the personality says
(:meth:`~vehicle_sim.autopilots.base.Personality.reports_received_target`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from geoframes.frames import enu_to_ned, wrap_pi_one
from geoframes.geodesy import (
    GeodeticPoint,
    ecef_from_geodetic,
    enu_from_geodetic,
    enu_rotation_from_ecef,
    geodetic_from_ecef,
)
from mavwire.enums import (
    AttitudeTargetTypemask,
    MavCmd,
    MavComponent,
    MavFrame,
    MavLandedState,
    MavMissionResult,
    MavResult,
    MavSeverity,
    MavState,
    MavSysStatusSensor,
    MavType,
    PositionTargetTypemask,
)
from vehicle_sim.autopilots.base import (
    Autopilot,
    Behaviour,
    LocalSetpointFields,
    Mode,
    Refusal,
    SetpointLossAction,
    SetpointTarget,
    VehicleView,
)
from vehicle_sim.estimator import Estimator
from vehicle_sim.mavlink.codec import Inbound, MessageSpec
from vehicle_sim.mavlink.params import ParamDef, ParamKind, ParamSetError
from vehicle_sim.mavlink.protocol import MESSAGE_NAMES
from vehicle_sim.mavlink.session import LinkSession
from vehicle_sim.mavlink.streams import StreamSchedule
from vehicle_sim.mavlink.transport import Peer
from vehicle_sim.refsmooth import (
    FLAT_ORDER,
    FLAT_SMOOTHER_OMEGA_RADPS,
    VELOCITY_LEASH_M,
    ensure_compiled,
    flat_smoother_gains,
    shape_translation,
    smooth_rows,
)
from vehicle_sim.sim import VehicleBatch
from vehicle_sim.wind import TurbulenceIntensity, WindConfig

_TURBULENCE_LEVEL = {
    TurbulenceIntensity.NONE: 0,
    TurbulenceIntensity.LIGHT: 1,
    TurbulenceIntensity.MODERATE: 2,
    TurbulenceIntensity.SEVERE: 3,
}
_TURBULENCE_BY_LEVEL = {level: intensity for intensity, level in _TURBULENCE_LEVEL.items()}

log = logging.getLogger(__name__)

_SETPOINT_MESSAGES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"})
"""The setpoints lockstep counts (and, pipelined, applies at their window's start)."""

SETPOINT_STREAM_MAX_GAP_S = 0.5
"""External setpoints count as a stream while the last one is at most this old (the >= 2 Hz rule)."""
LANDED_CONFIRM_S = 0.5
#: Off the ground for less than this long, and lower than LANDED_HOP_HEIGHT_M, is a hop, not a
#: take-off: the landed timer keeps running (see ``_update_flight_state``), s.
LANDED_HOP_S = 0.3
LANDED_HOP_HEIGHT_M = 0.05
TAKEOFF_MIN_ALT_M = 0.5
MAX_TAKEOFF_ALT_M = 10_000.0
"""Take-off altitudes further than this from home are refused (corrupt or hostile COMMAND_LONG)."""
RTL_HOME_RADIUS_M = 1.0
MAX_STREAM_RATE_HZ = 200.0
GPS_FIX_TYPE_3D = 3
GPS_HDOP = 0.7
GPS_VDOP = 1.1
"""Dilutions of precision GPS_RAW_INT reports (eph/epv are DOP x 100): PX4's simulated GPS's."""
GPS_SATELLITES = 10
"""Satellites in view (PX4 SITL ``SIM_GPS_USED``, ArduPilot SITL ``SIM_GPS1_NUMSATS`` defaults)."""
PERFECT_ACCURACY_MM = 1
"""GPS_RAW_INT h_acc/v_acc/vel_acc of the perfect state: the fields' resolution (0 reads as unknown)."""
ESTIMATOR_REPORTS = frozenset({"ESTIMATOR_STATUS", "EKF_STATUS_REPORT"})
"""The estimator reports of PX4 and ArduPilot; a personality sends its own (Autopilot.estimator_report_message)."""
_INNOVATION_GATE = 5.0
# ESTIMATOR_STATUS_FLAGS (common) = EKF_STATUS_FLAGS (ardupilotmega), the bits used here.
_EKF_ATTITUDE, _EKF_VELOCITY_HORIZ, _EKF_VELOCITY_VERT, _EKF_POS_HORIZ_REL = 1, 2, 4, 8
_EKF_POS_HORIZ_ABS, _EKF_POS_VERT_ABS, _EKF_CONST_POS_MODE = 16, 32, 128
_EKF_PRED_POS_HORIZ_REL, _EKF_PRED_POS_HORIZ_ABS = 256, 512


class _Accuracy(NamedTuple):
    """Accuracy figures the vehicle reports (GPS_RAW_INT, ESTIMATOR_STATUS), from the estimator's model."""

    h_acc_mm: int
    v_acc_mm: int
    vel_acc_mmps: int
    hdg_acc_degE5: int
    pos_horiz_m: float
    pos_vert_m: float

    @classmethod
    def of(cls, estimator: Estimator | None) -> _Accuracy:
        """h_acc: the raw fix's horizontal 1-sigma radius; v_acc: the estimate's vertical 1-sigma (the
        altitude sent is the estimate's); vel_acc: the estimate's horizontal speed 1-sigma;
        ESTIMATOR_STATUS: the estimate's horizontal radius and vertical sigma (SPEC §7.1)."""
        if estimator is None:
            mm = PERFECT_ACCURACY_MM
            return cls(mm, mm, mm, 0, mm / 1000.0, mm / 1000.0)
        st = estimator.stats

        def mm(value_m: float) -> int:
            return max(PERFECT_ACCURACY_MM, int(round(value_m * 1000.0)))

        return cls(
            mm(st.gps_horizontal_drms_m),
            mm(st.pos_sigma_ned_m[2]),
            mm(st.vel_horizontal_drms_mps),
            int(round(math.degrees(st.yaw_sigma_rad) * 1e5)),
            st.pos_horizontal_drms_m,
            st.pos_sigma_ned_m[2],
        )


@dataclass(frozen=True)
class NodeConfig:
    """Static configuration of one vehicle node."""

    sysid: int
    home: GeodeticPoint
    """Geodetic position of the spawn point (home and EKF origin), alt AMSL."""
    origin_delay_s: float
    """Simulated seconds after boot until the estimator has an origin (position valid)."""
    ready_delay_s: float
    """Simulated seconds after boot until pre-arm checks pass."""
    compid: int = int(MavComponent.AUTOPILOT1)
    wind: WindConfig | None = None
    """Wind the batch was built with (reported as read-only SIM_WIND_* parameters)."""
    lockstep_window_s: float | None = None
    """Lockstep with the ground station (``vehicle-sim run --lockstep``): while setpoints stream, the
    vehicle expects one setpoint per window (the ground station's setpoint period) and is never
    stepped past the instant it needs the next one (see :meth:`VehicleNode.lockstep_limit_s`);
    None: free-running."""
    lockstep_pipeline: int = 0
    """Lockstep: windows by which each setpoint (after the first of a stream) is applied later than
    the window it answers (``vehicle-sim run --lockstep-pipeline``). 0: the vehicle stops at every
    window's end until the ground station answered it (the two sides take turns); P > 0: it
    simulates up to P windows on while the ground station computes (the two run at once; every
    setpoint is P windows late, always the same windows: the run stays repeatable)."""


class _Snapshot(NamedTuple):
    """State of one vehicle at one physics step as its autopilot estimates it (the true state plus the
    estimation error, SPEC §7.1), MAVLink frames (a tuple: built per vehicle per step)."""

    pos_ned: np.ndarray
    """(3,) local NED position, m; writable but never written (the smoother reads it as is)."""
    vel_ned: np.ndarray
    roll_frd: float
    pitch_frd: float
    yaw_ned: float
    rates_frd: tuple[float, float, float]
    true_pos_ned: np.ndarray
    """(3,) the true local NED position (the same array as ``pos_ned`` without an estimator)."""
    true_vel_ned: np.ndarray
    true_yaw_ned: float


_ATTITUDE_TARGET_RATES_IGNORED = int(
    AttitudeTargetTypemask.BODY_ROLL_RATE_IGNORE
    | AttitudeTargetTypemask.BODY_PITCH_RATE_IGNORE
    | AttitudeTargetTypemask.BODY_YAW_RATE_IGNORE
)
_MAV_FRAME_LOCAL_NED = int(MavFrame.LOCAL_NED)
_IGNORE_POSITION = int(
    PositionTargetTypemask.X_IGNORE | PositionTargetTypemask.Y_IGNORE | PositionTargetTypemask.Z_IGNORE
)
_IGNORE_VELOCITY = int(
    PositionTargetTypemask.VX_IGNORE | PositionTargetTypemask.VY_IGNORE | PositionTargetTypemask.VZ_IGNORE
)
_IGNORE_ACCELERATION = int(
    PositionTargetTypemask.AX_IGNORE | PositionTargetTypemask.AY_IGNORE | PositionTargetTypemask.AZ_IGNORE
)
_IGNORE_YAW = int(PositionTargetTypemask.YAW_IGNORE | PositionTargetTypemask.YAW_RATE_IGNORE)
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False  # shared by the per-tick commands: read-only


_KERNELS_READY = False


def _compile_kernels_once() -> None:
    """Compile the node's own numba kernel before any loop runs (see refsmooth.ensure_compiled)."""
    global _KERNELS_READY
    if not _KERNELS_READY:
        ensure_compiled()
        _KERNELS_READY = True


_F64 = np.dtype(np.float64)


def _kernel_vec(a) -> np.ndarray:
    """``a`` as the smoother kernel was compiled for (writable C-contiguous float64), copied only if it is not."""
    if type(a) is np.ndarray and a.dtype is _F64 and a.flags.writeable and a.flags.c_contiguous:
        return a
    return np.array(a, dtype=np.float64)


class _RefState:
    """Smoother state in local NED, as one row of :func:`~vehicle_sim.refsmooth.smooth_rows`'s arrays: the
    first stage (``pos``, ``vel``, ``acc``, ``yaw``, ``yaw_rate``), the jerk/snap stage (``flat``, SPEC
    §3.4), which starts at rest on the first stage, and ``out`` (5, 3): the reference of this tick, rows
    position to snap."""

    __slots__ = ("stage_pos", "stage_vel", "stage_acc", "yaw_row", "yaw_rate_row", "flat", "first_out", "out_rows")

    def __init__(self, pos, vel, acc, yaw: float, yaw_rate: float) -> None:
        self.stage_pos = np.array(pos, dtype=float).reshape(1, 3)
        self.stage_vel = np.array(vel, dtype=float).reshape(1, 3)
        self.stage_acc = np.array(acc, dtype=float).reshape(1, 3)
        self.yaw_row = np.array([float(yaw)])
        self.yaw_rate_row = np.array([float(yaw_rate)])
        self.flat = np.zeros((1, FLAT_ORDER, 3))
        self.flat[0, 0], self.flat[0, 1], self.flat[0, 2] = self.stage_pos[0], self.stage_vel[0], self.stage_acc[0]
        self.first_out = np.zeros((1, 3, 3))
        self.out_rows = tuple(self.flat[:, k].copy() for k in range(FLAT_ORDER))  # (1, 3) each

    @property
    def pos(self) -> np.ndarray:
        return self.stage_pos[0]

    @property
    def vel(self) -> np.ndarray:
        return self.stage_vel[0]

    @property
    def acc(self) -> np.ndarray:
        return self.stage_acc[0]

    @property
    def yaw(self) -> float:
        return float(self.yaw_row[0])

    @property
    def yaw_rate(self) -> float:
        return float(self.yaw_rate_row[0])

    @property
    def out(self) -> np.ndarray:
        """(5, 3) the reference of this tick: position, velocity, acceleration, jerk, snap (a new array)."""
        return np.concatenate(self.out_rows)


class VehicleNode:
    """One simulated autopilot (see module docstring). Not thread-safe; driven by the runtime loop."""

    def __init__(
        self,
        batch: VehicleBatch,
        index: int,
        autopilot: Autopilot,
        sessions: list[LinkSession],
        config: NodeConfig,
        estimator: Estimator | None = None,
    ) -> None:
        _compile_kernels_once()
        self.batch = batch
        self.index = int(index)
        self.estimator = estimator
        """The batch's estimation errors (row ``index`` is this vehicle's; SPEC §7.1), None: the state
        estimate is the true state."""
        if estimator is not None:
            if estimator.n != batch.n:
                raise ValueError(f"VehicleNode: estimator of {estimator.n} vehicles for a batch of {batch.n}")
            estimator.settle(batch.state, batch.params.ground_z_m)  # at rest on the ground from boot
        self._steps_per_tick = self._steps_per_position_update()
        self.ref_written: tuple[list[float], list[float], list[float], float, float] | None = None
        """With an estimator: the reference of the last tick, local NED of the estimate, as written (shifted)."""
        self.ref_yaw_offset_rad = 0.0
        """With an estimator: the heading error the last tick's reference was shifted by."""
        self.ap = personality
        self.config = config
        self.sysid = config.sysid
        self.compid = config.compid
        self._boot_t_s = batch.t_s
        self.spawn_enu_m = batch.state.pos_enu_m[self.index].tolist()
        """The spawn point (origin of the local NED frame), world ENU, m (a list of three floats)."""
        self._spawn_is_start = self.spawn_enu_m == batch.start_pos_enu_m[self.index].tolist()
        self._dt_position_s = batch.dt_s * self._steps_per_position_update()
        af = batch.airframes[self.index]
        self._thrust_max_n = 4.0 * af.thrust_coeff_n_s2 * af.rotor_speed_max_radps**2
        """Full thrust of the four rotors (ATTITUDE_TARGET thrust is a fraction of it), N."""
        self._snapshot: _Snapshot | None = None
        self._smooth_cmd: SetpointTarget | None = None
        self._smooth_cmd_arrays: tuple[np.ndarray, np.ndarray, np.ndarray] = (_ZERO3, _ZERO3, _ZERO3)
        self._flat_gains = flat_smoother_gains(FLAT_SMOOTHER_OMEGA_RADPS, self._dt_position_s)
        # One row of smooth_rows's arrays (the command's, the limits', the scratch).
        self._sm_cmd = np.full((3, 1, 3), np.nan)  # position, velocity, acceleration
        self._sm_age = np.full(1, np.nan)
        self._sm_yaw = np.full(2, np.nan)  # yaw, yaw rate
        self._sm_limits = np.zeros((1, 3))
        self._sm_yaw_max = np.zeros(1)
        self._sm_actual = np.zeros((2, 1, 3))  # position, velocity
        self._sm_hold = np.zeros(1, dtype=np.bool_)
        self._sm_shaped = np.zeros(1, dtype=np.bool_)
        self._sm_rows = np.zeros(1, dtype=np.int64)
        self._sm_scratch = np.zeros((SMOOTH_SCRATCH_ROWS, 3))
        self._sm_pin = np.zeros(3, dtype=np.bool_)
        self._external_cmd: SetpointTarget | None = None
        """The external target the reference followed at the last position step (None: the
        behaviour's own command, or disarmed)."""
        self._limit_arrays: tuple[MotionLimits, LimitArrays] | None = None
        """The personality's motion limits as the behaviours take them, for the limits they were made of."""
        home = config.home
        self.origin_ecef = ecef_from_geodetic(home.lat_deg, home.lon_deg, home.alt_m)
        """The EKF origin (the spawn point), ECEF, m."""
        self.rot_enu_from_ecef = enu_rotation_from_ecef(home.lat_deg, home.lon_deg)
        """(3, 3) rotation from ECEF to the origin's ENU."""
        self._snapshot_step = -1
        self._view_key: tuple | None = None
        self._view: VehicleView | None = None
        self._links = [
            _LinkState(s, streams=StreamSchedule(dict(autopilot.default_stream_rates_hz()))) for s in sessions
        ]
        self._add_sim_params()
        self._apply_tilt_limit()

        self.mode: Mode = personality.boot_mode()
        self.armed = False
        self.origin_set = config.origin_delay_s <= 0.0
        self.estimator_ready = config.ready_delay_s <= 0.0 and self.origin_set
        self.home_geo = config.home
        self.home_ned = np.zeros(3)
        self.home_set = self.estimator_ready
        """Home is set once the position estimate is valid (SPEC §7: never before arming is allowed)."""
        self.target: SetpointTarget | None = None
        self._last_setpoint_t_s = -math.inf
        self.lockstep: LockstepGate | None = (
            None
            if config.lockstep_window_s is None
            else LockstepGate(config.lockstep_window_s, config.lockstep_pipeline)
        )
        """Lockstep with the ground station (None: free-running)."""
        self._hold_ned = self.pos_ned().copy()
        self._takeoff_target_ned: np.ndarray | None = None
        self._guided_takeoff = False
        self.rtl_phase = RtlPhase.CLIMB
        self._landed_since_t_s: float | None = None
        self._last_landed_t_s: float | None = None
        self._armed_t_s = 0.0
        self._flown_since_arm = False
        self.failsafe = False
        """A failsafe chose the current mode (HEARTBEAT reports the system CRITICAL)."""
        self._gcs_heard_t_s: float | None = None
        """Simulated time of the last ground-station heartbeat (None: never heard one)."""
        self._gcs_lost = False
        yaw = self.yaw_ned()
        p = self.pos_ned()
        self._ref = _RefState(p.copy(), np.zeros(3), np.zeros(3), yaw, 0.0)
        self._ref_yaw_cmd = yaw

        self.telemetry = Telemetry(self)
        services = (
            CommandService(self),
            SetpointService(self),
            self._params,
            MissionService(),
            TimesyncService(lambda: self.t_s),
            self.telemetry,
        )
        self._handlers: dict[str, Handler] = {"HEARTBEAT": self._on_heartbeat}
        for service in services:
            self._handlers.update(service.handlers())

    # ================================================================== state views
    # ================================================================== state views
    @property
    def t_s(self) -> float:
        """Simulated seconds since this node booted."""
        return self.batch.t_s - self._boot_t_s

    def _snap(self) -> _Snapshot:
        """True state of this vehicle in MAVLink frames, computed once per physics step (scalar maths)."""
        step = self.batch.step_count
        if self._snapshot is not None and self._snapshot_step == step:
            return self._snapshot
        # One tolist() of the whole state per step, shared by every node (VehicleBatch.state_rows).
        # No snapshot yet (or dropped to re-read a state written in place): rebuild the rows too.
        refresh = self._snapshot is None
        rows = self.batch.state_rows(refresh=refresh)
        w, x, y, z, om0, om1, om2 = rows[self.index][6:13]
        # ZYX Euler of the FLU body in ENU, then SPEC §1: roll kept, pitch negated, yaw_ned = pi/2 - yaw_enu.
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        yaw_enu = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        true_yaw = math.pi - (math.pi - (math.pi / 2.0 - yaw_enu)) % (2.0 * math.pi)
        if self._spawn_is_start:  # the batch's local NED arrays are about this vehicle's spawn point
            pos_all, vel_all = self.batch.local_ned_state(refresh=refresh)
            pos, vel = pos_all[self.index], vel_all[self.index]
        else:
            pe0, pe1, pe2, ve0, ve1, ve2 = rows[self.index][:6]
            sp = self.spawn_enu_m
            pos, vel = np.array([pe1 - sp[1], pe0 - sp[0], sp[2] - pe2]), np.array([ve1, ve0, -ve2])
        est = self.estimator
        if est is None:
            snap = _Snapshot(pos, vel, roll, -pitch, true_yaw, (om0, -om1, -om2), pos, vel, true_yaw)
        else:  # what the autopilot believes: truth plus the estimation error (SPEC §7.1)
            tick = step // self._steps_per_tick
            if est.tick != tick:
                est.advance_to(tick, self.batch.state, self.batch.params.ground_z_m)
            yaw = true_yaw + est.rows()[self.index][6]
            if self._spawn_is_start:
                est_pos_all, est_vel_all = est.apply(pos_all, vel_all)
                est_pos, est_vel = est_pos_all[self.index], est_vel_all[self.index]
            else:
                est_pos, est_vel = pos + est.pos_err_ned_m[self.index], vel + est.vel_err_ned_mps[self.index]
            snap = _Snapshot(
                est_pos,
                est_vel,
                roll,
                -pitch,
                math.pi - (math.pi - yaw) % (2.0 * math.pi),
                (om0, -om1, -om2),
                pos,
                vel,
                true_yaw,
            )
        self._snapshot = snap
        self._snapshot_step = step
        return snap

    def pos_ned(self) -> np.ndarray:
        """(3,) estimated local NED position, m (relative to the spawn point; the true one with no
        estimator). A fresh copy."""
        return self._snap().pos_ned.copy()

    def vel_ned(self) -> np.ndarray:
        """(3,) estimated NED velocity, m/s."""
        return self._snap().vel_ned.copy()

    def yaw_ned(self) -> float:
        """Estimated heading, rad from north, clockwise, (-pi, pi]."""
        return self._snap().yaw_ned

    def snapshot(self) -> _Snapshot:
        """The state of this step as the autopilot estimates it (:class:`_Snapshot`; its arrays are
        not to be written)."""
        return self._snap()

    def est_row(self) -> list[float] | None:
        """This vehicle's estimation error now (:meth:`Estimator.rows`), None without an estimator."""
        est = self.estimator
        if est is None:
            return None
        tick = self.batch.step_count // self._steps_per_tick
        if est.tick != tick:
            est.advance_to(tick, self.batch.state, self.batch.params.ground_z_m)
        return est.rows()[self.index]

    def _true_height_m(self) -> float:
        """True height above the ground plane, m (what ground contact depends on)."""
        return float(self.batch.state.pos_enu_m[self.index, 2] - self.batch.params.ground_z_m[self.index])

    @property
    def landed(self) -> bool:
        return self.batch.landed_of(self.index)

    def view(self) -> VehicleView:
        """What the personality sees now (positions shared with the step's snapshot: read-only arrays).

        Asked several times per tick (failsafe checks), so one view is reused until the physics
        steps or a field it shows changes.
        """
        key = (
            self.batch.step_count,
            self.armed,
            self.mode,
            self.origin_set,
            self.estimator_ready,
            self._last_setpoint_t_s,
            self._boot_t_s,
            id(self.home_geo),
        )
        if self._view_key == key:
            return self._view
        snap = self._snap()
        t = self.t_s
        pos, vel = snap.pos_ned.view(), snap.vel_ned.view()
        pos.flags.writeable = False  # the snapshot's numbers, read-only for the personality
        vel.flags.writeable = False
        self._view_key = key
        self._view = view = VehicleView(
            t_s=t,
            armed=self.armed,
            landed=self.landed,
            origin_set=self.origin_set,
            estimator_ready=self.estimator_ready,
            mode=self.mode,
            pos_ned_m=pos,
            vel_ned_mps=vel,
            yaw_ned_rad=snap.yaw_ned,
            home_alt_amsl_m=float(self.home_geo.alt_m),
            setpoint_stream_alive=t - self._last_setpoint_t_s <= SETPOINT_STREAM_MAX_GAP_S,
        )
        return view

    @property
    def sessions(self) -> list[LinkSession]:
        """The node's links."""
        return [ls.session for ls in self.links]

    def link_stats(self):
        """Per-link receive/drop counters (signature rejections, bad CRC, ...)."""
        return [ls.session.stats() for ls in self.links]

    # ================================================================== parameters
    def _add_sim_params(self) -> None:
        """Append controller gains (from the batch) and wind (read-only) to the personality's parameters."""
        defs = [
            ParamDef(
                name,
                ParamKind.REAL32,
                float(value),
                description="controller gain/limit",
                on_set=lambda v, n=name: self._set_gain(n, v),
            )
            for name, value in self.batch.params_of(self.index).items()
        ]
        defs.extend(self._wind_param_defs(self.config.wind))
        self.ap.add_params(defs)

    def _set_gain(self, name: str, value: float) -> None:
        try:
            self.batch.set_param(self.index, name, value)
        except KeyError as exc:
            raise ValueError(f"unknown gain {name}") from exc

    def _apply_tilt_limit(self) -> None:
        """Fly with the smaller of the controllers' ``CTL_TILT_MAX`` and the autopilot's tilt limit.

        The parameter store keeps ``CTL_TILT_MAX`` as set; the batch gets the limit in force. Called
        at start-up and after every parameter write (either may have changed).
        """
        own_rad = self.ap.params.get("CTL_TILT_MAX")
        in_force_rad = min(own_rad, self.ap.motion_limits().tilt_max_rad)
        if self.batch.params_of(self.index)["CTL_TILT_MAX"] != in_force_rad:
            self.batch.set_param(self.index, "CTL_TILT_MAX", in_force_rad)

    def _wind_param_defs(self, wind) -> list[ParamDef]:
        """SIM_WIND_SPD / SIM_WIND_DIR / SIM_WIND_TURB: the wind, settable live.

        The wind belongs to the whole batch (every vehicle of a ``--count``
        process shares it), so setting it on one vehicle changes it for all.
        """
        speed = wind.mean_speed_mps if wind is not None else 0.0
        direction = wind.mean_from_deg if wind is not None else 0.0
        level = _TURBULENCE_LEVEL[wind.intensity] if wind is not None else 0
        return [
            ParamDef(
                "SIM_WIND_SPD",
                ParamKind.REAL32,
                speed,
                0.0,
                100.0,
                "Mean wind speed, m/s",
                on_set=lambda v: self._set_wind(mean_speed_mps=float(v)),
            ),
            ParamDef(
                "SIM_WIND_DIR",
                ParamKind.REAL32,
                direction,
                -360.0,
                360.0,
                "Mean wind direction it blows FROM, deg from north",
                on_set=lambda v: self._set_wind(mean_from_deg=float(v)),
            ),
            ParamDef(
                "SIM_WIND_TURB",
                ParamKind.INT32,
                level,
                0,
                3,
                "Dryden turbulence: 0 none, 1 light, 2 moderate, 3 severe",
                on_set=lambda v: self._set_wind(intensity=_TURBULENCE_BY_LEVEL[int(v)]),
            ),
        ]

    def _set_wind(self, **change) -> None:
        """Replace fields of the batch's wind (SPEC §4) and apply it at once."""
        current = self.batch.wind_config
        self.batch.set_wind(dataclasses.replace(current, **change))

    # ================================================================== loop hooks
    def handle_inbound(self) -> None:
        """Drain every link and act on what arrived (never raises on bad input)."""
        gate = self.lockstep
        for ls in self.links:
            for msg, peer in ls.session.receive():
                handler = self._handlers.get(msg.name)
                if handler is None:
                    continue
                if not self._addressed_to_us(msg):
                    continue
                if gate is not None:
                    if msg.name in _SETPOINT_MESSAGES:
                        gate.setpoint(
                            self.batch.t_s,
                            lambda h=handler, m=msg, s=ls, p=peer: self._handle(h, m, s, p),
                            self._align_streams,
                        )
                        continue
                    if gate.takes_commands():  # held: see LockstepGate.command
                        gate.command(
                            self.batch.t_s,
                            self.lockstep_limit_s(),
                            self._dt_position_s,
                            lambda h=handler, m=msg, s=ls, p=peer: self._handle(h, m, s, p),
                        )
                        continue
                self._handle(handler, msg, ls, peer)

    def _handle(self, handler, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        try:
            handler(msg, ls, peer)
        except Exception:  # noqa: BLE001 - one bad message must not stop the vehicle
            log.exception("vehicle %d: error handling %s", self.sysid, msg.name)

    def _addressed_to_us(self, msg: Inbound) -> bool:
        f = msg.fields
        ts = f.get("target_system")
        if ts is not None and ts not in (0, self.sysid):
            return False
        tc = f.get("target_component")
        if tc is not None and tc not in (0, self.compid):
            return False
        return True

    def before_step(self) -> None:
        """Compute the command of the current behaviour and write the smoothed reference into the batch."""
        if self.lockstep is not None:  # the setpoints whose window began
            self.lockstep.apply_due_setpoints(self.batch.t_s)
        dt = self._dt_position_s
        if not self.armed:
            p = self.pos_ned()
            self._ref = _RefState(p, np.zeros(3), np.zeros(3), self.yaw_ned(), 0.0)
            self._hold_ned = p.copy()
            self._external_cmd = None
        else:
            cmd, limits = self._behaviour_command()
            self._smooth(cmd, limits, dt)
        ref = self._ref
        p, v, a, j, s = ref.out.tolist()  # the jerk/snap stage's reference of this tick (SPEC §3.4)
        if not math.isfinite(sum(p) + sum(v) + sum(a) + sum(j) + sum(s) + ref.yaw + ref.yaw_rate):
            # NaN/inf anywhere; cannot happen from validated inputs; never feed NaN.
            log.error(
                "vehicle %d: non-finite reference %s; holding", self.sysid, (*p, *v, *a, *j, *s, ref.yaw, ref.yaw_rate)
            )
            pos = self.pos_ned()
            self._ref = ref = _RefState(pos, np.zeros(3), np.zeros(3), self.yaw_ned(), 0.0)
            p, v, a, j, s = pos.tolist(), [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3
        # Written in place (the Reference rows are the batch's documented mutable state; the checks
        # VehicleBatch.set_reference does are done above, at a fraction of the cost per tick).
        out = self.batch.reference
        i = self.index
        sp = self.spawn_enu_m
        yaw = ref.yaw
        if self.estimator is not None:
            # The controllers fly on the estimate (SPEC §7.1): they see only errors, reference minus
            # state, so tracking the reference shifted by minus the estimation error from the true
            # state is tracking the reference from the estimate. The acceleration, jerk and snap
            # (feed-forward) and the yaw rate are the same in both frames.
            self.ref_written = (p, v, a, ref.yaw, ref.yaw_rate)
            e = self.est_row()
            self.ref_yaw_offset_rad = e[6]
            if self.estimator.resting[i]:
                # At rest the estimate stands still (no velocity error): written as truth +
                # (reference - estimate), a reference on the estimate (a vehicle holding on the
                # ground) is the true state to the bit, as without an estimator, and cannot lift it.
                snap = self._snap()
                tp, ep = snap.true_pos_ned.tolist(), snap.pos_ned.tolist()
                p = [tp[0] + (p[0] - ep[0]), tp[1] + (p[1] - ep[1]), tp[2] + (p[2] - ep[2])]
                yaw = snap.true_yaw_ned + wrap_pi_one(ref.yaw - snap.yaw_ned)
            else:
                p = [p[0] - e[0], p[1] - e[1], p[2] - e[2]]
                yaw = ref.yaw - e[6]
            v = [v[0] - e[3], v[1] - e[4], v[2] - e[5]]
        row = out.pos_enu_m[i]
        row[0], row[1], row[2] = p[1] + sp[0], p[0] + sp[1], sp[2] - p[2]
        row = out.vel_enu_mps[i]
        row[0], row[1], row[2] = v[1], v[0], -v[2]
        row = out.acc_enu_mps2[i]
        row[0], row[1], row[2] = a[1], a[0], -a[2]
        row = out.jerk_enu_mps3[i]
        row[0], row[1], row[2] = j[1], j[0], -j[2]
        row = out.snap_enu_mps4[i]
        row[0], row[1], row[2] = s[1], s[0], -s[2]
        out.yaw_enu_rad[i] = wrap_pi_one(math.pi / 2.0 - yaw)
        out.yaw_rate_enu_radps[i] = -ref.yaw_rate

    def _steps_per_position_update(self) -> int:
        rates = self.batch.rates
        return max(1, int(round(rates.physics_hz / rates.position_hz)))

    def after_step(self) -> None:
        """Advance the state machine (estimator, take-off/landing, failsafes) and send due telemetry."""
        gate = self.lockstep
        if gate is not None and gate.holds_commands:
            gate.apply_due_commands(self.batch.t_s)
        self._update_estimator()
        self._update_flight_state()
        self._params.send_queued()
        self.telemetry.send_due()
        if gate is not None:
            if gate.t0_s is not None and self._flies_by_itself():
                # Flying by itself (e.g. PX4 armed in HOLD before the switch to OFFBOARD): the stream's
                # windows end here and the next setpoint starts new ones. Kept, they would be behind the
                # vehicle when it takes setpoints again, and it would wait lockstep_release_wall_s (0.25 s
                # wall) for a release.
                gate.release()
            if gate.window_ended(self.batch.t_s):
                self.telemetry.report_time()

    # ================================================================== lockstep
    def lockstep_limit_s(self) -> float:
        """Batch time (s) this vehicle may be stepped to in lockstep; ``inf`` when it is not held.

        Lockstep (``NodeConfig.lockstep_window_s`` = W, ``lockstep_pipeline`` = P) makes the
        simulator wait for the ground station instead of flying on without it, so that a fast or
        loaded run sees the setpoints at the same simulated instants as a real-time one. The first
        setpoint of a stream is applied at once; the windows ``[t0 + jW, t0 + (j+1)W]`` lie on the
        grid of whole windows (``t0`` a multiple of W), the first the one it arrived in; at each
        window's end the vehicle reports its time, and the ground station answers with the next
        setpoint. Setpoint ``k`` (``k >= 1``) answers window ``k``'s start and is applied at the
        start of window ``k + P``. With ``r`` setpoints received
        the vehicle may run to ``t0 + (r + P) W``, the start of the window that needs the next one.
        Not held: lockstep off, no setpoint since the last release (:meth:`lockstep_release`), or
        armed in a mode that flies by itself (land, return, hold: the ground station need not
        stream then).
        """
        if self._lockstep_t0_s is None or self._flies_by_itself():
            return math.inf
        return (
            self._lockstep_t0_s + (self._lockstep_count + self.config.lockstep_pipeline) * self.config.lockstep_window_s
        )

    def _flies_by_itself(self) -> bool:
        """Armed in a mode that takes no setpoints (land, return, hold): lockstep does not hold it."""
        return self.armed and not self.ap.accepts_setpoints_in(self.mode)

    def lockstep_release(self) -> None:
        """Stop holding this vehicle until the next setpoint (the ground station stopped streaming).

        Setpoints still queued are applied at their windows' starts as the vehicle runs on.
        """
        if self.lockstep is not None:
            self.lockstep.release()

    def _align_streams(self, t0_s: float, window_s: float) -> None:
        """A lockstep stream began at ``t0_s``: telemetry at the windows' ends, where it doubles as the time report."""
        for ls in self.links:
            # From t0: a 25 Hz stream in the stream's even windows whichever window it began in
            # (which depends on when the ground station started streaming, in wall time).
            ls.streams.align(t0_s, window_s)

    def report_time(self) -> None:
        """SYSTEM_TIME now, unless a time-stamped message already went out at this instant
        (:meth:`vehicle_sim.services.telemetry.Telemetry.report_time`)."""
        self.telemetry.report_time()

    # ================================================================== estimator
    def _update_estimator(self) -> None:
        """Estimator start-up in the firmware's order (SPEC §7): origin set, then position valid and armable.

        With the origin the local position exists (LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
        GPS_GLOBAL_ORIGIN). Home (HOME_POSITION), the position health bits of SYS_STATUS and the
        pre-arm checks follow together, when the position estimate becomes valid: a ground station
        that waits for a good global position and a home (MAVSDK's health) can arm at once.
        """
        t = self.t_s
        telemetry = self.telemetry
        if not self.origin_set and t >= self.config.origin_delay_s:
            self.origin_set = True
            telemetry.statustext(MavSeverity.INFO, self.ap.estimator_texts()[0])
            telemetry.send_all(telemetry.gps_global_origin())
        if not self.estimator_ready and self.origin_set and t >= self.config.ready_delay_s:
            self.estimator_ready = True
            self.home_set = True
            self.home_ned = self.pos_ned()
            self.home_geo = self.geodetic_of_ned(self.home_ned)
            telemetry.send_all(telemetry.home_position())
            telemetry.statustext(MavSeverity.INFO, self.ap.estimator_texts()[1])

    def geodetic_of_ned(self, pos_ned: np.ndarray) -> GeodeticPoint:
        """Local NED (about the origin) -> geodetic, through ECEF (WGS-84, geoframes.geodesy)."""
        enu = (float(pos_ned[1]), float(pos_ned[0]), -float(pos_ned[2]))
        r = self.rot_enu_from_ecef  # ecef = origin + R^T enu
        ecef = self.origin_ecef + r[0] * enu[0] + r[1] * enu[1] + r[2] * enu[2]
        lat, lon, alt = geodetic_from_ecef(ecef)
        return GeodeticPoint(float(lat), float(lon), float(alt))

    def ned_of_geodetic(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        """Geodetic (deg, deg, m AMSL) -> (3,) local NED about the origin, m."""
        return enu_to_ned(enu_from_geodetic(lat_deg, lon_deg, alt_amsl_m, self.config.home))

    # ================================================================== modes and arming
    def _set_mode(self, mode: Mode, *, announce: bool = True) -> None:
        if mode is self.mode:
            return
        self.mode = mode
        self._hold_ned = self.pos_ned().copy()
        self._guided_takeoff = False
        self.failsafe = False
        self._takeoff_target_ned = None
        if not self.ap.remembers_setpoints_outside_mode():
            self.target = None  # ArduPilot: entering GUIDED starts from "hold here"
        if mode.behaviour is Behaviour.RTL:
            self.rtl_phase = RtlPhase.CLIMB
        if mode.behaviour is Behaviour.TAKEOFF:
            _, alt, _ = self.ap.takeoff(self.view(), math.nan)
            self._takeoff_target_ned = self._takeoff_point(alt)
        if announce:
            log.info("vehicle %d: mode %s", self.sysid, mode.name)

    def _takeoff_point(self, alt_above_home_m: float) -> np.ndarray:
        p = self.pos_ned()
        return np.array([p[0], p[1], self.home_ned[2] - max(alt_above_home_m, TAKEOFF_MIN_ALT_M)])

    def request_mode(self, mode: Mode) -> Refusal | None:
        """Switch to ``mode`` unless the personality refuses it now (the refusal then)."""
        refusal = self.ap.mode_refusal(mode, self.view())
        if refusal is None:
            self._set_mode(mode)
        return refusal

    def arm(self) -> Refusal | None:
        """Arm unless the personality refuses it now (the refusal then); home moves to where it arms."""
        if self.armed:
            return None
        refusal = self.ap.arm_refusal(self.view())
        if refusal is not None:
            return refusal
        self.armed = True
        self.batch.set_armed(self.index, True)
        self._armed_t_s = self.t_s
        self._flown_since_arm = False
        self._landed_since_t_s = None
        self._hold_ned = self.pos_ned().copy()
        p = self.pos_ned()
        self._ref = _RefState(p, np.zeros(3), np.zeros(3), self.yaw_ned(), 0.0)
        # Home moves to where the vehicle arms (both autopilots do this).
        self.home_ned = p.copy()
        self.home_geo = self.geodetic_of_ned(p)
        self.telemetry.send_all(self.telemetry.home_position())
        self.telemetry.statustext(MavSeverity.INFO, "Armed")
        return None

    def disarm(self, reason: str) -> None:
        """Disarm (``reason`` is told in the STATUSTEXT) and take the personality's mode after disarming."""
        if not self.armed:
            return
        self.armed = False
        self.batch.set_armed(self.index, False)
        self._takeoff_target_ned = None
        self._guided_takeoff = False
        self.telemetry.statustext(MavSeverity.INFO, f"Disarmed ({reason})")
        self._set_mode(self.ap.mode_after_disarm(self.mode))

    # ================================================================== what the services ask for
    def start_takeoff(self, alt_above_home_m: float, mode: Mode | None) -> None:
        """Take off to ``alt_above_home_m`` (at least TAKEOFF_MIN_ALT_M) above where the vehicle is: in
        ``mode``, or inside the current mode when the personality gives None (ArduPilot: a take-off
        inside GUIDED, which owns the vehicle until it is airborne)."""
        target = self._takeoff_point(alt_above_home_m)
        if mode is None:
            self._guided_takeoff = True
            self.target = None
        else:
            self._set_mode(mode)
        self._takeoff_target_ned = target

    def hold_at(self, mode: Mode, pos_ned_m: np.ndarray) -> None:
        """Switch to ``mode`` (a hold) and hold ``pos_ned_m`` ((3,) local NED, m) instead of where the vehicle is."""
        self._set_mode(mode)
        self._hold_ned = pos_ned_m

    def set_home(self, home_ned_m: np.ndarray, home_geo: GeodeticPoint) -> None:
        """Home is ``home_ned_m`` ((3,) local NED, m), ``home_geo`` the same point in geodetic coordinates."""
        self.home_ned = home_ned_m
        self.home_geo = home_geo
        self.home_set = True

    def take_setpoint(self, target: SetpointTarget) -> None:
        """An external setpoint the personality accepted: the target to follow, where the mode takes one."""
        self._last_setpoint_t_s = self.t_s
        if not self.ap.accepts_setpoints_in(self.mode) and not self.ap.remembers_setpoints_outside_mode():
            return
        if self._guided_takeoff:
            if self.landed:
                return  # ArduPilot: the take-off owns the vehicle until it is airborne
            self._guided_takeoff = False  # a target in the air replaces the take-off
            self._takeoff_target_ned = None
        self.target = target

    def _on_heartbeat(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        """A ground station's HEARTBEAT (as the personality recognises one): the link is alive."""
        if not self.ap.is_gcs_heartbeat(msg.src_system, int(msg.fields.get("type", -1))):
            return
        self._gcs_heard_t_s = self.t_s
        if self._gcs_lost:
            self._gcs_lost = False  # the failsafe's mode stays; the ground station takes over again
            self.telemetry.statustext(MavSeverity.INFO, "GCS connection regained")

    # ================================================================== flight state machine
    def _update_flight_state(self) -> None:
        if not self.armed:
            self._landed_since_t_s = None
            return
        t = self.t_s
        landed = self.landed
        if landed:
            self._last_landed_t_s = t
        if not landed:
            # A land detector's hysteresis: in turbulence a landed vehicle hops off the ground for
            # a few milliseconds now and then; only LANDED_HOP_S off it (or a real climb) counts as
            # airborne, otherwise it could never stay landed long enough to disarm. Nor has a hop
            # "flown": a vehicle armed on the ground whose thrust wavers about its weight (holding
            # a ground-level setpoint while the others arm) would be disarmed as "landed" after
            # COM_DISARM_LAND instead of waiting for the pre-flight delay, as PX4 does.
            # Ground contact is physical: the hop's height is the true one (an estimate drifting a few
            # centimetres since arming must not turn a hop into a take-off).
            hop = (
                self._last_landed_t_s is not None
                and t - self._last_landed_t_s < LANDED_HOP_S
                and self._true_height_m() < LANDED_HOP_HEIGHT_M
            )
            if not hop:
                self._flown_since_arm = True
                self._landed_since_t_s = None
        elif self._landed_since_t_s is None:
            self._landed_since_t_s = t
        landed_for = 0.0 if self._landed_since_t_s is None else t - self._landed_since_t_s

        behaviour = self.effective_behaviour()
        limits = self.ap.motion_limits()
        if behaviour is Behaviour.TAKEOFF and self._takeoff_target_ned is not None:
            err = abs(self.pos_ned()[2] - self._takeoff_target_ned[2])
            ref_done = abs(self._ref.pos[2] - self._takeoff_target_ned[2]) < 1e-3
            if ref_done and err < limits.takeoff_acceptance_m:
                target = self._takeoff_target_ned.copy()
                self._takeoff_target_ned = None
                if self._guided_takeoff:
                    self._guided_takeoff = False
                    self.target = SetpointTarget.hold_at(target, self._ref.yaw, t)
                else:
                    self._set_mode(self.ap.mode_after_takeoff())
                self._hold_ned = target
                self.telemetry.statustext(MavSeverity.INFO, "Takeoff complete")

        if behaviour is Behaviour.EXTERNAL and self.target is not None and not self.failsafe:
            action = self.ap.setpoint_loss(self.target, t)
            if action is SetpointLossAction.STOP_MOTION:
                self.target = SetpointTarget.stop(self.yaw_ned(), t)
            elif action is not SetpointLossAction.NONE:
                behaviour_next = {
                    SetpointLossAction.HOLD: Behaviour.HOLD,
                    SetpointLossAction.LAND: Behaviour.LAND,
                    SetpointLossAction.RTL: Behaviour.RTL,
                }[action]
                self._set_mode(self.ap.mode_for(behaviour_next))
                self._failsafe = True
                self._statustext(MavSeverity.CRITICAL, f"Failsafe: setpoints lost, {behaviour_next.value} activated")

        self._check_gcs_loss(t)

        after_landing_s, preflight_s = self.ap.auto_disarm_delays_s()
        if landed and landed_for >= LANDED_CONFIRM_S:
            landing = behaviour in (Behaviour.LAND, Behaviour.RTL) or self._flown_since_arm
            if landing and after_landing_s > 0 and landed_for >= LANDED_CONFIRM_S + after_landing_s:
                self._disarm("landed")
            elif (
                not self._flown_since_arm
                and preflight_s > 0
                and landed_for >= preflight_s
                and behaviour is not Behaviour.TAKEOFF
            ):
                self._disarm("auto preflight disarming")

    def _check_gcs_loss(self, t: float) -> None:
        """Data-link loss failsafe (PX4 NAV_DLL_ACT, ArduPilot FS_GCS_ENABLE): armed, once per loss."""
        if self._gcs_heard_t_s is None or self._gcs_lost:
            return
        action = self.ap.gcs_loss(t - self._gcs_heard_t_s)
        if action in (SetpointLossAction.NONE, SetpointLossAction.STOP_MOTION):
            return
        self._gcs_lost = True
        behaviour_next = {
            SetpointLossAction.HOLD: Behaviour.HOLD,
            SetpointLossAction.LAND: Behaviour.LAND,
            SetpointLossAction.RTL: Behaviour.RTL,
        }[action]
        self._set_mode(self.ap.mode_for(behaviour_next))
        self.failsafe = True
        self.telemetry.statustext(
            MavSeverity.CRITICAL, f"Failsafe: GCS connection lost, {behaviour_next.value} activated"
        )

    def effective_behaviour(self) -> Behaviour:
        """What the vehicle does now: its mode's behaviour, or a take-off inside it."""
        if self._guided_takeoff:
            return Behaviour.TAKEOFF
        return self.mode.behaviour

    def _behaviour_command(self):
        """(target in local NED with NaN = free, speed limits) for the current behaviour."""
        limits = self.ap.motion_limits()
        behaviour = self.effective_behaviour()
        if behaviour is Behaviour.EXTERNAL and self.target is not None and self.ap.accepts_setpoints_in(self.mode):
            on_ground_hold = self.landed and not self.ap.setpoints_lift_off()
            if not on_ground_hold:
                return self.target, (h, up, down)
        if self.landed:
            p = self.pos_ned()
            return SetpointTarget(p, zero3, zero3, math.nan, math.nan), (h, up, down)
        return SetpointTarget(self._hold_ned.copy(), zero3, zero3, math.nan, math.nan), (limits.cruise_mps, up, down)

    def _land_command(self, xy_ned: np.ndarray, limits):
        alt = self.home_ned[2] - self.pos_ned()[2]
        speed = limits.down_mps if alt > 10.0 else limits.land_down_mps
        if self.landed:
            # Touched down: keep asking for the descent, as PX4's land detector spools the motors
            # down once it sees ground contact. Holding the ground height instead leaves the thrust
            # near the weight, and in turbulence every downward gust lifts the vehicle off again,
            # so it never stays landed long enough to disarm.
            p = self.pos_ned()
            return (
                SetpointTarget(
                    np.array([p[0], p[1], math.nan]), np.array([0.0, 0.0, speed]), np.zeros(3), math.nan, math.nan
                ),
                (limits.cruise_mps, 0.0, speed),
            )
        pos = np.array([xy_ned[0], xy_ned[1], math.nan])
        vel = np.array([0.0, 0.0, speed])
        return SetpointTarget(pos, vel, np.zeros(3), math.nan, math.nan), (limits.cruise_mps, limits.up_mps, speed)

    def _rtl_command(self, limits):
        p = self.pos_ned()
        home = self.home_ned
        horiz_dist = float(np.hypot(*(p[:2] - home[:2])))
        zero3 = np.zeros(3)
        if self._rtl_phase is RtlPhase.CLIMB:
            if horiz_dist < RTL_HOME_RADIUS_M or self.landed:
                self._rtl_phase = RtlPhase.LAND
            elif p[2] <= self._rtl_climb_z(limits) + 0.3:
                self._rtl_phase = RtlPhase.RETURN
            else:
                tgt = np.array([self._hold_ned[0], self._hold_ned[1], self._rtl_climb_z(limits)])
                return SetpointTarget(tgt, zero3, zero3, math.nan, math.nan), (
                    limits.cruise_mps,
                    limits.up_mps,
                    limits.down_mps,
                )
        if self._rtl_phase is RtlPhase.RETURN:
            if horiz_dist < RTL_HOME_RADIUS_M * 0.3:
                self._rtl_phase = RtlPhase.LAND
            else:
                tgt = np.array([home[0], home[1], self._rtl_climb_z(limits)])
                return SetpointTarget(tgt, zero3, zero3, math.nan, math.nan), (
                    limits.cruise_mps,
                    limits.up_mps,
                    limits.down_mps,
                )
        return self._land_command(home, limits)

    def _rtl_climb_z(self, limits) -> float:
        return min(self._hold_ned[2], self.home_ned[2] - limits.rtl_alt_m)

    # ================================================================== reference smoother
    def _smooth(self, cmd: SetpointTarget, limits: tuple[float, float, float], dt: float) -> None:
        """Advance the reference one position step toward ``cmd`` (module docstring, "Reference generation").

        Position axes: desired velocity ``v_ff + min(K |e|, sqrt(a |e|)) sign(e)`` (stops without
        overshoot under the acceleration limit); velocity axes: the commanded velocity; both
        saturated at the speed limits, and the reference velocity changes at most
        ``ACCEL_LIMIT`` per second, so the reference is always flyable. An external target of a
        personality with a :class:`~vehicle_sim.autopilots.base.TargetShaping` is shaped instead
        (SPEC §7.2), its age counted from its ``received_t_s``. While the vehicle is on the ground the
        horizontal reference stays where it is (vertical lift-off first). Then the jerk/snap stage
        (:func:`~vehicle_sim.refsmooth.smooth_flat`, SPEC §3.4) gives the reference the controllers fly.
        All of it is :func:`~vehicle_sim.refsmooth.smooth_rows` with one row (the batch smoother of
        ``formation_mc`` calls the same kernel).
        """
        h_max, up_max, down_max = limits
        ref = self._ref
        snap = self._snap()
        hold_xy = bool(self.batch.state.on_ground[self.index])  # landed implies on the ground
        # Writable float64 arrays only (the snapshot's are): a read-only array (a shared zero) is another
        # numba type, and each new type compiles the kernel again mid-flight (ensure_compiled covers this one).
        # An external target stays the same object for several ticks: its arrays are checked once.
        if cmd is not self._smooth_cmd:
            self._smooth_cmd = cmd
            self._smooth_cmd_arrays = (
                _kernel_vec(cmd.pos_ned_m),
                _kernel_vec(cmd.vel_ned_mps),
                _kernel_vec(cmd.acc_ned_mps2),
            )
        cmd_pos, cmd_vel, cmd_acc = self._smooth_cmd_arrays
        external = cmd is self.target
        self._external_cmd = cmd if external else None
        shaping = self.ap.motion_limits().target_shaping if external else None
        if shaping is None:
            smooth_translation(
                ref.pos,
                ref.vel,
                cmd_pos,
                cmd_vel,
                cmd_acc,
                snap.pos_ned,
                snap.vel_ned,
                hold_xy,
                float(h_max),
                float(up_max),
                float(down_max),
                ACCEL_LIMIT_XY_MPS2,
                ACCEL_LIMIT_Z_MPS2,
                SMOOTHER_GAIN_PER_S,
                VELOCITY_LEASH_M,
                float(dt),
                new_pos,
                new_vel,
                new_acc,
            )
        else:  # the personality's own shaping of its external target (SPEC §7.2)
            lim = shaping
            shape_translation(
                ref.pos,
                ref.vel,
                ref.acc,
                cmd_pos,
                cmd_vel,
                cmd_acc,
                self.t_s - cmd.received_t_s,
                lim.target_timeout_s,
                snap.pos_ned,
                snap.vel_ned,
                hold_xy,
                lim.speed_xy_mps,
                lim.speed_up_mps,
                lim.speed_down_mps,
                lim.accel_xy_mps2,
                lim.accel_z_mps2,
                lim.jerk_xy_mps3,
                lim.jerk_z_mps3,
                VELOCITY_LEASH_M,
                float(dt),
                new_pos,
                new_vel,
                new_acc,
            )
        ref.pos = new_pos
        ref.vel = new_vel
        ref.acc = new_acc
        # Yaw.
        yaw_max = self.ap.motion_limits().yaw_rate_radps
        if math.isfinite(cmd.yaw_ned_rad):
            e = wrap_pi_one(float(cmd.yaw_ned_rad) - ref.yaw)
            rate = min(max(YAW_GAIN_PER_S * e, -yaw_max), yaw_max)
            if abs(rate * dt) > abs(e):
                rate = e / dt
        elif math.isfinite(cmd.yaw_rate_ned_radps):
            rate = min(max(cmd.yaw_rate_ned_radps, -yaw_max), yaw_max)
        else:
            rate = 0.0
        ref.yaw = wrap_pi_one(float(ref.yaw + rate * dt))
        ref.yaw_rate = rate

    # ================================================================== commands
    def _on_command_long(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        f = msg.fields
        params = [float(f[f"param{i}"]) for i in range(1, 8)]
        self._handle_command(int(f["command"]), params, None, msg, ls, peer)

    def _on_command_int(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        f = msg.fields
        params = [float(f[f"param{i}"]) for i in range(1, 5)]
        # x, y: lat/lon * 1e7 (global frames) or local x/y * 1e4.
        params += [float(f["x"]), float(f["y"]), float(f["z"])]
        self._handle_command(int(f["command"]), params, int(f["frame"]), msg, ls, peer)

    def _ack(self, ls: _LinkState, msg: Inbound, command: int, result: MavResult, text: str = "") -> None:
        if text:
            self._statustext(MavSeverity.WARNING if result is not MavResult.ACCEPTED else MavSeverity.INFO, text)
        ls.session.send(
            MessageSpec(
                "COMMAND_ACK",
                {
                    "command": command,
                    "result": int(result),
                    "progress": 0,
                    "result_param2": 0,
                    "target_system": msg.src_system,
                    "target_component": msg.src_component,
                },
            )
        )

    def _handle_command(
        self, command: int, p: list[float], int_frame: int | None, msg: Inbound, ls: _LinkState, peer: Peer
    ) -> None:
        try:
            cmd = MavCmd(command)
        except ValueError:
            self._ack(ls, msg, command, MavResult.UNSUPPORTED)
            return
        handler = {
            MavCmd.COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            MavCmd.DO_SET_MODE: self._cmd_set_mode,
            MavCmd.NAV_TAKEOFF: self._cmd_takeoff,
            MavCmd.NAV_LAND: self._cmd_land,
            MavCmd.NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            MavCmd.NAV_LOITER_UNLIM: self._cmd_loiter,
            MavCmd.DO_REPOSITION: self._cmd_reposition,
            MavCmd.DO_SET_HOME: self._cmd_set_home,
            MavCmd.SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            MavCmd.GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            MavCmd.REQUEST_MESSAGE: self._cmd_request_message,
            MavCmd.REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
        }.get(cmd)
        if handler is None:
            self._ack(ls, msg, command, MavResult.UNSUPPORTED)
            return
        result, text, after = handler(p, int_frame, ls)
        self._ack(ls, msg, command, result, text)
        if after is not None:
            ls.session.send(after)

    def _cmd_arm_disarm(self, p, _frame, _ls):
        if p[0] == 1.0:
            refusal = self._arm()
        elif p[0] == 0.0:
            forced = self.ap.force_disarm(p[1])
            refusal = self.ap.disarm_refusal(self.view(), forced)
            if refusal is None:
                self._disarm("forced" if forced else "commanded")
        else:
            refusal = Refusal(MavResult.DENIED, "")
        return (MavResult.ACCEPTED, "", None) if refusal is None else (refusal.result, refusal.text, None)

    def _cmd_set_mode(self, p, _frame, _ls):
        if not all(math.isfinite(v) for v in p[:3]):
            return MavResult.DENIED, "", None
        mode = self.ap.decode_mode(int(p[0]), int(p[1]), int(p[2]))
        if mode is None:
            r = self.ap.unknown_mode_refusal()
            return r.result, r.text, None
        r = self.request_mode(mode)
        return (MavResult.ACCEPTED, "", None) if r is None else (r.result, r.text, None)

    def _on_heartbeat(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        if not self.ap.is_gcs_heartbeat(msg.src_system, int(msg.fields.get("type", -1))):
            return
        self._gcs_heard_t_s = self.t_s
        if self._gcs_lost:
            self._gcs_lost = False  # the failsafe's mode stays; the ground station takes over again
            self._statustext(MavSeverity.INFO, "GCS connection regained")

    def _on_set_mode(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        mode = self.ap.decode_heartbeat_custom(int(msg.fields["custom_mode"]))
        if mode is None:
            r = self.ap.unknown_mode_refusal()
            if r.text:
                self._statustext(MavSeverity.WARNING, r.text)
            return
        r = self.request_mode(mode)
        if r is not None and r.text:
            self._statustext(MavSeverity.WARNING, r.text)

    def _cmd_takeoff(self, p, _frame, _ls):
        view = self.view()
        if not math.isnan(p[6]) and not abs(p[6] - view.home_alt_amsl_m) <= MAX_TAKEOFF_ALT_M:
            return MavResult.DENIED, "Takeoff: altitude out of range", None  # hostile or corrupt input
        refusal, alt, mode = self.ap.takeoff(view, p[6])
        if refusal is not None:
            return refusal.result, refusal.text, None
        target = self._takeoff_point(alt)
        if mode is None:
            self._guided_takeoff = True  # ArduPilot: a take-off inside GUIDED
            self.target = None
        else:
            self._set_mode(mode)
        self._takeoff_target_ned = target
        return MavResult.ACCEPTED, "", None

    def _cmd_land(self, p, _frame, _ls):
        r = self.request_mode(self.ap.mode_for(Behaviour.LAND))
        return (MavResult.ACCEPTED, "", None) if r is None else (r.result, r.text, None)

    def _cmd_rtl(self, p, _frame, _ls):
        r = self.request_mode(self.ap.mode_for(Behaviour.RTL))
        return (MavResult.ACCEPTED, "", None) if r is None else (r.result, r.text, None)

    def _cmd_loiter(self, p, _frame, _ls):
        r = self.request_mode(self.ap.mode_for(Behaviour.HOLD))
        return (MavResult.ACCEPTED, "", None) if r is None else (r.result, r.text, None)

    def _cmd_reposition(self, p, frame, _ls):
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:
            lat, lon = lat / 1e7, lon / 1e7
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            return MavResult.DENIED, "Reposition: invalid position", None
        hold = self.ap.mode_for(Behaviour.HOLD)
        r = self.ap.mode_refusal(hold, self.view())
        if r is not None:
            return r.result, r.text, None
        if not self.armed or self.landed:
            return MavResult.TEMPORARILY_REJECTED, "Reposition: not flying", None
        relative = frame in (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT)
        if not math.isfinite(alt):
            alt_amsl = float(self.home_geo.alt_m) - float(self.pos_ned()[2] - self.home_ned[2])
        else:
            alt_amsl = alt + float(self.home_geo.alt_m) if relative else alt
        self._set_mode(hold)
        self._hold_ned = self._ned_of_geodetic(lat, lon, alt_amsl)
        return MavResult.ACCEPTED, "", None

    def _cmd_set_home(self, p, frame, _ls):
        refusal = self.ap.set_home_refusal(self.view())
        if refusal is not None:  # no valid position estimate yet: home comes with it (SPEC §7)
            return refusal.result, refusal.text, None
        if p[0] == 1.0:
            pos = self.pos_ned()
            self.home_ned = pos.copy()
            self.home_geo = self._geodetic_of_ned(pos)
        else:
            lat, lon, alt = p[4], p[5], p[6]
            if frame is not None:
                lat, lon = lat / 1e7, lon / 1e7
            if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90 or abs(lon) > 180:
                return MavResult.DENIED, "", None
            self.home_geo = GeodeticPoint(lat, lon, alt)
            self.home_ned = self._ned_of_geodetic(lat, lon, alt)
        self.home_set = True
        return MavResult.ACCEPTED, "", self._msg_home_position()

    def _cmd_set_message_interval(self, p, _frame, ls: _LinkState):
        name = MESSAGE_NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
        if name is None or name not in self._msg_builders:
            return MavResult.UNSUPPORTED, "", None
        interval_us = p[1]
        if not math.isfinite(interval_us):
            return MavResult.DENIED, "", None
        assert ls.streams is not None
        if interval_us == 0:
            ls.streams.reset_default(name, self.t_s)
        elif interval_us < 0:
            ls.streams.set_interval(name, None, self.t_s)
        else:
            interval_s = max(interval_us * 1e-6, 1.0 / MAX_STREAM_RATE_HZ)
            ls.streams.set_interval(name, interval_s, _phase_aligned_s(self.t_s, interval_s))
            if self._lockstep_t0_s is not None:  # held: on the stream's windows, as the others
                ls.streams.align(self._lockstep_t0_s, self.config.lockstep_window_s)
        return MavResult.ACCEPTED, "", None

    def _cmd_get_message_interval(self, p, _frame, ls: _LinkState):
        name = MESSAGE_NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
        if name is None or name not in self._msg_builders:
            return MavResult.UNSUPPORTED, "", None
        interval = ls.streams.interval_s(name) if ls.streams else None
        interval_us = -1 if interval is None else int(round(interval * 1e6))
        return (
            MavResult.ACCEPTED,
            "",
            MessageSpec("MESSAGE_INTERVAL", {"message_id": int(p[0]), "interval_us": interval_us}),
        )

    def _cmd_request_message(self, p, _frame, _ls):
        name = MESSAGE_NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
        builder = self._msg_builders.get(name) if name else None
        if builder is None:
            return MavResult.UNSUPPORTED, "", None
        spec = builder()
        if spec is None:
            return MavResult.TEMPORARILY_REJECTED, "", None
        return MavResult.ACCEPTED, "", spec

    def _cmd_request_capabilities(self, p, _frame, _ls):
        return MavResult.ACCEPTED, "", self._msg_autopilot_version()

    # ================================================================== setpoints
    def _on_set_position_target_local(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        sp = LocalSetpointFields.from_message(msg.fields)
        self._accept_setpoint(self.ap.interpret_local(sp, self.t_s, self.view))

    def _on_set_position_target_global(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        f = msg.fields
        frame = int(f["coordinate_frame"])
        alt_ref = self.ap.global_alt_frames().get(frame)
        if alt_ref is None:
            self._refuse_setpoint(f"Setpoint: global frame {frame} unsupported")
            return
        if not self.origin_set:
            self._refuse_setpoint("Setpoint rejected: no position estimate")
            return
        tm = int(f["type_mask"])
        pos = np.full(3, math.nan)
        uses_pos = (tm & 0x7) != 0x7
        if uses_pos:
            lat, lon, alt = f["lat_int"] / 1e7, f["lon_int"] / 1e7, float(f["alt"])
            if not (abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(alt) and abs(alt) < 20_000):
                self._refuse_setpoint("Setpoint rejected: position out of range")
                return
            # Relative altitudes are above home (which may differ from the origin after arming).
            alt_amsl = alt + float(self.home_geo.alt_m) if alt_ref == "relative" else alt
            pos = self._ned_of_geodetic(lat, lon, alt_amsl)
        local = {
            "coordinate_frame": int(MavFrame.LOCAL_NED),
            "type_mask": tm,
            "x": pos[0],
            "y": pos[1],
            "z": pos[2],
            "vx": f["vx"],
            "vy": f["vy"],
            "vz": f["vz"],
            "afx": f["afx"],
            "afy": f["afy"],
            "afz": f["afz"],
            "yaw": f["yaw"],
            "yaw_rate": f["yaw_rate"],
        }
        self._accept_setpoint(self.ap.interpret_local(LocalSetpointFields.from_message(local), self.t_s, self.view))

    def _accept_setpoint(self, result: SetpointTarget | Refusal | None) -> None:
        if result is None:
            return
        if isinstance(result, Refusal):
            self._refuse_setpoint(result.text)
            return
        self._last_setpoint_t_s = self.t_s
        if not self.ap.accepts_setpoints_in(self.mode) and not self.ap.remembers_setpoints_outside_mode():
            return
        if self._guided_takeoff:
            if self.landed:
                return  # ArduPilot: the take-off owns the vehicle until it is airborne
            self._guided_takeoff = False  # a target in the air replaces the take-off
            self._takeoff_target_ned = None
        self.target = result

    def _refuse_setpoint(self, text: str) -> None:
        self._statustext(MavSeverity.WARNING, text)

    # ================================================================== parameters protocol
    def _param_value(self, name: str) -> MessageSpec:
        store = self.ap.params
        value, ptype = store.wire_value(name)
        return MessageSpec(
            "PARAM_VALUE",
            {
                "param_id": name,
                "param_value": value,
                "param_type": int(ptype),
                "param_count": len(store),
                "param_index": store.index_of(name),
            },
        )

    def _on_param_request_list(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        ls.param_queue = list(range(len(self.ap.params)))

    def _on_param_request_read(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        f = msg.fields
        idx = int(f["param_index"])
        store = self.ap.params
        name = store.name_at(idx) if idx >= 0 else str(f["param_id"])
        if name is None or name not in store:
            return  # unknown parameter: no answer (as both autopilots)
        ls.session.send(self._param_value(name))

    def _on_param_set(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        f = msg.fields
        name = str(f["param_id"])
        store = self.ap.params
        if name not in store:
            return
        try:
            store.set(name, store.from_wire(name, float(f["param_value"]), int(f["param_type"])))
        except ParamSetError as exc:
            self._statustext(MavSeverity.WARNING, str(exc))
        self._apply_tilt_limit()
        ls.session.send(self._param_value(name))

    def _drain_param_queues(self) -> None:
        store = self.ap.params
        for ls in self._links:
            if not ls.param_queue:
                continue
            chunk, ls.param_queue = ls.param_queue[:PARAM_VALUES_PER_TICK], ls.param_queue[PARAM_VALUES_PER_TICK:]
            for i in chunk:
                name = store.name_at(i)
                if name is not None:
                    ls.session.send(self._param_value(name))

    # ================================================================== missions (none), time sync, streams
    def _on_mission_request_list(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        ls.session.send(
            MessageSpec(
                "MISSION_COUNT",
                {
                    "target_system": msg.src_system,
                    "target_component": msg.src_component,
                    "count": 0,
                    "mission_type": int(msg.fields.get("mission_type", 0)),
                    "opaque_id": 0,
                },
            )
        )

    def _on_mission_count(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        result = MavMissionResult.ACCEPTED if int(msg.fields["count"]) == 0 else MavMissionResult.UNSUPPORTED
        self._mission_ack(msg, ls, result)

    def _on_mission_clear_all(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        self._mission_ack(msg, ls, MavMissionResult.ACCEPTED)

    def _on_mission_request_item(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        self._mission_ack(msg, ls, MavMissionResult.ERROR)

    def _mission_ack(self, msg: Inbound, ls: _LinkState, result: MavMissionResult) -> None:
        ls.session.send(
            MessageSpec(
                "MISSION_ACK",
                {
                    "target_system": msg.src_system,
                    "target_component": msg.src_component,
                    "type": int(result),
                    "mission_type": int(msg.fields.get("mission_type", 0)),
                    "opaque_id": 0,
                },
            )
        )

    def _on_timesync(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        if int(msg.fields["tc1"]) != 0:
            return  # a reply to someone else's request
        ls.session.send(
            MessageSpec(
                "TIMESYNC",
                {
                    "tc1": max(1, int(self.t_s * 1e9)),
                    "ts1": int(msg.fields["ts1"]),
                    "target_system": msg.src_system,
                    "target_component": msg.src_component,
                },
            )
        )

    def _on_request_data_stream(self, msg: Inbound, ls: _LinkState, peer: Peer) -> None:
        groups = self.ap.request_data_stream_groups()
        if not groups or ls.streams is None:
            return
        f = msg.fields
        stream_id = int(f["req_stream_id"])
        rate_hz = float(f["req_message_rate"])
        start = int(f["start_stop"]) != 0
        names: tuple[str, ...] = ()
        if stream_id == 0:
            names = tuple(n for g in groups.values() for n in g)
        else:
            names = groups.get(stream_id, ())
        for name in names:
            if start and rate_hz > 0:
                ls.streams.set_interval(name, 1.0 / min(rate_hz, MAX_STREAM_RATE_HZ), self.t_s)
            else:
                ls.streams.set_interval(name, None, self.t_s)

    # ================================================================== telemetry
    def _send_due_telemetry(self) -> None:
        self._drain_param_queues()
        t = self.t_s
        for ls in self._links:
            if ls.streams is None:
                continue
            due = ls.streams.due(t)
            if not due:
                continue
            heard = ls.session.heard_from_peer or not self.ap.streams_need_inbound
            specs = []
            for name in due:
                if name != "HEARTBEAT" and not heard:
                    continue
                spec = self._msg_builders[name]()
                if spec is not None:
                    specs.append(spec)
            if specs:
                ls.session.send_many(specs)  # one datagram for the tick's telemetry, as PX4 sends it
                if any("time_boot_ms" in spec.fields for spec in specs):  # tells the time (report_time)
                    self._last_stamped_t_s = t

    def _send_all(self, spec: MessageSpec | None) -> None:
        if spec is None:
            return
        for ls in self._links:
            if ls.session.heard_from_peer or not self.ap.streams_need_inbound:
                ls.session.send(spec)

    def _statustext(self, severity: MavSeverity, text: str) -> None:
        last = self._last_text.get(text)
        if last is not None and self.t_s - last < STATUSTEXT_REPEAT_S:
            return
        self._last_text[text] = self.t_s
        if len(self._last_text) > 256:
            self._last_text.clear()
        self.events.append(text)
        del self.events[:-100]
        log.info("vehicle %d: %s", self.sysid, text)
        for ls in self._links:
            ls.session.send(
                MessageSpec("STATUSTEXT", {"severity": int(severity), "text": text[:50], "id": 0, "chunk_seq": 0})
            )

    def _time_boot_ms(self) -> int:
        # Rounded, not truncated: simulated time is whole physics steps, and 16.06 s summed from
        # 2 ms steps is 16.059999...; truncated, the stamp ran a millisecond behind (in lockstep the
        # ground station then waited for a time the vehicle had reached).
        return int(self.t_s * 1000.0 + 0.5) & 0xFFFFFFFF

    def _time_usec(self) -> int:
        return int(self.t_s * 1e6)

    def _msg_heartbeat(self) -> MessageSpec:
        if self._failsafe:
            status = MavState.CRITICAL
        elif self.armed:
            status = MavState.ACTIVE
        else:
            status = MavState.STANDBY
        return MessageSpec(
            "HEARTBEAT",
            {
                "type": int(MavType.QUADROTOR),
                "autopilot": int(self.ap.mav_autopilot),
                "base_mode": self.ap.heartbeat_base_flags(self.mode, self.armed),
                "custom_mode": self.mode.custom_mode,
                "system_status": int(status),
                "mavlink_version": 3,
            },
        )

    def _msg_sys_status(self) -> MessageSpec:
        S = MavSysStatusSensor
        present = int(
            S.GYRO_3D
            | S.ACCEL_3D
            | S.MAG_3D
            | S.ABSOLUTE_PRESSURE
            | S.GPS
            | S.ANGULAR_RATE_CONTROL
            | S.ATTITUDE_STABILIZATION
            | S.YAW_POSITION
            | S.Z_ALTITUDE_CONTROL
            | S.XY_POSITION_CONTROL
            | S.MOTOR_OUTPUTS
            | S.AHRS
            | S.PREARM_CHECK
        )
        health = present
        if not self.estimator_ready:  # no valid position estimate: no position control, no arming
            health &= ~int(S.XY_POSITION_CONTROL | S.PREARM_CHECK)
            if not self.ap.gps_health_from_receiver():  # the estimator's GPS checks have not passed
                health &= ~int(S.GPS)
        if not self.ap.prearm_check_in_present_and_enabled():  # the pre-arm check's bit is in health only
            present &= ~int(S.PREARM_CHECK)
        return MessageSpec(
            "SYS_STATUS",
            {
                "onboard_control_sensors_present": present,
                "onboard_control_sensors_enabled": present,
                "onboard_control_sensors_health": health,
                "load": 250,
                "voltage_battery": 16200,
                "current_battery": -1,
                "battery_remaining": 100,
                "drop_rate_comm": 0,
                "errors_comm": 0,
                "errors_count1": 0,
                "errors_count2": 0,
                "errors_count3": 0,
                "errors_count4": 0,
            },
        )

    def _msg_attitude(self) -> MessageSpec:
        s = self._snap()
        return MessageSpec(
            "ATTITUDE",
            {
                "time_boot_ms": self._time_boot_ms(),
                "roll": s.roll_frd,
                "pitch": s.pitch_frd,
                "yaw": s.yaw_ned,
                "rollspeed": s.rates_frd[0],
                "pitchspeed": s.rates_frd[1],
                "yawspeed": s.rates_frd[2],
            },
        )

    def _msg_attitude_target(self) -> MessageSpec:
        r, p, y = self.batch.attitude_setpoint_rad[self.index].tolist()
        yaw_ned = wrap_pi_one(math.pi / 2.0 - y)  # SPEC §1 FLU/ENU -> FRD/NED
        if self._est is not None:  # the controllers' heading is shifted by the heading error: as estimated
            yaw_ned = wrap_pi_one(yaw_ned + self._ref_yaw_offset_rad)
        q_ned = _quat_from_euler(r, -p, yaw_ned)
        thrust = min(max(float(self.batch.thrust_setpoint_n[self.index]) / self._thrust_max_n, 0.0), 1.0)
        return MessageSpec(
            "ATTITUDE_TARGET",
            {
                "time_boot_ms": self._time_boot_ms(),
                "type_mask": _ATTITUDE_TARGET_RATES_IGNORED,
                "q": q_ned,
                "body_roll_rate": 0.0,
                "body_pitch_rate": 0.0,
                "body_yaw_rate": 0.0,
                "thrust": thrust,
            },
        )

    def _msg_local_position(self) -> MessageSpec | None:
        if not self.origin_set:
            return None
        snap = self._snap()
        x, y, z = snap.pos_ned.tolist()
        vx, vy, vz = snap.vel_ned.tolist()
        return MessageSpec(
            "LOCAL_POSITION_NED",
            {"time_boot_ms": self._time_boot_ms(), "x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": vz},
        )

    def _msg_global_position(self) -> MessageSpec:
        fields = {
            "time_boot_ms": self._time_boot_ms(),
            "lat": 0,
            "lon": 0,
            "alt": 0,
            "relative_alt": 0,
            "vx": 0,
            "vy": 0,
            "vz": 0,
            "hdg": 65535,
        }
        if self.origin_set:
            p = self.pos_ned()
            v = self.vel_ned()
            geo = self._geodetic_of_ned(p)
            hdg_deg = math.degrees(self.yaw_ned()) % 360.0
            fields.update(
                {
                    "lat": int(round(geo.lat_deg * 1e7)),
                    "lon": int(round(geo.lon_deg * 1e7)),
                    "alt": int(round(geo.alt_m * 1000.0)),
                    "relative_alt": int(round((self.home_ned[2] - p[2]) * 1000.0)),
                    "vx": _clip_i16(v[0] * 100.0),
                    "vy": _clip_i16(v[1] * 100.0),
                    "vz": _clip_i16(v[2] * 100.0),
                    "hdg": int(round(hdg_deg * 100.0)) % 36000,
                }
            )
        return MessageSpec("GLOBAL_POSITION_INT", fields)

    def _msg_position_target(self) -> MessageSpec | None:
        if not self.origin_set:
            return None
        external = self._external_cmd
        if external is not None and self.ap.reports_received_target():
            return self._msg_received_target(external)
        written = self._ref_written
        if self._est is not None and written is not None:
            # The reference as the autopilot holds it, about its estimate (the batch's is shifted).
            (pn, pe, pd), (vn, ve, vd), (an, ae, ad), yaw, yaw_rate = written
            return MessageSpec(
                "POSITION_TARGET_LOCAL_NED",
                {
                    "time_boot_ms": self._time_boot_ms(),
                    "coordinate_frame": _MAV_FRAME_LOCAL_NED,
                    "type_mask": 0,
                    "x": pn,
                    "y": pe,
                    "z": pd,
                    "vx": vn,
                    "vy": ve,
                    "vz": vd,
                    "afx": an,
                    "afy": ae,
                    "afz": ad,
                    "yaw": wrap_pi_one(yaw),
                    "yaw_rate": yaw_rate,
                },
            )
        ref = self.batch.reference
        i = self.index
        pe, pn, pu = ref.pos_enu_m[i].tolist()
        sp = self._spawn_list
        pe, pn, pu = pe - sp[0], pn - sp[1], pu - sp[2]  # about the spawn point; SPEC §1: NED = (N, E, -U)
        ve, vn, vu = ref.vel_enu_mps[i].tolist()
        ae, an, au = ref.acc_enu_mps2[i].tolist()
        return MessageSpec(
            "POSITION_TARGET_LOCAL_NED",
            {
                "time_boot_ms": self._time_boot_ms(),
                "coordinate_frame": _MAV_FRAME_LOCAL_NED,
                "type_mask": 0,
                "x": pn,
                "y": pe,
                "z": -pu,
                "vx": vn,
                "vy": ve,
                "vz": -vu,
                "afx": an,
                "afy": ae,
                "afz": -au,
                "yaw": wrap_pi_one(math.pi / 2.0 - float(ref.yaw_enu_rad[i])),
                "yaw_rate": -float(ref.yaw_rate_enu_radps[i]),
            },
        )

    def _msg_received_target(self, target: SetpointTarget) -> MessageSpec:
        """POSITION_TARGET_LOCAL_NED of the external target as received, moved on to now (SPEC §7.2).

        Local NED of the autopilot's estimate (the frame the target was given in); groups not
        commanded are zeros with their ignore bits set, and yaw is ignored (sent as 0), as ArduCopter
        reports its GUIDED target.
        """
        shaping = self.ap.motion_limits().target_shaping
        timeout_s = shaping.target_timeout_s if shaping is not None else math.inf
        if target is self._smooth_cmd:
            tgt_pos, tgt_vel, tgt_acc = self._smooth_cmd_arrays
        else:
            tgt_pos, tgt_vel, tgt_acc = (
                _kernel_vec(target.pos_ned_m),
                _kernel_vec(target.vel_ned_mps),
                _kernel_vec(target.acc_ned_mps2),
            )
        out = np.empty(9)
        propagate_target(
            tgt_pos, tgt_vel, tgt_acc, self.t_s - target.received_t_s, float(timeout_s), out[0:3], out[3:6], out[6:9]
        )
        pn, pe, pd, vn, ve, vd, an, ae, ad = values = out.tolist()
        type_mask = _IGNORE_YAW
        if not math.isfinite(sum(values)):  # some group not commanded: zeros and its ignore bits
            if not math.isfinite(pn + pe + pd):
                type_mask |= _IGNORE_POSITION
                pn = pe = pd = 0.0
            if not math.isfinite(vn + ve + vd):
                type_mask |= _IGNORE_VELOCITY
                vn = ve = vd = 0.0
            if not math.isfinite(an + ae + ad):
                type_mask |= _IGNORE_ACCELERATION
                an = ae = ad = 0.0
        return MessageSpec(
            "POSITION_TARGET_LOCAL_NED",
            {
                "time_boot_ms": self._time_boot_ms(),
                "coordinate_frame": _MAV_FRAME_LOCAL_NED,
                "type_mask": type_mask,
                "x": pn,
                "y": pe,
                "z": pd,
                "vx": vn,
                "vy": ve,
                "vz": vd,
                "afx": an,
                "afy": ae,
                "afz": ad,
                "yaw": 0.0,
                "yaw_rate": 0.0,
            },
        )

    def _msg_extended_sys_state(self) -> MessageSpec:
        behaviour = self._effective_behaviour()
        if self.landed:
            state = MavLandedState.ON_GROUND
        elif self.armed and behaviour is Behaviour.TAKEOFF:
            state = MavLandedState.TAKEOFF
        elif self.armed and (
            behaviour is Behaviour.LAND or (behaviour is Behaviour.RTL and self._rtl_phase is RtlPhase.LAND)
        ):
            state = MavLandedState.LANDING
        else:
            state = MavLandedState.IN_AIR
        return MessageSpec("EXTENDED_SYS_STATE", {"vtol_state": 0, "landed_state": int(state)})

    def _msg_home_position(self) -> MessageSpec | None:
        if not self.home_set:
            return None
        g = self.home_geo
        h = self.home_ned
        return MessageSpec(
            "HOME_POSITION",
            {
                "latitude": int(round(g.lat_deg * 1e7)),
                "longitude": int(round(g.lon_deg * 1e7)),
                "altitude": int(round(g.alt_m * 1000.0)),
                "x": float(h[0]),
                "y": float(h[1]),
                "z": float(h[2]),
                "q": [1.0, 0.0, 0.0, 0.0],
                "approach_x": 0.0,
                "approach_y": 0.0,
                "approach_z": 0.0,
                "time_usec": self._time_usec(),
            },
        )

    def _msg_gps_global_origin(self) -> MessageSpec | None:
        if not self.origin_set:
            return None
        g = self.config.home
        return MessageSpec(
            "GPS_GLOBAL_ORIGIN",
            {
                "latitude": int(round(g.lat_deg * 1e7)),
                "longitude": int(round(g.lon_deg * 1e7)),
                "altitude": int(round(g.alt_m * 1000.0)),
                "time_usec": self._time_usec(),
            },
        )

    def _msg_gps_raw_int(self) -> MessageSpec:
        """GPS_RAW_INT: the receiver's last fix -- the true position plus the measurement's error
        (horizontal; the altitude is the estimate's, SPEC §7.1) -- with the model's accuracy."""
        snap = self._snap()
        pn, pe, pd = snap.pos_ned.tolist()
        vn, ve, _ = snap.vel_ned.tolist()
        e = self._est_row()
        if e is not None:
            gn, ge, _ = self._est.gps_err_ned_m[self.index].tolist()
            pn, pe = pn - e[0] + gn, pe - e[1] + ge
        # NED -> ENU -> ECEF (origin + R^T enu) -> geodetic, in scalar maths (a message per fix).
        r = self._rot_enu_from_ecef_rows
        x0, y0, z0 = self._origin_ecef_list
        lat, lon, alt = geodetic_from_ecef_scalar(
            x0 + r[0][0] * pe + r[1][0] * pn - r[2][0] * pd,
            y0 + r[0][1] * pe + r[1][1] * pn - r[2][1] * pd,
            z0 + r[0][2] * pe + r[1][2] * pn - r[2][2] * pd,
        )
        acc = self._accuracy
        alt_mm = int(round(alt * 1000.0))
        return MessageSpec(
            "GPS_RAW_INT",
            {
                "time_usec": self._time_usec(),
                "fix_type": GPS_FIX_TYPE_3D,
                "lat": int(round(lat * 1e7)),
                "lon": int(round(lon * 1e7)),
                "alt": alt_mm,
                "eph": int(round(GPS_HDOP * 100)),
                "epv": int(round(GPS_VDOP * 100)),
                "vel": min(int(round(math.hypot(vn, ve) * 100.0)), 65534),
                "cog": int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000,
                "satellites_visible": GPS_SATELLITES,
                "alt_ellipsoid": alt_mm,
                "h_acc": acc.h_acc_mm,
                "v_acc": acc.v_acc_mm,
                "vel_acc": acc.vel_acc_mmps,
                "hdg_acc": acc.hdg_acc_degE5,
                "yaw": 0,
            },
        )

    def _estimator_flags(self) -> int:
        """ESTIMATOR_STATUS / EKF_STATUS_REPORT flags of the start-up phase (SPEC §7): a horizontal
        position (relative) with the origin, the absolute one when the estimate is valid."""
        flags = _EKF_ATTITUDE | _EKF_VELOCITY_VERT | _EKF_POS_VERT_ABS
        if not self.origin_set:
            return flags | _EKF_CONST_POS_MODE
        flags |= _EKF_VELOCITY_HORIZ | _EKF_POS_HORIZ_REL | _EKF_PRED_POS_HORIZ_REL | _EKF_PRED_POS_HORIZ_ABS
        return flags | _EKF_POS_HORIZ_ABS if self.estimator_ready else flags

    def _innovation_test_ratios(self) -> tuple[float, float, float, float]:
        """(velocity, horizontal position, vertical position, heading) innovation test ratios:
        innovation^2 / (gate^2 x its variance), gate 5 sigma (EKF2_GPS_P_GATE), < 1 passes."""
        e = self._est_row()
        if e is None:
            return 0.0, 0.0, 0.0, 0.0
        est = self._est
        i = self.index
        g = est.gps_err_ned_m[i].tolist()
        g_yaw = float(est.heading_meas_err_rad[i])
        st = est.stats
        gate2 = _INNOVATION_GATE**2

        def ratio(sq: float, var: float) -> float:
            return sq / (gate2 * var) if var > 0.0 else 0.0

        return (
            ratio(e[3] ** 2 + e[4] ** 2, st.vel_horizontal_drms_mps**2),
            ratio((g[0] - e[0]) ** 2 + (g[1] - e[1]) ** 2, st.gps_horizontal_drms_m**2),
            ratio((g[2] - e[2]) ** 2, st.gps_sigma_ned_m[2] ** 2),
            ratio((g_yaw - e[6]) ** 2, st.heading_meas_sigma_rad**2),
        )

    def _msg_estimator_status(self) -> MessageSpec:
        vel, pos_h, pos_v, mag = self._innovation_test_ratios()
        acc = self._accuracy
        return MessageSpec(
            "ESTIMATOR_STATUS",
            {
                "time_usec": self._time_usec(),
                "flags": self._estimator_flags(),
                "vel_ratio": vel,
                "pos_horiz_ratio": pos_h,
                "pos_vert_ratio": pos_v,
                "mag_ratio": mag,
                "hagl_ratio": 0.0,
                "tas_ratio": 0.0,
                "pos_horiz_accuracy": acc.pos_horiz_m,
                "pos_vert_accuracy": acc.pos_vert_m,
            },
        )

    def _msg_ekf_status_report(self) -> MessageSpec:
        # ArduPilot's "variances" are the square roots of the innovation test ratios.
        vel, pos_h, pos_v, mag = (math.sqrt(r) for r in self._innovation_test_ratios())
        return MessageSpec(
            "EKF_STATUS_REPORT",
            {
                "flags": self._estimator_flags(),
                "velocity_variance": vel,
                "pos_horiz_variance": pos_h,
                "pos_vert_variance": pos_v,
                "compass_variance": mag,
                "terrain_alt_variance": 0.0,
                "airspeed_variance": 0.0,
            },
        )

    def _msg_autopilot_version(self) -> MessageSpec:
        ident = self.ap.identity()
        return MessageSpec(
            "AUTOPILOT_VERSION",
            {
                "capabilities": ident.capabilities,
                "flight_sw_version": ident.flight_sw_version,
                "middleware_sw_version": 0,
                "os_sw_version": 0,
                "board_version": 0,
                "flight_custom_version": list(ident.git_hash),
                "middleware_custom_version": [0] * 8,
                "os_custom_version": [0] * 8,
                "vendor_id": ident.vendor_id,
                "product_id": ident.product_id,
                "uid": 0x5349_4D00_0000_0000 | self.sysid,
                "uid2": [0] * 18,
            },
        )


def _phase_aligned_s(now_s: float, interval_s: float) -> float:
    """First due time of a stream of ``interval_s``: the next whole multiple of it on the boot clock.

    Streams of the same rate are then sent on the same tick, so a target and its actual
    (ATTITUDE_TARGET and ATTITUDE, POSITION_TARGET_LOCAL_NED and LOCAL_POSITION_NED) carry
    the same ``time_boot_ms`` and are compared without interpolation (SPEC §6). A slower
    stream whose interval is a multiple of a faster one's lands on a subset of its ticks.
    """
    return math.ceil(now_s / interval_s - 1e-6) * interval_s


def _clip_i16(value: float) -> int:
    return int(max(-32768, min(32767, round(value))))
