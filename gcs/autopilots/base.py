"""Autopilot adapter interface: how to take control of one personality.

Each real autopilot wants a different sequence to accept external position
setpoints (SPEC §7). An :class:`AutopilotAdapter` hides that sequence behind
one interface; :func:`adapter_for` picks the adapter from HEARTBEAT.autopilot.
All quirks live in the subclasses (``px4.py``, ``ardupilot.py``), never as
``if autopilot == ...`` elsewhere.

Waiting for the estimator: a fresh vehicle refuses to arm until its
estimator has converged (MAV_RESULT_TEMPORARILY_REJECTED or FAILED, with a
"PreArm: ..." STATUSTEXT giving the reason). :meth:`AutopilotAdapter.arm`
retries until ``arm_timeout_s`` and reports each refusal through the
progress callback.
"""

from __future__ import annotations

import asyncio
import enum
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from gcs.link import Message, MessageSpec
from gcs.session import CommandResult, HeartbeatInfo, VehicleSession
from mavwire.enums import MavAutopilot, MavCmd, MavFrame, MavResult

# Called with a one-line human-readable status while an adapter waits.
ProgressFn = Callable[[str], None]

_MAV_SEVERITY_WARNING = 4

# Refusals that mean "not yet, try again" while the estimator warms up.
_RETRYABLE = (MavResult.TEMPORARILY_REJECTED, MavResult.FAILED, MavResult.DENIED, None)


class AutopilotKind(enum.Enum):
    """Autopilot personality, as ``gcs run --autopilot`` and mission files name it."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @classmethod
    def from_heartbeat_autopilot(cls, autopilot: int) -> AutopilotKind:
        """``ValueError`` for autopilots without an adapter."""
        if autopilot == MavAutopilot.PX4:
            return cls.PX4
        if autopilot == MavAutopilot.ARDUPILOTMEGA:
            return cls.ARDUPILOT
        raise ValueError(f"no adapter for MAV_AUTOPILOT {autopilot}")


@dataclass(frozen=True)
class AdapterTimeouts:
    """Mission-time limits of the engage sequence."""

    arm_timeout_s: float = 90.0
    """Keep retrying arming this long (ArduCopter SITL needs ~42 s of estimator warm-up)."""
    retry_period_s: float = 1.0
    """Wait between refused attempts."""
    mode_timeout_s: float = 10.0
    """Keep retrying a refused mode change this long."""
    takeoff_timeout_s: float = 30.0
    """Wait for a commanded takeoff to reach its altitude this long."""


@dataclass(frozen=True)
class LandRequest:
    """One way of asking a vehicle to land: a name for the user and the command that asks."""

    name: str
    """What the user is told is being tried ("NAV_LAND", "mode LAND")."""
    command: MavCmd
    params: tuple[float, ...]

    async def send(self, session: VehicleSession) -> CommandResult:
        """Send the request (the session retries a lost acknowledgement a few times)."""
        return await session.command_long(self.command, self.params)


@dataclass(frozen=True)
class LimitParam:
    """One autopilot parameter that limits how its vehicle follows external setpoints."""

    limit: str
    """The :class:`KinematicLimits` field it sets."""
    name: str
    """The parameter's name (``WPNAV_ACCEL``)."""
    to_si: Callable[[float], float]
    """Its value in the field's SI unit (cm/s^2 -> m/s^2, a tilt in degrees -> m/s^2)."""
    from_si: Callable[[float], float]
    """The inverse: the parameter value that allows an SI limit."""


@dataclass(frozen=True)
class KinematicLimits:
    """What a vehicle's autopilot lets its external setpoints do (None: not limited, or unknown)."""

    speed_xy_mps: float | None = None
    accel_xy_mps2: float | None = None
    jerk_xy_mps3: float | None = None
    speed_up_mps: float | None = None
    speed_down_mps: float | None = None
    accel_z_mps2: float | None = None
    jerk_z_mps3: float | None = None
    sources: tuple[tuple[str, str], ...] = ()
    """(field, parameter name) of every limit read."""

    def source(self, limit: str) -> str:
        """The parameter that set ``limit`` ("" if none)."""
        return dict(self.sources).get(limit, "")


LIMIT_FIELDS = (
    "speed_xy_mps",
    "accel_xy_mps2",
    "jerk_xy_mps3",
    "speed_up_mps",
    "speed_down_mps",
    "accel_z_mps2",
    "jerk_z_mps3",
)


def fleet_limits(limits: Sequence[tuple[int, KinematicLimits]]) -> tuple[KinematicLimits, dict[str, int]]:
    """The tightest of each limit over ``(sysid, limits)`` pairs (pure), and which vehicle sets it."""
    values: dict[str, float] = {}
    who: dict[str, int] = {}
    sources: dict[str, str] = {}
    for sysid, lim in limits:
        for f in LIMIT_FIELDS:
            v = getattr(lim, f)
            if v is not None and (f not in values or v < values[f]):
                values[f], who[f], sources[f] = v, sysid, lim.source(f)
    return KinematicLimits(**values, sources=tuple(sources.items())), who


class EngageError(RuntimeError):
    """The vehicle did not accept control (mode, arming or takeoff); the message says why."""


class AutopilotAdapter(ABC):
    """Take control of one vehicle and speak its setpoint dialect."""

    kind: AutopilotKind
    setpoint_type_mask: int
    """SET_POSITION_TARGET_LOCAL_NED ignore-bits (SPEC §7)."""
    streams_before_engage: bool
    """True: setpoints must already be flowing when :meth:`engage` is called."""

    def __init__(self, timeouts: AdapterTimeouts = AdapterTimeouts()) -> None:
        self.timeouts = timeouts

    # -- setpoints ---------------------------------------------------------------

    def setpoint_spec(
        self,
        sysid: int,
        time_boot_ms: int,
        pos_ned_m: np.ndarray,
        vel_ned_mps: np.ndarray,
        acc_ned_mps2: np.ndarray,
        yaw_ned_rad: float,
        compid: int = 1,
    ) -> MessageSpec:
        """SET_POSITION_TARGET_LOCAL_NED in the vehicle's own local NED frame (m, m/s, m/s^2, rad)."""
        return MessageSpec(
            "SET_POSITION_TARGET_LOCAL_NED",
            {
                "time_boot_ms": int(time_boot_ms) & 0xFFFFFFFF,
                "target_system": sysid,
                "target_component": compid,
                "coordinate_frame": int(MavFrame.LOCAL_NED),
                "type_mask": self.setpoint_type_mask,
                "x": float(pos_ned_m[0]),
                "y": float(pos_ned_m[1]),
                "z": float(pos_ned_m[2]),
                "vx": float(vel_ned_mps[0]),
                "vy": float(vel_ned_mps[1]),
                "vz": float(vel_ned_mps[2]),
                "afx": float(acc_ned_mps2[0]),
                "afy": float(acc_ned_mps2[1]),
                "afz": float(acc_ned_mps2[2]),
                "yaw": float(yaw_ned_rad),
                "yaw_rate": 0.0,
            },
        )

    # -- control sequence --------------------------------------------------------

    @abstractmethod
    def in_control_mode(self, heartbeat: HeartbeatInfo) -> bool:
        """True when the vehicle is in the mode that follows our setpoints."""

    @abstractmethod
    def mode_name(self, heartbeat: HeartbeatInfo) -> str:
        """Human-readable flight mode."""

    @abstractmethod
    async def engage(self, session: VehicleSession, progress: ProgressFn) -> None:
        """Put the vehicle under setpoint control, armed (and airborne where the
        autopilot requires a takeoff first). Raises :class:`EngageError`."""

    @abstractmethod
    async def resume(self, session: VehicleSession) -> CommandResult:
        """Ask an armed, flying vehicle back into the setpoint-following mode (one attempt)."""

    def limit_params(self) -> tuple[LimitParam, ...]:
        """The parameters that limit how the vehicle follows external setpoints (none by default)."""
        return ()

    async def read_limits(self, session: VehicleSession) -> KinematicLimits:
        """The vehicle's :class:`KinematicLimits`, read from its parameters (an unanswered read
        leaves that limit unknown)."""
        params = self.limit_params()
        # All at once, each with one resend: a parameter the vehicle lacks is never answered.
        raws = await asyncio.gather(*(session.read_param(p.name, retries=1) for p in params))
        values: dict[str, float] = {}
        sources = []
        for p, raw in zip(params, raws):
            if raw is not None and math.isfinite(raw) and raw > 0.0:
                values[p.limit] = p.to_si(raw)
                sources.append((p.limit, p.name))
        return KinematicLimits(**values, sources=tuple(sources))

    async def raise_limits(self, session: VehicleSession, wanted: KinematicLimits) -> list[str]:
        """Set every limiting parameter whose limit is below ``wanted``'s up to it; the changes made,
        as ``NAME old -> new`` (a parameter the vehicle would not set is left out)."""
        have = await self.read_limits(session)
        done = []
        for p in self.limit_params():
            want, now = getattr(wanted, p.limit), getattr(have, p.limit)
            if want is None or now is None or now >= want:
                continue
            value = p.from_si(want)
            got = await session.set_param(p.name, value)
            if got is not None and math.isclose(got, value, rel_tol=1e-4):
                done.append(f"{p.name} {p.from_si(now):g} -> {value:g}")
        return done

    @abstractmethod
    def land_requests(self) -> tuple[LandRequest, ...]:
        """The ways this autopilot accepts "land here", in the order to try them (the flight falls
        back to the next one when a request is refused, and starts over)."""

    @abstractmethod
    def return_request(self) -> LandRequest:
        """Return to launch and land there (only when the mission asks for it)."""

    @abstractmethod
    def is_landing_mode(self, heartbeat: HeartbeatInfo) -> bool:
        """True when the HEARTBEAT's mode lands the vehicle (a land request took effect, even if
        its acknowledgement was lost)."""

    async def disarm(self, session: VehicleSession) -> CommandResult:
        """MAV_CMD_COMPONENT_ARM_DISARM(0)."""
        return await session.command_long(MavCmd.COMPONENT_ARM_DISARM, (0.0,))

    # -- shared steps ------------------------------------------------------------

    async def set_mode(
        self, session: VehicleSession, params: tuple[float, ...], wanted: str, progress: ProgressFn
    ) -> None:
        """MAV_CMD_DO_SET_MODE with ``params``, retried while refused, until ``mode_timeout_s``."""
        await self._retry_command(
            session, MavCmd.DO_SET_MODE, params, self.timeouts.mode_timeout_s, f"mode {wanted}", progress
        )

    async def arm(self, session: VehicleSession, progress: ProgressFn) -> None:
        """Arm, retrying while the vehicle refuses (estimator warm-up), until ``arm_timeout_s``."""
        await self._retry_command(
            session, MavCmd.COMPONENT_ARM_DISARM, (1.0,), self.timeouts.arm_timeout_s, "arming", progress
        )

    async def _retry_command(
        self,
        session: VehicleSession,
        command: MavCmd,
        params: tuple[float, ...],
        timeout_s: float,
        what: str,
        progress: ProgressFn,
    ) -> None:
        reason = _PreArmReason(session)
        clock = session.clock
        start_s = clock.now_s()
        try:
            while True:
                result = await session.command_long(command, params)
                if result.accepted:
                    return
                waited_s = clock.now_s() - start_s
                if result.result not in _RETRYABLE or waited_s >= timeout_s:
                    raise EngageError(
                        f"vehicle {session.sysid}: {what} refused ({result.describe()})"
                        + (f": {reason.text}" if reason.text else "")
                    )
                progress(
                    f"vehicle {session.sysid}: waiting for {what} ({waited_s:.0f}/{timeout_s:.0f} s)"
                    + (f": {reason.text}" if reason.text else f": {result.describe()}")
                )
                await clock.sleep(self.timeouts.retry_period_s)
        finally:
            reason.close()


class _PreArmReason:
    """Remembers the latest warning-or-worse STATUSTEXT of a vehicle (the refusal reason:
    "PreArm: ...", "Preflight Fail: ...") while alive.

    A text longer than one message comes in chunks (MAVLink 2 ``id``, ``chunk_seq`` 0, 1, ...; PX4 splits
    "Arming denied: Resolve system health failures first" so): the next chunk of the same ``id`` is
    appended, so that the reason is the whole text, not its last chunk."""

    def __init__(self, session: VehicleSession) -> None:
        self.text = ""
        self._chunk: tuple[int, int] | None = None  # (id, chunk_seq) of the text's last chunk
        self.close = session.add_listener(self._on, ("STATUSTEXT",))

    def _on(self, msg: Message) -> None:
        if msg.name != "STATUSTEXT" or msg["severity"] > _MAV_SEVERITY_WARNING:
            return
        text_id, seq = int(msg.get("id") or 0), int(msg.get("chunk_seq") or 0)
        if seq > 0 and self._chunk == (text_id, seq - 1):
            self.text += str(msg["text"])
        else:
            self.text = str(msg["text"])
        self._chunk = (text_id, seq)


_REGISTRY: dict[AutopilotKind, type[AutopilotAdapter]] = {}


def register_adapter(cls: type[AutopilotAdapter]) -> type[AutopilotAdapter]:
    """Class decorator: ``cls`` is the adapter of its ``kind`` (each personality's module registers
    itself; :mod:`gcs.autopilots` imports them all)."""
    _REGISTRY[cls.kind] = cls
    return cls


def adapter_for(autopilot: int, timeouts: AdapterTimeouts = AdapterTimeouts()) -> AutopilotAdapter:
    """The adapter for HEARTBEAT.autopilot ``autopilot`` (``ValueError`` if none)."""
    kind = AutopilotKind.from_heartbeat_autopilot(autopilot)
    if kind not in _REGISTRY:
        raise ValueError(f"no adapter registered for {kind.value} (import gcs.autopilots)")
    return _REGISTRY[kind](timeouts)


async def wait_until(
    predicate: Callable[[], bool], session: VehicleSession, timeout_s: float, poll_s: float = 0.1
) -> bool:
    """Poll ``predicate`` on the session's clock until true or ``timeout_s`` passes; returns the last value.

    For state that telemetry updates continuously (altitude, landed state),
    where no single message marks the event.
    """
    deadline_s = session.clock.now_s() + timeout_s
    while not predicate():
        if session.clock.now_s() >= deadline_s:
            return False
        await session.clock.sleep(poll_s)
    return True


__all__ = [
    "register_adapter",
    "AdapterTimeouts",
    "AutopilotAdapter",
    "AutopilotKind",
    "EngageError",
    "KinematicLimits",
    "LandRequest",
    "LimitParam",
    "ProgressFn",
    "adapter_for",
    "fleet_limits",
    "wait_until",
]
