"""PX4 adapter: stream setpoints first, then OFFBOARD, then arm (SPEC §7).

PX4 refuses OFFBOARD unless setpoints have been arriving (>= 2 Hz), so the
flight starts streaming hold-position setpoints before :meth:`engage`.
``custom_mode = main << 16 | sub << 24``; MAV_CMD_DO_SET_MODE takes base mode
(CUSTOM_MODE_ENABLED), main mode, sub mode. Landing: MAV_CMD_NAV_LAND, else mode AUTO.LAND.
"""

from __future__ import annotations

import enum
import math

from gcs.autopilots.base import AutopilotAdapter, AutopilotKind, LandRequest, LimitParam, ProgressFn, register_adapter
from gcs.session import CommandResult, HeartbeatInfo, VehicleSession
from geoframes.geodesy import STANDARD_GRAVITY_MPS2
from mavwire.enums import MavCmd, MavModeFlag


class Px4MainMode(enum.IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSubMode(enum.IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def px4_custom_mode(main: Px4MainMode, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main/sub mode."""
    return (int(main) << 16) | (int(sub) << 24)


@register_adapter
class Px4Adapter(AutopilotAdapter):
    kind = AutopilotKind.PX4
    setpoint_type_mask = 2048  # position + velocity + acceleration + yaw; ignore yaw rate (SPEC §7)
    streams_before_engage = True
    offboard_lead_s = 1.0
    """Setpoints must have been flowing this long (mission s) before OFFBOARD is requested."""

    def in_control_mode(self, heartbeat: HeartbeatInfo) -> bool:
        return (heartbeat.custom_mode >> 16) & 0xFF == Px4MainMode.OFFBOARD

    def mode_name(self, heartbeat: HeartbeatInfo) -> str:
        main = (heartbeat.custom_mode >> 16) & 0xFF
        sub = (heartbeat.custom_mode >> 24) & 0xFF
        name = Px4MainMode(main).name if main in Px4MainMode._value2member_map_ else f"main{main}"
        if main == Px4MainMode.AUTO and sub in Px4AutoSubMode._value2member_map_:
            name += "." + Px4AutoSubMode(sub).name
        return name

    async def engage(self, session: VehicleSession, progress: ProgressFn) -> None:
        await session.clock.sleep(self.offboard_lead_s)
        progress(f"vehicle {session.sysid}: OFFBOARD")
        await self.set_mode(
            session, (float(MavModeFlag.CUSTOM_MODE_ENABLED), float(Px4MainMode.OFFBOARD), 0.0), "OFFBOARD", progress
        )
        progress(f"vehicle {session.sysid}: arming")
        await self.arm(session, progress)

    async def resume(self, session: VehicleSession) -> CommandResult:
        return await session.command_long(
            MavCmd.DO_SET_MODE, (float(MavModeFlag.CUSTOM_MODE_ENABLED), float(Px4MainMode.OFFBOARD), 0.0)
        )

    def limit_params(self) -> tuple[LimitParam, ...]:
        # Offboard setpoints are not shaped: MulticopterPositionControl::Run limits the velocity
        # and the tilt (a horizontal acceleration of g tan(tilt)) only.
        same = (lambda v: v, lambda v: v)
        tilt = (
            lambda deg: STANDARD_GRAVITY_MPS2 * math.tan(math.radians(min(deg, 89.0))),
            lambda a: math.degrees(math.atan(a / STANDARD_GRAVITY_MPS2)),
        )
        return (
            LimitParam("speed_xy_mps", "MPC_XY_VEL_MAX", *same),
            LimitParam("accel_xy_mps2", "MPC_TILTMAX_AIR", *tilt),
            LimitParam("speed_up_mps", "MPC_Z_VEL_MAX_UP", *same),
            LimitParam("speed_down_mps", "MPC_Z_VEL_MAX_DN", *same),
        )

    def land_requests(self) -> tuple[LandRequest, ...]:
        nan = float("nan")  # PX4: NaN latitude/longitude/altitude = land where it is
        return (
            LandRequest("NAV_LAND", MavCmd.NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan)),
            LandRequest(
                "mode AUTO.LAND",
                MavCmd.DO_SET_MODE,
                (float(MavModeFlag.CUSTOM_MODE_ENABLED), float(Px4MainMode.AUTO), float(Px4AutoSubMode.LAND)),
            ),
        )

    def return_request(self) -> LandRequest:
        return LandRequest("NAV_RETURN_TO_LAUNCH", MavCmd.NAV_RETURN_TO_LAUNCH, ())

    def is_landing_mode(self, heartbeat: HeartbeatInfo) -> bool:
        main = (heartbeat.custom_mode >> 16) & 0xFF
        sub = (heartbeat.custom_mode >> 24) & 0xFF
        return main == Px4MainMode.AUTO and sub in (Px4AutoSubMode.LAND, Px4AutoSubMode.RTL)
