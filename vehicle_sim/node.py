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

from geoframes.frames import enu_to_ned
from geoframes.geodesy import (
    GeodeticPoint,
    ecef_from_geodetic,
    enu_from_geodetic,
    enu_rotation_from_ecef,
    geodetic_from_ecef,
)
from mavwire.enums import MavComponent, MavSeverity
from vehicle_sim.autopilots.base import (
    Behaviour,
    Mode,
    MotionLimits,
    Personality,
    Refusal,
    SetpointLossAction,
    SetpointTarget,
    VehicleView,
)
from vehicle_sim.behaviours import (
    BehaviourSetpoint,
    LimitArrays,
    RtlPhase,
    hold_setpoint,
    land_setpoint,
    rtl_setpoint,
    takeoff_setpoint,
)
from vehicle_sim.estimates import estimate_table, write_references_kernel
from vehicle_sim.estimator import Estimator
from vehicle_sim.lockstep import LockstepGate
from vehicle_sim.mavlink.codec import Inbound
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
from vehicle_sim.refsmooth import SCRATCH_ROWS as SMOOTH_SCRATCH_ROWS
from vehicle_sim.services import Handler, LinkState
from vehicle_sim.services.commands import CommandService
from vehicle_sim.services.mission import MissionService
from vehicle_sim.services.params import ParamService
from vehicle_sim.services.setpoints import SetpointService
from vehicle_sim.services.telemetry import Telemetry
from vehicle_sim.services.timesync import TimesyncService
from vehicle_sim.sim import VehicleBatch
from vehicle_sim.wind import WindConfig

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


_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False  # shared by the per-tick commands: read-only
_STATE_ROW = np.zeros(1, dtype=np.int64)
"""VehicleNode.finish_step's state index into its own one-row arrays."""
_NO_STATE = (
    np.zeros((1, 3)),
    np.zeros((1, 3)),
    np.zeros(1),
    np.zeros(1, dtype=np.bool_),
    np.zeros((1, 3)),
    np.zeros((1, 3)),
    np.zeros((1, 7)),
)
"""VehicleNode.finish_step's state arrays without an estimator (not read)."""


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


def _behaviour_target(sp: BehaviourSetpoint, row: int) -> tuple[SetpointTarget, tuple[float, float, float]]:
    """Row ``row`` of a behaviour's setpoint as the smoother's command and its speed limits."""
    return (
        SetpointTarget(sp.pos_ned_m[row], sp.vel_ned_mps[row], sp.acc_ned_mps2[row], math.nan, math.nan),
        tuple(sp.limits_mps[row].tolist()),
    )


def behaviour_setpoints(kind: Behaviour, nodes, pos_ned_m, lim: LimitArrays) -> BehaviourSetpoint:
    """The TAKEOFF, LAND or HOLD setpoints of ``nodes`` (all flying ``kind``) in one call of
    :mod:`vehicle_sim.behaviours`: their estimated positions ``pos_ned_m`` ((len(nodes), 3) local NED;
    not read for TAKEOFF) and speed limits ``lim``. For one node (:meth:`VehicleNode._behaviour_command`)
    and for the runner's batch of them alike."""
    if kind is Behaviour.TAKEOFF:
        return takeoff_setpoint(np.array([node._takeoff_target_ned for node in nodes]), lim)
    landed = np.array([node.landed for node in nodes])
    hold = np.array([node._hold_ned for node in nodes])
    if kind is Behaviour.LAND:
        return land_setpoint(hold, pos_ned_m, np.array([node.home_ned for node in nodes]), landed, lim)
    return hold_setpoint(hold, pos_ned_m, landed, lim)


class SmootherBank:
    """The reference smoothers of ``n`` vehicles as the arrays of :func:`~vehicle_sim.refsmooth.smooth_rows`
    (local NED), one row per vehicle: each node's :class:`_RefState` and command rows are views of
    its row, so the nodes of a process fill their rows one by one and :meth:`smooth` advances every
    armed one in one compiled call (a node alone has a bank of one row).

    All the rows of a bank take one position period (``dt_s``) and its jerk/snap gains."""

    def __init__(self, n: int, dt_s: float) -> None:
        self.n = int(n)
        self.dt_s = float(dt_s)
        self.flat_gains = flat_smoother_gains(FLAT_SMOOTHER_OMEGA_RADPS, self.dt_s)
        self.cmd = np.full((3, n, 3), np.nan)  # position, velocity, acceleration
        self.age = np.full(n, np.nan)
        self.received_t = np.full(n, np.nan)  # the command's receipt, node seconds (external targets)
        self.yaw = np.full(n, np.nan)
        self.yaw_rate = np.full(n, np.nan)
        self.limits = np.zeros((n, 3))
        self.yaw_max = np.zeros(n)
        self.actual = np.zeros((2, n, 3))  # position, velocity
        self.hold = np.zeros(n, dtype=np.bool_)
        self.shaped = np.zeros(n, dtype=np.bool_)
        self.stage_pos = np.zeros((n, 3))
        self.stage_vel = np.zeros((n, 3))
        self.stage_acc = np.zeros((n, 3))
        self.ref_yaw = np.zeros(n)
        self.ref_yaw_rate = np.zeros(n)
        self.flat = np.zeros((n, FLAT_ORDER, 3))
        self.first_out = np.zeros((n, 3, 3))
        self.out = np.zeros((FLAT_ORDER, n, 3))  # the reference of this tick, rows position to snap
        self.written = np.zeros(n, dtype=np.bool_)  # with an estimator: a reference was written (shifted)
        self.yaw_offset = np.zeros(n)  # with an estimator: the heading error it was shifted by, rad
        self.scratch = np.zeros((SMOOTH_SCRATCH_ROWS, 3))
        self.pin = np.zeros(3, dtype=np.bool_)
        self._due: list[int] = []

    def due(self, row: int) -> None:
        """Row ``row``'s command is written: :meth:`smooth` advances it."""
        self._due.append(row)

    def reset_rows(
        self, rows, pos_ned_m, yaw_ned_rad, vel_ned_mps=0.0, acc_ned_mps2=0.0, yaw_rate_ned_radps=0.0
    ) -> None:
        """The smoothers of ``rows`` (a row, or an int array of them: all at once, e.g. the disarmed
        vehicles, whose reference is where they are) at ``pos_ned_m``, ``vel_ned_mps``, ``acc_ned_mps2``
        (local NED; (3,), or (len(rows), 3)) with heading ``yaw_ned_rad`` and its rate, the jerk/snap
        stage at rest on them."""
        self.stage_pos[rows] = pos_ned_m
        self.stage_vel[rows] = vel_ned_mps
        self.stage_acc[rows] = acc_ned_mps2
        self.ref_yaw[rows] = yaw_ned_rad
        self.ref_yaw_rate[rows] = yaw_rate_ned_radps
        flat, out = self.flat, self.out
        flat[rows] = 0.0
        out[:, rows] = 0.0
        for order, stage in enumerate((self.stage_pos, self.stage_vel, self.stage_acc)):
            flat[rows, order] = out[order, rows] = stage[rows]
        self.first_out[rows] = 0.0

    def follow_external(self, rows: np.ndarray, boot_t_s: np.ndarray, t_s: float, pos_ned_m, vel_ned_mps, on_ground):
        """The per-tick inputs of ``rows`` (int array), whose commands are their vehicles' external
        targets (:meth:`VehicleNode.prepare_external`), at batch time ``t_s``, made due: each target's
        age on its node's clock (booted at ``boot_t_s``, by row), the vehicles' positions and velocities
        (local NED, (len(rows), 3)) and whether they are on the ground (their horizontal reference holds)."""
        self.age[rows] = (t_s - boot_t_s) - self.received_t[rows]
        self.actual[0][rows] = pos_ned_m
        self.actual[1][rows] = vel_ned_mps
        self.hold[rows] = on_ground
        self._due.extend(rows.tolist())

    def smooth(self) -> None:
        """Advance the rows made due since the last call by one position step (one compiled call)."""
        if not self._due:
            return
        rows = np.array(self._due, dtype=np.int64)
        self._due.clear()
        o = self.out
        smooth_rows(
            rows,
            self.cmd[0],
            self.cmd[1],
            self.cmd[2],
            self.age,
            self.yaw,
            self.yaw_rate,
            self.limits,
            self.yaw_max,
            self.actual[0],
            self.actual[1],
            self.hold,
            self.shaped,
            self.dt_s,
            self.flat_gains,
            self.stage_pos,
            self.stage_vel,
            self.stage_acc,
            self.first_out,
            self.flat,
            self.ref_yaw,
            self.ref_yaw_rate,
            o[0],
            o[1],
            o[2],
            o[3],
            o[4],
            self.scratch,
            self.pin,
        )


class ReferenceWriter:
    """:meth:`VehicleNode.finish_step` of a runner's nodes in one compiled call per tick.

    The nodes share a batch, its estimator and ``bank``; each one's reference (its bank row, local
    NED of the estimate) is written into the batch's reference arrays by
    :func:`~vehicle_sim.estimates.write_references_kernel`. A node the kernel does not cover (one
    whose spawn point is not its start point and which has an estimator: its snapshot is its own)
    and a row whose reference is not finite go through :meth:`VehicleNode.finish_step`.
    """

    def __init__(self, nodes: list[VehicleNode], bank: SmootherBank) -> None:
        batch, est = nodes[0].batch, nodes[0].estimator
        covered = [
            node
            for node in nodes
            if node.batch is batch
            and node.estimator is est
            and node._ref.bank is bank
            and (est is None or node._spawn_is_start)
        ]
        ids = {id(node) for node in covered}
        self.batch, self.estimator, self.bank = batch, est, bank
        self._covered = covered
        self._others = [node for node in nodes if id(node) not in ids]
        self._table = estimate_table(batch, est)
        self._rows = np.array([node._ref.row for node in covered], dtype=np.int64)
        self._index = np.array([node.index for node in covered], dtype=np.int64)
        self._spawn_enu_m = np.array([node.spawn_enu_m for node in covered], dtype=np.float64).reshape(-1, 3)
        self._bad = np.zeros(len(covered), dtype=np.bool_)
        if est is None:
            self._errors = (np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), np.zeros(1, dtype=np.bool_))
        else:
            self._errors = (est.pos_err_ned_m, est.vel_err_ned_mps, est.yaw_err_rad, est.resting)

    def finish_steps(self) -> None:
        """Every node's reference of this tick written into the batch (after :meth:`SmootherBank.smooth`)."""
        if self._covered:
            batch, bank = self.batch, self.bank
            table = self._table.at(batch.step_count)
            ref = batch.reference
            pos_err, vel_err, yaw_err, resting = self._errors
            write_references_kernel(
                self._rows,
                self._index,
                self._index,
                bank.out,
                bank.ref_yaw,
                bank.ref_yaw_rate,
                self._spawn_enu_m,
                self.estimator is not None,
                pos_err,
                vel_err,
                yaw_err,
                resting,
                table.true_pos_ned_m,
                table.pos_ned_m,
                table.angles,
                ref.pos_enu_m,
                ref.vel_enu_mps,
                ref.acc_enu_mps2,
                ref.jerk_enu_mps3,
                ref.snap_enu_mps4,
                ref.yaw_enu_rad,
                ref.yaw_rate_enu_radps,
                bank.yaw_offset,
                bank.written,
                self._bad,
            )
            if self._bad.any():  # non-finite: the node logs it and holds (its own finish_step)
                for k in np.flatnonzero(self._bad).tolist():
                    self._covered[k].finish_step()
        for node in self._others:
            node.finish_step()


class _RefState:
    """Smoother state in local NED, row ``row`` of a :class:`SmootherBank`: the first stage (``pos``,
    ``vel``, ``acc``, ``yaw``, ``yaw_rate``), the jerk/snap stage (``flat``, SPEC §3.4), which starts
    at rest on the first stage, and ``out`` (5, 3): the reference of this tick, rows position to snap."""

    __slots__ = ("bank", "row")

    def __init__(self, bank: SmootherBank, row: int, pos, vel, acc, yaw: float, yaw_rate: float) -> None:
        self.bank = bank
        self.row = int(row)
        self.reset(pos, vel, acc, yaw, yaw_rate)

    def reset(self, pos, vel, acc, yaw: float, yaw_rate: float) -> None:
        """The smoother at ``pos``, ``vel``, ``acc`` (local NED) and ``yaw``, ``yaw_rate``, the jerk/snap
        stage at rest on it (:meth:`SmootherBank.reset_rows` of its row)."""
        self.bank.reset_rows(self.row, pos, float(yaw), vel, acc, float(yaw_rate))

    @property
    def pos(self) -> np.ndarray:
        return self.bank.stage_pos[self.row]

    @property
    def vel(self) -> np.ndarray:
        return self.bank.stage_vel[self.row]

    @property
    def acc(self) -> np.ndarray:
        return self.bank.stage_acc[self.row]

    @property
    def yaw(self) -> float:
        return float(self.bank.ref_yaw[self.row])

    @property
    def yaw_rate(self) -> float:
        return float(self.bank.ref_yaw_rate[self.row])

    @property
    def first_out(self) -> np.ndarray:
        """(3, 3) the first stage's output of this tick (position, velocity, acceleration)."""
        return self.bank.first_out[self.row]

    @property
    def out(self) -> np.ndarray:
        """(5, 3) the reference of this tick, rows position to snap (a copy)."""
        return self.bank.out[:, self.row].copy()


class VehicleNode:
    """One simulated autopilot (see module docstring). Not thread-safe; driven by the runtime loop."""

    def __init__(
        self,
        batch: VehicleBatch,
        index: int,
        personality: Personality,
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
        self.ap = personality
        self.config = config
        self.sysid = config.sysid
        self.compid = config.compid
        self._boot_t_s = batch.t_s
        self.spawn_enu_m = batch.state.pos_enu_m[self.index].tolist()
        """The spawn point (origin of the local NED frame), world ENU, m (a list of three floats)."""
        self._spawn_is_start = self.spawn_enu_m == batch.start_pos_enu_m[self.index].tolist()
        # finish_step's one row of write_references_kernel: batch index, spawn point, non-finite flag
        self._write_index = np.array([self.index], dtype=np.int64)
        self._write_spawn = np.array([self.spawn_enu_m], dtype=np.float64)
        self._write_bad = np.zeros(1, dtype=np.bool_)
        self._dt_position_s = batch.dt_s * self._steps_per_position_update()
        self._snapshot: _Snapshot | None = None
        self._table = estimate_table(batch, estimator)
        self._smooth_cmd: SetpointTarget | None = None
        self._smooth_cmd_arrays: tuple[np.ndarray, np.ndarray, np.ndarray] = (_ZERO3, _ZERO3, _ZERO3)
        self._bank = SmootherBank(1, self._dt_position_s)  # its own until a runner shares one (use_bank)
        self._row_cmd: SetpointTarget | None = None
        """The command whose rows its bank row holds (with ``_row_limits``, ``_row_yaw_max``, ``_row_shaped``)."""
        self._row_limits: tuple[float, float, float] | None = None
        self._row_yaw_max = math.nan
        self._row_shaped = False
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
        self.links = [
            LinkState(s, streams=StreamSchedule(dict(personality.default_stream_rates_hz()))) for s in sessions
        ]
        self._params = ParamService(self)
        self._params.add_sim_params()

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
        self._ref = _RefState(self._bank, 0, p.copy(), _ZERO3, _ZERO3, yaw, 0.0)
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
    def ref_written(self) -> tuple[list[float], list[float], list[float], float, float] | None:
        """With an estimator: the reference of the last tick, local NED of the estimate, as written
        (shifted): position, velocity, acceleration, yaw, yaw rate. None without an estimator or
        before the first tick."""
        bank, row = self._ref.bank, self._ref.row
        if self.estimator is None or not bank.written[row]:
            return None
        o = bank.out[:3, row].tolist()
        return o[0], o[1], o[2], float(bank.ref_yaw[row]), float(bank.ref_yaw_rate[row])

    @property
    def ref_yaw_offset_rad(self) -> float:
        """With an estimator: the heading error the last tick's reference was shifted by (0 without)."""
        return float(self._ref.bank.yaw_offset[self._ref.row])

    @property
    def t_s(self) -> float:
        """Simulated seconds since this node booted."""
        return self.batch.t_s - self._boot_t_s

    def _snap(self) -> _Snapshot:
        """State of this vehicle in MAVLink frames, once per physics step: its row of the batch's
        :class:`~vehicle_sim.estimates.EstimateTable` (every vehicle's, worked out in one pass)."""
        step = self.batch.step_count
        if self._snapshot is not None and self._snapshot_step == step:
            return self._snapshot
        # No snapshot yet (or dropped to re-read a state written in place): rebuild the table too.
        table = self._table.at(step, refresh=self._snapshot is None)
        i = self.index
        roll, pitch, true_yaw, p, q, r, yaw = table.rows[i]
        if self._spawn_is_start:  # the table's local NED arrays are about this vehicle's spawn point
            snap = _Snapshot(
                table.pos_ned_m[i],
                table.vel_ned_mps[i],
                roll,
                pitch,
                yaw,
                (p, q, r),
                table.true_pos_ned_m[i],
                table.true_vel_ned_mps[i],
                true_yaw,
            )
        else:
            pe0, pe1, pe2, ve0, ve1, ve2 = self.batch.state_rows(refresh=self._snapshot is None)[i][:6]
            sp = self.spawn_enu_m
            pos, vel = np.array([pe1 - sp[1], pe0 - sp[0], sp[2] - pe2]), np.array([ve1, ve0, -ve2])
            est = self.estimator
            est_pos, est_vel = (pos, vel) if est is None else (pos + est.pos_err_ned_m[i], vel + est.vel_err_ned_mps[i])
            snap = _Snapshot(est_pos, est_vel, roll, pitch, yaw, (p, q, r), pos, vel, true_yaw)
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

    @property
    def external_command(self) -> SetpointTarget | None:
        """The external target the reference followed at the last position step (None: the
        behaviour's own command, or disarmed)."""
        return self._external_cmd

    def target_arrays(self, target: SetpointTarget) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``target``'s position, velocity and acceleration as the smoother kernel takes them (those
        the last position step used when it is that step's command)."""
        if target is self._smooth_cmd:
            return self._smooth_cmd_arrays
        return _kernel_vec(target.pos_ned_m), _kernel_vec(target.vel_ned_mps), _kernel_vec(target.acc_ned_mps2)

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
        """Compute the command of the current behaviour and write the smoothed reference into the batch
        (:meth:`prepare_step`, the smoother's step, :meth:`finish_step`)."""
        self.prepare_step()
        self._bank.smooth()
        self.finish_step()

    def use_bank(self, bank: SmootherBank, row: int) -> None:
        """Keep the reference smoother in row ``row`` of ``bank`` (shared with the other nodes of a
        runner, which steps them together: :meth:`prepare_step`, ``bank.smooth()``,
        :meth:`finish_step`); the smoother's state moves there as it is."""
        if bank.dt_s != self._dt_position_s:
            raise ValueError(
                f"vehicle {self.sysid}: smoother bank of {bank.dt_s} s steps, the node's are {self._dt_position_s} s"
            )
        old, i = self._ref, int(row)
        ob, j = old.bank, old.row
        for name in (
            "stage_pos",
            "stage_vel",
            "stage_acc",
            "ref_yaw",
            "ref_yaw_rate",
            "flat",
            "first_out",
            "written",
            "yaw_offset",
            "received_t",
        ):
            getattr(bank, name)[i] = getattr(ob, name)[j]
        bank.out[:, i] = ob.out[:, j]
        self._bank = bank
        self._row_cmd = None  # the new row's command is written at the next step
        self._ref = _RefState.__new__(_RefState)
        self._ref.bank, self._ref.row = bank, i

    def prepare_step(self) -> None:
        """The first half of :meth:`before_step`: the command of the current behaviour written into the
        smoother's row (made due), or the smoother reset where the vehicle is (disarmed)."""
        if self.lockstep is not None:  # the setpoints whose window began
            self.lockstep.apply_due_setpoints(self.batch.t_s)
        if not self.armed:
            p = self.pos_ned()
            self._ref.reset(p, _ZERO3, _ZERO3, self.yaw_ned(), 0.0)
            self._hold_ned = p.copy()
            self._external_cmd = None
        else:
            cmd, limits = self._behaviour_command()
            self._smooth(cmd, limits, self._dt_position_s)

    def finish_step(self) -> None:
        """The second half of :meth:`before_step`, after the smoother's step: its reference written
        into the batch (shifted onto the estimate): one row of
        :func:`~vehicle_sim.estimates.write_references_kernel`, this vehicle's own state its input."""
        ref = self._ref
        bank = ref.bank
        est = self.estimator
        if est is None:
            state = _NO_STATE
        else:
            # The controllers fly on the estimate (SPEC §7.1): the kernel shifts the reference by minus
            # the estimation error, or at rest writes it as truth + (reference - estimate).
            e = self.est_row()
            snap = self._snap()
            state = (
                np.array([e[0:3]]),
                np.array([e[3:6]]),
                np.array([e[6]]),
                est.resting[self.index : self.index + 1],
                snap.true_pos_ned.reshape(1, 3),
                snap.pos_ned.reshape(1, 3),
                np.array([[snap.roll_frd, snap.pitch_frd, snap.true_yaw_ned, *snap.rates_frd, snap.yaw_ned]]),
            )
        rows = np.array([ref.row], dtype=np.int64)
        index, spawn, bad = self._write_index, self._write_spawn, self._write_bad
        out = self.batch.reference
        for _ in range(2):
            write_references_kernel(
                rows,
                index,
                _STATE_ROW,
                bank.out,
                bank.ref_yaw,
                bank.ref_yaw_rate,
                spawn,
                est is not None,
                *state,
                out.pos_enu_m,
                out.vel_enu_mps,
                out.acc_enu_mps2,
                out.jerk_enu_mps3,
                out.snap_enu_mps4,
                out.yaw_enu_rad,
                out.yaw_rate_enu_radps,
                bank.yaw_offset,
                bank.written,
                bad,
            )
            if not bad[0]:
                return
            # NaN/inf anywhere; cannot happen from validated inputs; never feed NaN: hold here.
            log.error(
                "vehicle %d: non-finite reference %s; holding", self.sysid, (*ref.out.ravel(), ref.yaw, ref.yaw_rate)
            )
            ref.reset(self.pos_ned(), _ZERO3, _ZERO3, self.yaw_ned(), 0.0)

    def _steps_per_position_update(self) -> int:
        rates = self.batch.rates
        return max(1, int(round(rates.physics_hz / rates.position_hz)))

    def after_step(self) -> None:
        """Advance the state machine (estimator, take-off/landing, failsafes) and send due telemetry
        (:meth:`advance_state`, the telemetry's ``send_due``, :meth:`finish_tick`)."""
        self.advance_state()
        self.telemetry.send_due()
        self.finish_tick()

    def advance_state(self) -> None:
        """The first part of :meth:`after_step`: the state machine after the physics step (lockstep's
        held commands, estimator start-up, take-off/landing, failsafes) and queued parameters sent."""
        gate = self.lockstep
        if gate is not None and gate.holds_commands:
            gate.apply_due_commands(self.batch.t_s)
        self._update_estimator()
        self._update_flight_state()
        self._params.send_queued()

    def finish_tick(self) -> None:
        """The last part of :meth:`after_step`, after the telemetry went out: lockstep's time report."""
        gate = self.lockstep
        if gate is not None:
            if gate.t0_s is not None and self._flies_by_itself():
                # Flying by itself (e.g. PX4 armed in HOLD before the switch to OFFBOARD): the stream's
                # windows end here and the next setpoint starts new ones. Kept, they would be behind the
                # vehicle when it takes setpoints again, and it would wait lockstep_release_wall_s (seconds of
                # wall time) for a release.
                gate.release()
            if gate.window_ended(self.batch.t_s):
                self.telemetry.report_time()

    # ================================================================== lockstep
    def lockstep_limit_s(self) -> float:
        """Batch time (s) this vehicle may be stepped to in lockstep; ``inf`` when it is not held
        (:meth:`vehicle_sim.lockstep.LockstepGate.limit_s`: lockstep off, no setpoint since the last
        release, or armed in a mode that flies by itself)."""
        gate = self.lockstep
        return math.inf if gate is None else gate.limit_s(self._flies_by_itself())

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
        self._ref.reset(p, _ZERO3, _ZERO3, self.yaw_ned(), 0.0)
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
        if behaviour is Behaviour.TAKEOFF and self._takeoff_target_ned is not None:
            limits = self.ap.motion_limits()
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
                self.failsafe = True
                self.telemetry.statustext(
                    MavSeverity.CRITICAL, f"Failsafe: setpoints lost, {behaviour_next.value} activated"
                )

        self._check_gcs_loss(t)

        if landed and landed_for >= LANDED_CONFIRM_S:
            after_landing_s, preflight_s = self.ap.auto_disarm_delays_s()
            landing = behaviour in (Behaviour.LAND, Behaviour.RTL) or self._flown_since_arm
            if landing and after_landing_s > 0 and landed_for >= LANDED_CONFIRM_S + after_landing_s:
                self.disarm("landed")
            elif (
                not self._flown_since_arm
                and preflight_s > 0
                and landed_for >= preflight_s
                and behaviour is not Behaviour.TAKEOFF
            ):
                self.disarm("auto preflight disarming")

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

    def _follows_target(self) -> bool:
        """This tick's command is the external target: the mode takes setpoints, a target is set, and
        the vehicle is in the air or its personality takes off on setpoints (checked in the order
        cheapest first: every tick of every vehicle asks)."""
        ap, mode = self.ap, self.mode
        return (
            self.target is not None
            and not self._guided_takeoff
            and mode.behaviour is Behaviour.EXTERNAL
            and ap.accepts_setpoints_in(mode)
            and (ap.setpoints_lift_off() or not self.landed)
        )

    def _command_kind(self) -> Behaviour:
        """Where this tick's command comes from: EXTERNAL (the external target), TAKEOFF, LAND, RTL or
        HOLD (the behaviour's own setpoint; also an external mode without a target, or a landed
        vehicle whose personality does not take off on setpoints)."""
        if self._follows_target():
            return Behaviour.EXTERNAL
        behaviour = self.effective_behaviour()
        if behaviour is Behaviour.TAKEOFF and self._takeoff_target_ned is not None:
            return Behaviour.TAKEOFF
        if behaviour is Behaviour.LAND or behaviour is Behaviour.RTL:
            return behaviour
        return Behaviour.HOLD

    def _behaviour_command(self):
        """(target in local NED with NaN = free, speed limits) for the current behaviour."""
        limits = self.ap.motion_limits()
        kind = self._command_kind()
        if kind is Behaviour.EXTERNAL:
            return self.target, (limits.horizontal_mps, limits.up_mps, limits.down_mps)
        cached = self._limit_arrays
        if cached is None or cached[0] is not limits:
            cached = self._limit_arrays = (limits, LimitArrays.of([limits]))
        lim = cached[1]
        pos = self._snap().pos_ned[None]
        if kind is Behaviour.RTL:
            phase, sp = rtl_setpoint(
                np.array([self.rtl_phase]), pos, self._hold_ned[None], self.home_ned[None], np.array([self.landed]), lim
            )
            self.rtl_phase = RtlPhase(int(phase[0]))
        else:
            sp = behaviour_setpoints(kind, [self], pos, lim)
        return _behaviour_target(sp, 0)

    def batched_behaviour(self) -> Behaviour | None:
        """The autonomous behaviour (TAKEOFF, LAND or HOLD) this tick's command comes from, when the
        runner may work out the setpoints of all such vehicles at once (:meth:`follow_behaviour`);
        None: :meth:`prepare_step`'s own path (disarmed, lockstep, an external target, RTL, a vehicle
        spawned away from its start point)."""
        if self.lockstep is not None or not self.armed or not self._spawn_is_start:
            return None
        kind = self._command_kind()
        return None if kind is Behaviour.EXTERNAL or kind is Behaviour.RTL else kind

    def follow_behaviour(self, sp: BehaviourSetpoint, row: int) -> None:
        """:meth:`prepare_step` with its behaviour's setpoint in row ``row`` of ``sp`` (worked out by the
        runner for all the vehicles of the behaviour, :meth:`batched_behaviour`)."""
        cmd, limits = _behaviour_target(sp, row)
        self._smooth(cmd, limits, self._dt_position_s)

    # ================================================================== reference smoother
    def _command_arrays(self, cmd: SetpointTarget) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``cmd``'s position, velocity and acceleration as the smoother kernel takes them.

        Writable float64 arrays only (the snapshot's are): a read-only array (a shared zero) is another
        numba type, and each new type compiles the kernel again mid-flight (ensure_compiled covers this
        one). An external target stays the same object for several ticks: its arrays are checked once.
        """
        if cmd is not self._smooth_cmd:
            self._smooth_cmd = cmd
            self._smooth_cmd_arrays = (
                _kernel_vec(cmd.pos_ned_m),
                _kernel_vec(cmd.vel_ned_mps),
                _kernel_vec(cmd.acc_ned_mps2),
            )
        return self._smooth_cmd_arrays

    def _write_command_row(
        self, cmd: SetpointTarget, limits: tuple[float, float, float], shaped: bool, yaw_max: float
    ) -> None:
        """``cmd``, its speed ``limits`` (horizontal, up, down) and yaw-rate limit into the smoother's
        row, unless the row holds them already (an external target stays for several ticks)."""
        if (
            cmd is self._row_cmd
            and limits == self._row_limits
            and yaw_max == self._row_yaw_max
            and shaped == self._row_shaped
        ):
            return
        bank, i = self._ref.bank, self._ref.row
        cmd_pos, cmd_vel, cmd_acc = self._command_arrays(cmd)
        cm = bank.cmd
        cm[0, i], cm[1, i], cm[2, i] = cmd_pos, cmd_vel, cmd_acc
        bank.yaw[i] = cmd.yaw_ned_rad
        bank.yaw_rate[i] = cmd.yaw_rate_ned_radps
        h_max, up_max, down_max = limits
        lim_row = bank.limits[i]
        lim_row[0], lim_row[1], lim_row[2] = h_max, down_max, up_max  # NED: +z is down
        bank.yaw_max[i] = yaw_max
        bank.shaped[i] = shaped
        bank.received_t[i] = cmd.received_t_s
        self._row_cmd, self._row_limits, self._row_yaw_max, self._row_shaped = cmd, limits, yaw_max, shaped

    def prepare_disarmed(self) -> bool:
        """:meth:`prepare_step` for a disarmed vehicle whose snapshot is its row of the batch's estimate
        table, but for the smoother's reset: True then, and the runner resets the rows of all such
        vehicles at once (:meth:`SmootherBank.reset_rows`). False (nothing done): any other case."""
        if self.armed or self.lockstep is not None or not self._spawn_is_start:
            return False
        self._hold_ned = self._snap().pos_ned.copy()
        self._external_cmd = None
        return True

    def prepare_external(self) -> bool:
        """:meth:`prepare_step` for a vehicle following its external target without a shaping of its
        personality (PX4 OFFBOARD), its snapshot its row of the batch's estimate table: the target
        written into the smoother's row if it changed; True then, and the runner fills the row's
        per-tick inputs for all such vehicles at once (:meth:`SmootherBank.follow_external`). False
        (nothing done): any other case, for :meth:`prepare_step`."""
        if self.lockstep is not None or not self.armed or not self._spawn_is_start:
            return False
        if not self._follows_target():
            return False
        target = self.target
        limits = self.ap.motion_limits()
        if limits.target_shaping is not None:
            return False
        self._write_command_row(
            target, (limits.horizontal_mps, limits.up_mps, limits.down_mps), False, limits.yaw_rate_radps
        )
        self._external_cmd = target
        return True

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
        All of it is :func:`~vehicle_sim.refsmooth.smooth_rows`, for this vehicle's row of its
        :class:`SmootherBank` (stepped with the bank's other rows; the batch smoother of
        ``formation_mc`` calls the same kernel). This writes the row and makes it due.
        """
        h_max, up_max, down_max = limits
        ref = self._ref
        snap = self._snap()
        hold_xy = bool(self.batch.state.on_ground[self.index])  # landed implies on the ground
        # Writable float64 arrays only (the snapshot's are): a read-only array (a shared zero) is another
        # numba type, and each new type compiles the kernel again mid-flight (ensure_compiled covers this one).
        # An external target stays the same object for several ticks: its arrays are checked once.
        cmd_pos, cmd_vel, cmd_acc = self._command_arrays(cmd)
        external = cmd is self.target
        self._external_cmd = cmd if external else None
        shaping = self.ap.motion_limits().target_shaping if external else None
        # An external target without a shaping is moved on between its samples by its own velocity and
        # acceleration (SPEC §3.4); the behaviour's own commands are not.
        age = self.t_s - cmd.received_t_s if external and shaping is None else math.nan
        if shaping is not None:  # the personality's own shaping of its external target (SPEC §7.2)
            lim = shaping
            nxt = ref.first_out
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
                nxt[0],
                nxt[1],
                nxt[2],
            )
        bank, i = ref.bank, ref.row
        self._write_command_row(cmd, limits, shaping is not None, self.ap.motion_limits().yaw_rate_radps)
        bank.age[i] = age
        act = bank.actual
        act[0, i], act[1, i] = snap.pos_ned, snap.vel_ned
        bank.hold[i] = hold_xy
        bank.due(i)  # advanced by SmootherBank.smooth with the other rows made due this tick
