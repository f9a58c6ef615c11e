"""The interface every autopilot personality implements, and the domain types it speaks in.

A personality (:mod:`vehicle_sim.autopilots.px4`,
:mod:`vehicle_sim.autopilots.ardupilot`) holds *every* behaviour in which PX4
and ArduPilot differ on the wire: mode numbers and their HEARTBEAT encoding,
which modes need a position estimate, arming and take-off rules and the
result codes of refusals, how a ``type_mask`` combination is understood,
which frames are honoured, what happens when setpoints stop, parameter names
and encodings, default stream rates, estimator start-up times. The vehicle
node (:mod:`vehicle_sim.node`), its services (:mod:`vehicle_sim.services`) and
the behaviours (:mod:`vehicle_sim.behaviours`) are written once against this
interface and never ask which autopilot it is.

All positions here are in the vehicle's **local NED frame** (metres from its
EKF origin = spawn point), headings NED (from north, clockwise), as the
MAVLink messages carry them; the node converts to the simulator's ENU once.
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import Enum
from typing import Callable, Mapping, NamedTuple

import numpy as np

from mavwire.enums import MavAutopilot, MavFrame, MavModeFlag, MavResult
from mavwire.enums import PositionTargetTypemaskBits as TM
from vehicle_sim.mavlink.codec import Dialect
from vehicle_sim.mavlink.params import ParamDef, ParamEncoding, ParamStore


class Behaviour(Enum):
    """What the vehicle does in a mode (the node implements each once)."""

    HOLD = "hold"
    """Hold the position where the mode was entered (on the ground: stay there)."""
    TAKEOFF = "takeoff"
    """Climb vertically to the take-off altitude."""
    LAND = "land"
    """Descend at the landing speed, hold horizontal position, disarm when down."""
    RTL = "rtl"
    """Climb to the return altitude, fly home, land."""
    EXTERNAL = "external"
    """Follow the setpoints of SET_POSITION_TARGET_* (PX4 OFFBOARD, ArduPilot GUIDED)."""


@dataclass(frozen=True)
class Mode:
    """A personality's flight mode."""

    name: str
    """Human name as the autopilot's ground stations print it ("OFFBOARD", "GUIDED")."""
    custom_mode: int
    """HEARTBEAT custom_mode value."""
    behaviour: Behaviour
    needs_position: bool
    """Refused until the estimator has an origin (local position valid)."""
    flags: int = 0
    """Extra MAV_MODE_FLAG bits of HEARTBEAT base_mode in this mode (AUTO, GUIDED, MANUAL_INPUT...)."""


@dataclass(frozen=True)
class Refusal:
    """Why a request was refused: the COMMAND_ACK result and a STATUSTEXT line (may be empty)."""

    result: MavResult
    text: str = ""


@dataclass(frozen=True)
class VehicleView:
    """What a personality may look at to decide (a snapshot taken by the node)."""

    t_s: float
    armed: bool
    landed: bool
    origin_set: bool
    estimator_ready: bool
    mode: Mode
    pos_ned_m: np.ndarray
    """(3,) current local NED position, m."""
    vel_ned_mps: np.ndarray
    yaw_ned_rad: float
    home_alt_amsl_m: float
    """Home altitude AMSL (for AMSL altitudes in commands), m."""
    setpoint_stream_alive: bool
    """Setpoints have been arriving at >= 2 Hz up to now (SPEC §7, PX4 offboard entry rule)."""


@dataclass(frozen=True)
class SetpointTarget:
    """An external setpoint in absolute local NED; NaN = that component is not commanded.

    Built by a personality from SET_POSITION_TARGET_* (offsets and body
    frames already resolved against the state when it arrived). Per axis the
    node tracks position (with velocity/acceleration feed-forward) if given,
    else velocity (integrating a position reference), else acceleration,
    else holds.
    """

    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    acc_ned_mps2: np.ndarray
    yaw_ned_rad: float = math.nan
    yaw_rate_ned_radps: float = math.nan
    received_t_s: float = 0.0
    type_mask: int = 0
    frame: int = MavFrame.LOCAL_NED

    # Asked every tick (ArduPilot's setpoint loss): computed once per target (its arrays are never written).
    @functools.cached_property
    def has_velocity_or_acceleration(self) -> bool:
        return bool(np.isfinite(self.vel_ned_mps).any() or np.isfinite(self.acc_ned_mps2).any())

    @functools.cached_property
    def has_position(self) -> bool:
        return bool(np.isfinite(self.pos_ned_m).any())

    @classmethod
    def of(
        cls,
        pos_ned_m: np.ndarray,
        vel_ned_mps: np.ndarray,
        acc_ned_mps2: np.ndarray,
        yaw_ned_rad: float,
        yaw_rate_ned_radps: float,
        received_t_s: float,
        type_mask: int,
        frame: int,
    ) -> SetpointTarget:
        """The same target as the constructor given every field, built at a third of its cost (one
        target per setpoint received: the frozen dataclass's ``__init__`` sets its eight fields one
        ``object.__setattr__`` at a time; this gives the instance its attribute dictionary whole)."""
        target = _new_object(cls)
        _set_attribute(
            target,
            "__dict__",
            {
                "pos_ned_m": pos_ned_m,
                "vel_ned_mps": vel_ned_mps,
                "acc_ned_mps2": acc_ned_mps2,
                "yaw_ned_rad": yaw_ned_rad,
                "yaw_rate_ned_radps": yaw_rate_ned_radps,
                "received_t_s": received_t_s,
                "type_mask": type_mask,
                "frame": frame,
            },
        )
        return target

    @classmethod
    def hold_at(cls, pos_ned_m: np.ndarray, yaw_ned_rad: float, t_s: float) -> SetpointTarget:
        """Stop and hold ``pos_ned_m`` (zero velocity, heading kept)."""
        return cls(
            np.array(pos_ned_m, dtype=float),
            np.zeros(3),
            np.full(3, math.nan),
            yaw_ned_rad,
            math.nan,
            t_s,
            int(TM.AX_IGNORE | TM.AY_IGNORE | TM.AZ_IGNORE | TM.YAW_RATE_IGNORE),
        )

    @classmethod
    def stop(cls, yaw_ned_rad: float, t_s: float) -> SetpointTarget:
        """Come to rest and hold where the vehicle stops (nothing commanded: zero velocity; heading kept).

        Unlike :meth:`hold_at` the reference does not turn back to where the stop began."""
        nan3 = np.full(3, math.nan)
        return cls(
            nan3, nan3.copy(), nan3.copy(), yaw_ned_rad, math.nan, t_s, int(ALL_AXES_IGNORED | TM.YAW_RATE_IGNORE)
        )


_new_object = object.__new__
_set_attribute = object.__setattr__


class SetpointLossAction(Enum):
    """What the vehicle does when its external setpoints stop."""

    NONE = "none"
    HOLD = "hold"
    LAND = "land"
    RTL = "rtl"
    STOP_MOTION = "stop"  # ArduPilot: velocity/acceleration target expired -> come to rest and hold, stay in mode


@dataclass(frozen=True)
class TargetShaping:
    """Limits of the jerk-limited shaping of external targets (SPEC §7.2), SI units.

    A personality whose autopilot shapes its external targets itself (ArduCopter GUIDED) gives
    these; the node then feeds the target through :func:`vehicle_sim.refsmooth.shape_translation`
    instead of the reference smoother.
    """

    speed_xy_mps: float
    """Largest horizontal correction speed (norm), m/s."""
    speed_up_mps: float
    """Largest climbing correction speed, m/s."""
    speed_down_mps: float
    """Largest descending correction speed, m/s."""
    accel_xy_mps2: float
    """Largest horizontal correction acceleration (norm), m/s^2."""
    accel_z_mps2: float
    """Largest vertical correction acceleration, m/s^2."""
    jerk_xy_mps3: float
    """Largest rate of change of the horizontal acceleration (norm), feed-forward included, m/s^3."""
    jerk_z_mps3: float
    """Largest rate of change of the vertical acceleration, m/s^3."""
    target_timeout_s: float
    """The target moves on with its own velocity and acceleration for at most this long after it was
    received; then both are dropped and it stays where they carried it, s."""


@dataclass(frozen=True)
class MotionLimits:
    """Speed limits of autonomous motion and of the setpoint smoother, SI units."""

    horizontal_mps: float
    """Limit of the setpoint smoother (external position steps), m/s."""
    cruise_mps: float
    """Horizontal speed of autonomous motion (RTL, reposition), m/s."""
    up_mps: float
    down_mps: float
    takeoff_up_mps: float
    land_down_mps: float
    yaw_rate_radps: float
    rtl_alt_m: float
    """Return altitude above home, m."""
    takeoff_acceptance_m: float
    """Take-off is complete within this height of the target."""
    tilt_max_rad: float = math.inf
    """The autopilot's own limit on the tilt the position loop asks for (PX4 ``MPC_TILTMAX_AIR``); the
    controllers fly with the smaller of it and their own ``CTL_TILT_MAX``, rad (inf: none)."""
    target_shaping: TargetShaping | None = None
    """How external targets are shaped (None: through the reference smoother, as PX4 passes its
    offboard setpoints to the position controller unshaped)."""


@dataclass(frozen=True)
class FirmwareIdentity:
    flight_sw_version: int
    vendor_id: int
    product_id: int
    capabilities: int
    git_hash: bytes = b"\x00" * 8


_POS_BITS = (TM.X_IGNORE, TM.Y_IGNORE, TM.Z_IGNORE)
_VEL_BITS = (TM.VX_IGNORE, TM.VY_IGNORE, TM.VZ_IGNORE)
_ACC_BITS = (TM.AX_IGNORE, TM.AY_IGNORE, TM.AZ_IGNORE)
_TYPEMASK_POS = TM.X_IGNORE | TM.Y_IGNORE | TM.Z_IGNORE
_TYPEMASK_VEL = TM.VX_IGNORE | TM.VY_IGNORE | TM.VZ_IGNORE
_TYPEMASK_ACC = TM.AX_IGNORE | TM.AY_IGNORE | TM.AZ_IGNORE


def rotate_body_to_local(vec_body_ned: np.ndarray, yaw_ned_rad: float) -> np.ndarray:
    """Rotate a vector given in the yaw-only "body" NED frame (x forward, y right) into local NED."""
    c, s = math.cos(yaw_ned_rad), math.sin(yaw_ned_rad)
    x, y, z = vec_body_ned
    return np.array([c * x - s * y, s * x + c * y, z])


class LocalSetpointFields(NamedTuple):
    """The fields of SET_POSITION_TARGET_LOCAL_NED (or a GLOBAL_INT one already mapped to local NED).

    A named tuple: one is built per setpoint received (50 Hz per vehicle)."""

    frame: int
    type_mask: int
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: float
    yaw_rate: float

    @classmethod
    def from_message(cls, f: Mapping[str, float]) -> LocalSetpointFields:
        # One array for the nine components (built per setpoint); pos/vel/acc are its thirds.
        v = np.array([f["x"], f["y"], f["z"], f["vx"], f["vy"], f["vz"], f["afx"], f["afy"], f["afz"]], dtype=float)
        return cls(
            int(f["coordinate_frame"]),
            int(f["type_mask"]),
            v[0:3],
            v[3:6],
            v[6:9],
            float(f["yaw"]),
            float(f["yaw_rate"]),
        )


# Range checks on commanded values (beyond them the setpoint is refused as corrupt).
MAX_POSITION_M = 100_000.0
MAX_SPEED_MPS = 50.0
MAX_ACCEL_MPS2 = 50.0
MAX_YAW_RATE_RADPS = 20.0


def validate_used_fields(sp: LocalSetpointFields, *, per_axis: bool) -> str | None:
    """Check that every component the type_mask uses is finite and in range; text of the problem or None.

    NaN in an *ignored* field is fine (MAVSDK fills ignored fields with NaN).
    """
    tm = sp.type_mask
    values = _as_list(sp.pos) + _as_list(sp.vel) + _as_list(sp.acc)
    # The usual setpoint uses every component and all are fine: one pass; otherwise the detailed loop.
    if tm & ALL_AXES_IGNORED or not _all_in_range(values):
        problem = _first_bad_component(values, tm, per_axis)
        if problem:
            return problem
    if not tm & TM.YAW_IGNORE and not (math.isfinite(sp.yaw) and abs(sp.yaw) <= 4 * math.pi):
        return "yaw not finite or out of range"
    if not tm & TM.YAW_RATE_IGNORE and not (math.isfinite(sp.yaw_rate) and abs(sp.yaw_rate) <= MAX_YAW_RATE_RADPS):
        return "yaw rate not finite or out of range"
    return None


def _all_in_range(values: list[float]) -> bool:
    """All nine components finite and in range (``abs(x) <= limit`` is False for NaN and inf too)."""
    p0, p1, p2, v0, v1, v2, a0, a1, a2 = values
    return (
        abs(p0) <= MAX_POSITION_M
        and abs(p1) <= MAX_POSITION_M
        and abs(p2) <= MAX_POSITION_M
        and abs(v0) <= MAX_SPEED_MPS
        and abs(v1) <= MAX_SPEED_MPS
        and abs(v2) <= MAX_SPEED_MPS
        and abs(a0) <= MAX_ACCEL_MPS2
        and abs(a1) <= MAX_ACCEL_MPS2
        and abs(a2) <= MAX_ACCEL_MPS2
    )


def _first_bad_component(values: list[float], tm: int, per_axis: bool) -> str | None:
    """The first used component that is not finite or out of range, as text (None if all are fine)."""
    for (label, axis, bit, group_bits, limit), v in zip(_CHECKS, values):
        if per_axis:
            if tm & bit:
                continue
        elif tm & group_bits == group_bits:
            continue
        if not math.isfinite(v):
            return f"{label} {axis} is not finite"
        if abs(v) > limit:
            return f"{label} {axis} {v:g} out of range"
    return None


def _as_list(vec) -> list[float]:
    return vec.tolist() if isinstance(vec, np.ndarray) else [float(v) for v in vec]


ALL_AXES_IGNORED = _TYPEMASK_POS | _TYPEMASK_VEL | _TYPEMASK_ACC
"""The nine position/velocity/acceleration ignore bits of a type_mask."""
BODY_FRAMES = frozenset({MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED})
"""Frames whose vectors are in the yaw-aligned body frame."""
# (label, axis, ignore bit, the group's ignore bits, limit) of the nine components, in field order.
_CHECKS = tuple(
    (label, axis, bit, group_bits, limit)
    for label, bits, group_bits, limit in (
        ("position", _POS_BITS, _TYPEMASK_POS, MAX_POSITION_M),
        ("velocity", _VEL_BITS, _TYPEMASK_VEL, MAX_SPEED_MPS),
        ("acceleration", _ACC_BITS, _TYPEMASK_ACC, MAX_ACCEL_MPS2),
    )
    for axis, bit in zip("xyz", bits)
)


PLAIN_SETPOINT_EXCLUDED_BITS = ALL_AXES_IGNORED | TM.FORCE_SET
"""A plain setpoint's type_mask has none of these bits: every axis used, no force."""
_MAX_YAW_RAD = 4 * math.pi
"""Largest yaw magnitude taken (as :func:`validate_used_fields` checks it), rad."""
_LOCAL_NED = int(MavFrame.LOCAL_NED)


class Personality(ABC):
    """An autopilot personality (one instance per vehicle; it owns that vehicle's parameter store)."""

    name: str
    mav_autopilot: MavAutopilot
    dialect: Dialect
    param_encoding: ParamEncoding
    streams_need_inbound: bool
    """True: stream telemetry (other than HEARTBEAT) on a link only after a packet arrived on it."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.params = ParamStore(self.param_defs(), self.param_encoding)

    def add_params(self, extra: list[ParamDef]) -> None:
        """Append simulator parameters (gains, wind) after the personality's own (rebuilds the store at boot)."""
        self.params = ParamStore(self.param_defs() + list(extra), self.param_encoding)

    # ---------------------------------------------------------------- identity
    @abstractmethod
    def identity(self) -> FirmwareIdentity: ...

    @abstractmethod
    def param_defs(self) -> list[ParamDef]:
        """Personality parameters (failsafe, limits, sysid, ...); the node appends gains and wind."""

    @abstractmethod
    def default_stream_rates_hz(self) -> dict[str, float]:
        """MAVLink name -> default rate (simulated Hz) on a link."""

    def request_data_stream_groups(self) -> dict[int, tuple[str, ...]]:
        """MAV_DATA_STREAM id -> messages (legacy REQUEST_DATA_STREAM); empty if unsupported."""
        return {}

    @abstractmethod
    def estimator_delays_s(self) -> tuple[float, float]:
        """Default ``(origin_set_s, ready_to_arm_s)`` after boot, simulated seconds (the position
        estimate becomes valid, home is set and arming allowed at ``ready_to_arm_s``)."""

    @abstractmethod
    def gps_health_from_receiver(self) -> bool:
        """Where SYS_STATUS's GPS health bit comes from: True, the receiver's own health, good from boot
        (ArduPilot); False, the estimator's GPS checks, good once the position estimate is valid (PX4)."""

    @abstractmethod
    def prearm_check_in_present_and_enabled(self) -> bool:
        """Where SYS_STATUS carries MAV_SYS_STATUS_PREARM_CHECK: True, in all three masks, healthy while the
        checks pass (ArduPilot); False, in ``health`` only, set while the vehicle can arm (PX4)."""

    @abstractmethod
    def estimator_report_message(self) -> str:
        """The estimator's status message this autopilot sends: ESTIMATOR_STATUS or EKF_STATUS_REPORT."""

    @abstractmethod
    def set_home_refusal(self, view: VehicleView) -> Refusal | None:
        """Why MAV_CMD_DO_SET_HOME is refused now (no valid position estimate yet), or None."""

    # ---------------------------------------------------------------- modes
    @abstractmethod
    def modes(self) -> tuple[Mode, ...]: ...

    @abstractmethod
    def boot_mode(self) -> Mode: ...

    @abstractmethod
    def mode_for(self, behaviour: Behaviour) -> Mode:
        """The mode commands like NAV_LAND / NAV_RETURN_TO_LAUNCH / NAV_LOITER_UNLIM switch to."""

    def mode_after_disarm(self, mode: Mode) -> Mode:
        """Mode after a disarm in ``mode`` (default: unchanged)."""
        return mode

    @abstractmethod
    def estimator_texts(self) -> tuple[str, str]:
        """STATUSTEXT lines announcing ``(origin set, ready to arm)``."""

    def mode_after_takeoff(self) -> Mode:
        """Mode entered once a take-off completes (PX4: AUTO.LOITER; ArduPilot: stays GUIDED)."""
        return self.mode_for(Behaviour.HOLD)

    @abstractmethod
    def decode_mode(self, base_mode: int, custom_mode: int, custom_sub_mode: int) -> Mode | None:
        """Mode named by DO_SET_MODE params 1-3 or SET_MODE; None if no such mode."""

    @abstractmethod
    def decode_heartbeat_custom(self, custom_mode: int) -> Mode | None:
        """Mode named by a HEARTBEAT-style custom_mode (the SET_MODE message)."""

    @abstractmethod
    def mode_refusal(self, mode: Mode, view: VehicleView) -> Refusal | None:
        """Why switching to ``mode`` is refused now, or None."""

    def unknown_mode_refusal(self) -> Refusal:
        return Refusal(MavResult.UNSUPPORTED, "")

    def heartbeat_base_flags(self, mode: Mode, armed: bool) -> int:
        flags = int(MavModeFlag.CUSTOM_MODE_ENABLED) | mode.flags
        if armed:
            flags |= int(MavModeFlag.SAFETY_ARMED)
        return flags

    # ---------------------------------------------------------------- arming / take-off
    @abstractmethod
    def arm_refusal(self, view: VehicleView) -> Refusal | None: ...

    def force_disarm(self, param2: float) -> bool:
        """COMPONENT_ARM_DISARM param2 magic that forces a disarm in the air (both autopilots: 21196)."""
        return int(param2) == 21196

    @abstractmethod
    def disarm_refusal(self, view: VehicleView, forced: bool) -> Refusal | None: ...

    @abstractmethod
    def takeoff(self, view: VehicleView, param7_alt: float) -> tuple[Refusal | None, float, Mode | None]:
        """NAV_TAKEOFF: ``(refusal, target altitude above home in m, mode to enter or None to stay)``."""

    @abstractmethod
    def auto_disarm_delays_s(self) -> tuple[float, float]:
        """``(after landing, after arming without take-off)``, s; <= 0 disables."""

    # ---------------------------------------------------------------- setpoints
    @abstractmethod
    def accepts_setpoints_in(self, mode: Mode) -> bool:
        """Whether SET_POSITION_TARGET_* is acted on in ``mode`` (it is still counted for the stream rule)."""

    def remembers_setpoints_outside_mode(self) -> bool:
        """True if setpoints received outside the external mode are kept and used on entry (PX4)."""
        return False

    @abstractmethod
    def setpoints_lift_off(self) -> bool:
        """True if an external setpoint above the ground takes an armed, landed vehicle off (PX4 OFFBOARD)."""

    @abstractmethod
    def interpret_local(
        self, sp: LocalSetpointFields, t_s: float, view: Callable[[], VehicleView]
    ) -> SetpointTarget | Refusal | None:
        """Turn SET_POSITION_TARGET_LOCAL_NED into an absolute target, a refusal, or None (silently ignored).

        ``t_s``: now (simulated s since boot, the target's ``received_t_s``); ``view()`` builds the
        state, asked only when the frame must be resolved against it (offset and body frames). The
        target may share the arrays of ``sp``.
        """

    def plain_local_target(self, values: tuple, t_s: float) -> SetpointTarget | None:
        """:meth:`interpret_local`'s target for a plain SET_POSITION_TARGET_LOCAL_NED, at a fraction of its
        cost (50 setpoints per second per vehicle); None for any other setpoint (ask :meth:`interpret_local`,
        which also words the refusals).

        ``values``: the message's ``(coordinate_frame, type_mask, x, y, z, vx, vy, vz, afx, afy, afz,
        yaw, yaw_rate)``, MAVLink units (local NED, m, m/s, m/s^2, rad, rad/s). Plain: frame
        LOCAL_NED, no bit of :data:`PLAIN_SETPOINT_EXCLUDED_BITS` in the type_mask (every axis used, no
        force), the nine components finite and in range, yaw and yaw rate too where used. Both
        autopilots take such a setpoint as it is -- PX4 and ArduPilot alike follow all nine components
        and the yaw and yaw rate not ignored -- so the target is the nine values (position, velocity
        and acceleration views of one array), yaw and yaw rate NaN where ignored, received at ``t_s``
        (simulated s since boot). A personality that takes plain setpoints otherwise overrides this.
        """
        # The conversions of LocalSetpointFields.from_message, so that any input it takes is taken alike.
        frame, tm = int(values[0]), int(values[1])
        if frame != _LOCAL_NED or tm & PLAIN_SETPOINT_EXCLUDED_BITS:
            return None
        yaw, yaw_rate = float(values[11]), float(values[12])
        v = np.array(values[2:11], dtype=float)
        x, y, z, vx, vy, vz, afx, afy, afz = v.tolist()
        # The checks of validate_used_fields in one pass, as comparisons (no call per component):
        # ``-limit <= v <= limit`` is ``abs(v) <= limit``, False for NaN and inf too.
        p, s, a = MAX_POSITION_M, MAX_SPEED_MPS, MAX_ACCEL_MPS2
        if not (
            -p <= x <= p
            and -p <= y <= p
            and -p <= z <= p
            and -s <= vx <= s
            and -s <= vy <= s
            and -s <= vz <= s
            and -a <= afx <= a
            and -a <= afy <= a
            and -a <= afz <= a
        ):
            return None
        if tm & TM.YAW_IGNORE:
            yaw = math.nan
        elif not -_MAX_YAW_RAD <= yaw <= _MAX_YAW_RAD:
            return None
        if tm & TM.YAW_RATE_IGNORE:
            yaw_rate = math.nan
        elif not -MAX_YAW_RATE_RADPS <= yaw_rate <= MAX_YAW_RATE_RADPS:
            return None
        return SetpointTarget.of(v[0:3], v[3:6], v[6:9], yaw, yaw_rate, t_s, tm, frame)

    @abstractmethod
    def global_alt_frames(self) -> dict[int, str]:
        """SET_POSITION_TARGET_GLOBAL_INT frames honoured -> altitude reference ("amsl" | "relative")."""

    def reports_received_target(self) -> bool:
        """What POSITION_TARGET_LOCAL_NED carries while the vehicle follows an external target.

        True: the target as received, moved on by its own velocity and acceleration
        (:func:`vehicle_sim.refsmooth.propagate_target`), with yaw ignored (ArduCopter); False: the
        reference the controllers track (PX4, whose offboard setpoints reach its controller unshaped).
        """
        return False

    @abstractmethod
    def setpoint_loss(self, target: SetpointTarget, t_s: float) -> SetpointLossAction:
        """What to do at ``t_s`` (simulated s since boot) given the last target (called every tick
        while external setpoints are in use: the decision is on time and the target alone)."""

    def is_gcs_heartbeat(self, src_system: int, mav_type: int) -> bool:
        """True if this HEARTBEAT keeps the ground-station link alive (data-link loss failsafe)."""
        return False

    def gcs_loss(self, silence_s: float) -> SetpointLossAction:
        """What to do after ``silence_s`` without a ground-station heartbeat (armed, once per loss).

        Called every tick. HOLD, LAND or RTL engage the failsafe; NONE waits (or the failsafe is
        disabled)."""
        return SetpointLossAction.NONE

    # ---------------------------------------------------------------- tunables
    def motion_limits(self) -> MotionLimits:
        """Speed limits from the current parameters (cached until a parameter changes)."""
        cached = getattr(self, "_limits_cache", None)
        if cached is None or cached[0] != self.params.version or cached[1] is not self.params:
            cached = (self.params.version, self.params, self._motion_limits())
            self._limits_cache = cached
        return cached[2]

    @abstractmethod
    def _motion_limits(self) -> MotionLimits: ...

    @abstractmethod
    def prearm_text(self) -> str: ...

    @abstractmethod
    def sysid_param(self) -> str: ...

    # ---------------------------------------------------------------- shared helpers
    @staticmethod
    def resolve_frame(
        sp: LocalSetpointFields,
        view: Callable[[], VehicleView],
        *,
        body_ned_is_offset: bool,
        offset_frames: frozenset[int],
        body_frames: frozenset[int] = BODY_FRAMES,
    ) -> LocalSetpointFields:
        """Resolve offset and body frames into absolute local NED.

        ``body_frames``: vectors are in the yaw-aligned body frame (rotated by
        the current heading); ``offset_frames``: positions are offsets from
        the current position. Yaw in BODY_OFFSET_NED is relative to the
        current heading. ``view()`` builds the current state; a LOCAL_NED setpoint (the usual case)
        is already absolute and returned as it is, without building it.
        """
        frame = sp.frame
        if frame == MavFrame.LOCAL_NED:
            return sp
        view = view()
        pos, vel, acc, yaw = sp.pos, sp.vel, sp.acc, sp.yaw
        if frame in body_frames:
            pos = rotate_body_to_local(pos, view.yaw_ned_rad)
            vel = rotate_body_to_local(vel, view.yaw_ned_rad)
            acc = rotate_body_to_local(acc, view.yaw_ned_rad)
        if frame in offset_frames or (body_ned_is_offset and frame == MavFrame.BODY_NED):
            pos = pos + view.pos_ned_m
        if frame == MavFrame.BODY_OFFSET_NED and math.isfinite(yaw):
            yaw = view.yaw_ned_rad + yaw
        return LocalSetpointFields(MavFrame.LOCAL_NED, sp.type_mask, pos, vel, acc, yaw, sp.yaw_rate)
