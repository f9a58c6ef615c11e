"""ArduPilot (Copter) adapter: GUIDED, arm, MAV_CMD_NAV_TAKEOFF, then position targets (SPEC §7).

ArduCopter will not leave the ground on position targets alone: it must be
armed in GUIDED and told to take off (NAV_TAKEOFF is accepted only armed,
landed and in GUIDED). :meth:`engage` takes off to ``takeoff_alt_m`` and
returns once the vehicle is near it; the flight then streams position
targets, which take over. Mode numbers are Copter's. Landing: mode LAND, else MAV_CMD_NAV_LAND.

Setpoint mask: 3072 (position + velocity + acceleration; ignore yaw and yaw
rate) as ArduPilot's GUIDED documentation lists it; the vehicle holds the
heading it took off with, which the mission sets at spawn.

Limits: ArduCopter shapes a GUIDED position/velocity/acceleration target with its own speed,
acceleration and jerk limits (``WPNAV_*``, ``PSC_JERK_*``), so a plan that asks more is flown late;
:meth:`ArduPilotAdapter.limit_params` names them, and the flight plans within them.
"""

from __future__ import annotations

import enum

from gcs.autopilots.base import (
    AutopilotAdapter,
    AutopilotKind,
    EngageError,
    LandRequest,
    LimitParam,
    ProgressFn,
    register_adapter,
    wait_until,
)
from gcs.session import CommandResult, HeartbeatInfo, VehicleSession
from mavwire.enums import MavCmd, MavModeFlag


class CopterMode(enum.IntEnum):
    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


@register_adapter
class ArduPilotAdapter(AutopilotAdapter):
    kind = AutopilotKind.ARDUPILOT
    setpoint_type_mask = 3072
    streams_before_engage = False
    takeoff_alt_m = 1.0
    """NAV_TAKEOFF altitude above the take-off point, m; the formation's climb continues from there."""
    takeoff_reached_fraction = 0.8
    """Engage returns once this fraction of ``takeoff_alt_m`` is reached."""

    def in_control_mode(self, heartbeat: HeartbeatInfo) -> bool:
        return heartbeat.custom_mode == CopterMode.GUIDED

    def mode_name(self, heartbeat: HeartbeatInfo) -> str:
        mode = heartbeat.custom_mode
        return CopterMode(mode).name if mode in CopterMode._value2member_map_ else f"mode{mode}"

    def _mode_params(self, mode: CopterMode) -> tuple[float, ...]:
        return (float(MavModeFlag.CUSTOM_MODE_ENABLED), float(mode), 0.0)

    async def engage(self, session: VehicleSession, progress: ProgressFn) -> None:
        progress(f"vehicle {session.sysid}: GUIDED")
        await self.set_mode(session, self._mode_params(CopterMode.GUIDED), "GUIDED", progress)
        progress(f"vehicle {session.sysid}: arming")
        await self.arm(session, progress)
        start = session.latest("LOCAL_POSITION_NED")
        start_alt_m = -start["z"] if start is not None else 0.0
        progress(f"vehicle {session.sysid}: takeoff to {self.takeoff_alt_m:.1f} m")
        result = await session.command_long(
            MavCmd.NAV_TAKEOFF, (0.0, 0.0, 0.0, float("nan"), float("nan"), float("nan"), self.takeoff_alt_m)
        )
        if not result.accepted:
            raise EngageError(f"vehicle {session.sysid}: takeoff refused ({result.describe()})")

        def climbed() -> bool:
            pos = session.latest("LOCAL_POSITION_NED")
            return pos is not None and -pos["z"] - start_alt_m >= self.takeoff_reached_fraction * self.takeoff_alt_m

        if not await wait_until(climbed, session, self.timeouts.takeoff_timeout_s):
            raise EngageError(
                f"vehicle {session.sysid}: takeoff did not reach {self.takeoff_alt_m:.1f} m "
                f"in {self.timeouts.takeoff_timeout_s:.0f} s"
            )

    async def resume(self, session: VehicleSession) -> CommandResult:
        return await session.command_long(MavCmd.DO_SET_MODE, self._mode_params(CopterMode.GUIDED))

    def limit_params(self) -> tuple[LimitParam, ...]:
        # ArduCopter/mode_guided.cpp ModeGuided::pva_control_start; the jerk limits set in
        # AC_PosControl::set_max_speed_accel_NE_m / _U_m (libraries/AC_AttitudeControl).
        cm, m = (lambda v: v / 100.0, lambda v: v * 100.0), (lambda v: v, lambda v: v)
        return (
            LimitParam("speed_xy_mps", "WPNAV_SPEED", *cm),
            LimitParam("accel_xy_mps2", "WPNAV_ACCEL", *cm),
            LimitParam("jerk_xy_mps3", "PSC_JERK_XY", *m),
            LimitParam("speed_up_mps", "WPNAV_SPEED_UP", *cm),
            LimitParam("speed_down_mps", "WPNAV_SPEED_DN", *cm),
            LimitParam("accel_z_mps2", "WPNAV_ACCEL_Z", *cm),
            LimitParam("jerk_z_mps3", "PSC_JERK_Z", *m),
        )

    def land_requests(self) -> tuple[LandRequest, ...]:
        return (
            LandRequest("mode LAND", MavCmd.DO_SET_MODE, self._mode_params(CopterMode.LAND)),
            # Copter: latitude/longitude 0 = land where it is
            LandRequest("NAV_LAND", MavCmd.NAV_LAND, (0.0, 0.0, 0.0, float("nan"), 0.0, 0.0, 0.0)),
        )

    def return_request(self) -> LandRequest:
        return LandRequest("mode RTL", MavCmd.DO_SET_MODE, self._mode_params(CopterMode.RTL))

    def is_landing_mode(self, heartbeat: HeartbeatInfo) -> bool:
        return heartbeat.custom_mode in (CopterMode.LAND, CopterMode.RTL)
