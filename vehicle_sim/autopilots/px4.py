"""PX4 personality (behaviour of PX4 v1.14 multicopter firmware as seen on MAVLink).

Modes: HEARTBEAT ``custom_mode = main << 16 | sub << 24`` (SPEC §7): MANUAL 1,
ALTCTL 2, POSCTL 3, AUTO 4 (READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5,
LAND 6), ACRO 5, OFFBOARD 6, STABILIZED 7. The simulator has no RC: the
manual modes are refused ("No manual control input"), as PX4 does without a
stick. Boots in AUTO.LOITER (Hold).

Rules reproduced:

* Arming is refused with MAV_RESULT_TEMPORARILY_REJECTED and a
  "Preflight Fail" STATUSTEXT until the estimator is ready; disarming in the
  air needs the force magic (param2 = 21196). The EKF origin comes first;
  SYS_STATUS's GPS health (the estimator's GNSS checks), home and the pre-arm
  checks come together, with a valid position estimate: a ground station that
  waits for a good global position and a home arms at once, as on PX4 SITL.
* NAV_TAKEOFF (armed or not) switches to AUTO.TAKEOFF (MAV_RESULT_FAILED
  without a position estimate); param7 is an AMSL
  altitude, NaN means ``MIS_TAKEOFF_ALT`` above home. Take-off completes
  within ``NAV_MC_ALT_RAD`` of the target, then AUTO.LOITER holds there.
* OFFBOARD is refused (TEMPORARILY_REJECTED) while armed unless setpoints
  have been arriving at >= 2 Hz; disarmed, PX4 allows any mode change, and it
  is arming in OFFBOARD without setpoints that is refused ("No offboard
  signal"). In OFFBOARD, no setpoint for ``COM_OF_LOSS_T`` s
  triggers ``COM_OBL_RC_ACT`` (0 position, 1 altitude, 2 manual -- all hold
  without RC --, 3 return, 4 land, 5 hold).
* Data link loss: once a MAV_TYPE_GCS heartbeat has been heard, an armed
  vehicle that hears none for ``COM_DL_LOSS_T`` s (default 10) triggers
  ``NAV_DLL_ACT`` (0 disabled -- the default, as PX4 --, 1 hold, 2 return,
  3 land), in any mode; so a killed ground station leaves an OFFBOARD
  vehicle holding after ``COM_OF_LOSS_T``, then landing if ``NAV_DLL_ACT`` = 3.
* SET_POSITION_TARGET_LOCAL_NED: every ignore bit is honoured per axis (an
  axis with position tracks it with the given velocity/acceleration as
  feed-forward; without position, velocity; without both, acceleration).
  Frames per the MAVLink definitions: LOCAL_NED; LOCAL_OFFSET_NED (position
  relative to the vehicle); BODY_NED (position as LOCAL_NED, velocity and
  acceleration in the heading frame); BODY_OFFSET_NED (all in the heading
  frame, position relative, yaw relative). Other frames, the force bit and a
  mask ignoring everything are rejected with a STATUSTEXT.
* Offboard setpoints are not shaped (SPEC §7.2): PX4 passes the trajectory
  setpoint straight to its position controller
  (src/modules/mc_pos_control/MulticopterPositionControl.cpp
  ``MulticopterPositionControl::Run``), which limits the velocity
  (``MPC_XY_VEL_MAX`` 12 m/s, ``MPC_Z_VEL_MAX_UP`` 3, ``MPC_Z_VEL_MAX_DN``
  1.5), the tilt (``MPC_TILTMAX_AIR`` 45 deg) and the thrust. Here they go
  through the reference smoother under those speed limits (a consistent
  trajectory passes with sub-centimetre lag), and the controllers fly with
  the smaller of ``MPC_TILTMAX_AIR`` and their own ``CTL_TILT_MAX``.
  POSITION_TARGET_LOCAL_NED reports the reference the controllers track.
* SET_POSITION_TARGET_GLOBAL_INT: GLOBAL_INT (AMSL) and
  GLOBAL_RELATIVE_ALT_INT; terrain frames are rejected.
* Integer parameters are sent bytewise (PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import math
from typing import Callable

from mavwire.enums import MavAutopilot, MavFrame, MavModeFlag, MavProtocolCapability, MavResult, MavType
from mavwire.enums import PositionTargetTypemaskBits as TM
from vehicle_sim.autopilots.base import (
    ALL_AXES_IGNORED,
    BODY_FRAMES,
    Behaviour,
    FirmwareIdentity,
    LocalSetpointFields,
    Mode,
    MotionLimits,
    Personality,
    Refusal,
    SetpointLossAction,
    SetpointTarget,
    VehicleView,
    validate_used_fields,
)
from vehicle_sim.mavlink.codec import Dialect
from vehicle_sim.mavlink.params import ParamDef, ParamEncoding, ParamKind

# Frames of SET_POSITION_TARGET_LOCAL_NED resolved against the current state (Personality.resolve_frame).
_OFFSET_FRAMES = frozenset({MavFrame.LOCAL_OFFSET_NED, MavFrame.BODY_OFFSET_NED})

FORCE_DISARM_MAGIC = 21196


def _custom(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


_AUTO = int(MavModeFlag.AUTO_ENABLED | MavModeFlag.GUIDED_ENABLED | MavModeFlag.STABILIZE_ENABLED)
_MANUAL = int(MavModeFlag.MANUAL_INPUT_ENABLED | MavModeFlag.STABILIZE_ENABLED)

MANUAL = Mode("MANUAL", _custom(1), Behaviour.HOLD, False, int(MavModeFlag.MANUAL_INPUT_ENABLED))
ALTCTL = Mode("ALTCTL", _custom(2), Behaviour.HOLD, False, _MANUAL)
POSCTL = Mode("POSCTL", _custom(3), Behaviour.HOLD, True, _MANUAL | int(MavModeFlag.GUIDED_ENABLED))
AUTO_READY = Mode("AUTO.READY", _custom(4, 1), Behaviour.HOLD, True, _AUTO)
AUTO_TAKEOFF = Mode("AUTO.TAKEOFF", _custom(4, 2), Behaviour.TAKEOFF, True, _AUTO)
AUTO_LOITER = Mode("AUTO.LOITER", _custom(4, 3), Behaviour.HOLD, True, _AUTO)
AUTO_MISSION = Mode("AUTO.MISSION", _custom(4, 4), Behaviour.HOLD, True, _AUTO)
AUTO_RTL = Mode("AUTO.RTL", _custom(4, 5), Behaviour.RTL, True, _AUTO)
AUTO_LAND = Mode("AUTO.LAND", _custom(4, 6), Behaviour.LAND, True, _AUTO)
ACRO = Mode("ACRO", _custom(5), Behaviour.HOLD, False, int(MavModeFlag.MANUAL_INPUT_ENABLED))
OFFBOARD = Mode(
    "OFFBOARD", _custom(6), Behaviour.EXTERNAL, True, int(MavModeFlag.GUIDED_ENABLED | MavModeFlag.STABILIZE_ENABLED)
)
STABILIZED = Mode("STABILIZED", _custom(7), Behaviour.HOLD, False, _MANUAL)

_MODES = (
    MANUAL,
    ALTCTL,
    POSCTL,
    AUTO_READY,
    AUTO_TAKEOFF,
    AUTO_LOITER,
    AUTO_MISSION,
    AUTO_RTL,
    AUTO_LAND,
    ACRO,
    OFFBOARD,
    STABILIZED,
)
_BY_CUSTOM = {m.custom_mode: m for m in _MODES}
_MANUAL_MODES = (MANUAL, ALTCTL, POSCTL, ACRO, STABILIZED)


class Px4Personality(Personality):
    """PX4 multicopter personality."""

    name = "px4"
    mav_autopilot = MavAutopilot.PX4
    dialect = Dialect.COMMON
    param_encoding = ParamEncoding.BYTEWISE
    streams_need_inbound = False

    def identity(self) -> FirmwareIdentity:
        caps = (
            MavProtocolCapability.MISSION_FLOAT
            | MavProtocolCapability.PARAM_FLOAT
            | MavProtocolCapability.MISSION_INT
            | MavProtocolCapability.COMMAND_INT
            | MavProtocolCapability.PARAM_ENCODE_BYTEWISE
            | MavProtocolCapability.SET_POSITION_TARGET_LOCAL_NED
            | MavProtocolCapability.SET_POSITION_TARGET_GLOBAL_INT
            | MavProtocolCapability.MAVLINK2
        )
        # v1.14.0, FIRMWARE_VERSION_TYPE_OFFICIAL (255)
        return FirmwareIdentity((1 << 24) | (14 << 16) | (0 << 8) | 255, 0, 0, int(caps))

    def param_defs(self) -> list[ParamDef]:
        R, I = ParamKind.REAL32, ParamKind.INT32
        return [
            ParamDef("MAV_SYS_ID", I, self.sysid, 1, 250, "MAVLink system id (takes effect after restart)"),
            ParamDef("MAV_COMP_ID", I, 1, 1, 250, "MAVLink component id"),
            ParamDef("COM_OF_LOSS_T", R, 1.0, 0.0, 60.0, "Offboard setpoint loss timeout, s"),
            ParamDef(
                "COM_OBL_RC_ACT",
                I,
                0,
                0,
                5,
                "Offboard loss action: 0 position, 1 altitude, 2 manual (0-2 hold without RC), "
                "3 return, 4 land, 5 hold",
            ),
            ParamDef("COM_DL_LOSS_T", R, 10.0, 5.0, 300.0, "Data link (GCS heartbeat) loss timeout, s"),
            ParamDef("NAV_DLL_ACT", I, 0, 0, 3, "Data link loss action: 0 disabled, 1 hold, 2 return, 3 land"),
            ParamDef("COM_DISARM_LAND", R, 2.0, -1.0, 20.0, "Auto-disarm after landing, s (<= 0 off)"),
            ParamDef("COM_DISARM_PRFLT", R, 10.0, -1.0, 20.0, "Auto-disarm if no take-off after arming, s"),
            ParamDef("MIS_TAKEOFF_ALT", R, 2.5, 0.0, 80.0, "Default take-off altitude above home, m"),
            ParamDef("NAV_MC_ALT_RAD", R, 0.8, 0.05, 10.0, "Altitude acceptance radius, m"),
            ParamDef("MPC_TKO_SPEED", R, 1.5, 0.5, 5.0, "Take-off climb rate, m/s"),
            ParamDef("MPC_LAND_SPEED", R, 0.7, 0.3, 3.0, "Landing descent rate, m/s"),
            # src/modules/mc_pos_control/multicopter_position_control_limits_params.yaml (defaults, ranges;
            # MPC_XY_VEL_MAX's minimum is 0 there, 0.5 here: 0 would stop all horizontal motion).
            ParamDef("MPC_XY_VEL_MAX", R, 12.0, 0.5, 20.0, "Maximum horizontal velocity, m/s"),
            ParamDef("MPC_XY_CRUISE", R, 5.0, 0.5, 20.0, "Horizontal cruise speed of autonomous modes, m/s"),
            ParamDef("MPC_Z_VEL_MAX_UP", R, 3.0, 0.5, 8.0, "Maximum ascent velocity, m/s"),
            ParamDef("MPC_Z_VEL_MAX_DN", R, 1.5, 0.5, 4.0, "Maximum descent velocity, m/s"),
            ParamDef("MPC_TILTMAX_AIR", R, 45.0, 20.0, 89.0, "Maximum tilt angle in air, deg"),
            ParamDef("MPC_YAWRAUTO_MAX", R, 45.0, 5.0, 360.0, "Maximum yaw rate, deg/s"),
            ParamDef("RTL_RETURN_ALT", R, 30.0, 0.0, 150.0, "Return altitude above home, m"),
        ]

    def default_stream_rates_hz(self) -> dict[str, float]:
        # PX4 "onboard" link defaults (the SITL offboard-API port), trimmed to what we send.
        return {
            "HEARTBEAT": 1.0,
            "SYS_STATUS": 5.0,
            "EXTENDED_SYS_STATE": 5.0,
            "ATTITUDE": 50.0,
            "ATTITUDE_TARGET": 10.0,
            "LOCAL_POSITION_NED": 30.0,
            "GLOBAL_POSITION_INT": 50.0,
            "POSITION_TARGET_LOCAL_NED": 10.0,
            "HOME_POSITION": 0.5,
            "GPS_GLOBAL_ORIGIN": 1.0,
            "GPS_RAW_INT": 5.0,  # "unlimited" on the onboard link: every fix, at the simulated GPS's 5 Hz
            "ESTIMATOR_STATUS": 1.0,
        }

    def estimator_delays_s(self) -> tuple[float, float]:
        return (5.0, 8.0)

    def gps_health_from_receiver(self) -> bool:
        return False  # the GPS health component is set by the estimator's GNSS checks

    def prearm_check_in_present_and_enabled(self) -> bool:
        return False  # the mavlink SYS_STATUS stream sets the bit in health only, while the current mode can arm

    def estimator_report_message(self) -> str:
        return "ESTIMATOR_STATUS"

    def set_home_refusal(self, view: VehicleView) -> Refusal | None:
        if not view.estimator_ready:
            return Refusal(MavResult.TEMPORARILY_REJECTED, "")
        return None

    def modes(self) -> tuple[Mode, ...]:
        return _MODES

    def boot_mode(self) -> Mode:
        return AUTO_LOITER

    def mode_for(self, behaviour: Behaviour) -> Mode:
        return {
            Behaviour.HOLD: AUTO_LOITER,
            Behaviour.TAKEOFF: AUTO_TAKEOFF,
            Behaviour.LAND: AUTO_LAND,
            Behaviour.RTL: AUTO_RTL,
            Behaviour.EXTERNAL: OFFBOARD,
        }[behaviour]

    def decode_mode(self, base_mode: int, custom_mode: int, custom_sub_mode: int) -> Mode | None:
        if not base_mode & MavModeFlag.CUSTOM_MODE_ENABLED:
            return None
        main = int(custom_mode)
        sub = int(custom_sub_mode)
        if main == 4 and sub == 0:
            sub = 3  # AUTO without a sub mode: loiter
        if main != 4:
            sub = 0
        return _BY_CUSTOM.get(_custom(main, sub))

    def decode_heartbeat_custom(self, custom_mode: int) -> Mode | None:
        """SET_MODE carries the HEARTBEAT encoding (main << 16 | sub << 24)."""
        return _BY_CUSTOM.get(int(custom_mode))

    def mode_refusal(self, mode: Mode, view: VehicleView) -> Refusal | None:
        if mode in _MANUAL_MODES:
            return Refusal(
                MavResult.TEMPORARILY_REJECTED,
                f"Switching to {mode.name} is currently not available: No manual control input",
            )
        if mode.needs_position and not view.origin_set:
            return Refusal(MavResult.TEMPORARILY_REJECTED, "No valid local position estimate")
        if mode is OFFBOARD and not view.setpoint_stream_alive and view.armed:
            return Refusal(MavResult.TEMPORARILY_REJECTED, "Switching to Offboard is currently not available")
        if mode is AUTO_MISSION:
            return Refusal(MavResult.TEMPORARILY_REJECTED, "Mission rejected: no mission")
        return None

    def arm_refusal(self, view: VehicleView) -> Refusal | None:
        if not view.estimator_ready:
            return Refusal(MavResult.TEMPORARILY_REJECTED, self.prearm_text())
        if view.mode in (AUTO_LAND, AUTO_RTL):
            return Refusal(MavResult.TEMPORARILY_REJECTED, f"Arming denied: not allowed in {view.mode.name}")
        if view.mode is OFFBOARD and not view.setpoint_stream_alive:
            return Refusal(MavResult.TEMPORARILY_REJECTED, "Preflight Fail: No offboard signal")
        return None

    def disarm_refusal(self, view: VehicleView, forced: bool) -> Refusal | None:
        if not view.landed and not forced:
            return Refusal(MavResult.TEMPORARILY_REJECTED, "Disarming denied: not landed")
        return None

    def takeoff(self, view: VehicleView, param7_alt: float) -> tuple[Refusal | None, float, Mode | None]:
        if not view.origin_set:  # the switch to AUTO.TAKEOFF fails without a position estimate
            return Refusal(MavResult.FAILED, "Takeoff denied! Please disarm and retry"), 0.0, None
        if math.isfinite(param7_alt):
            alt = param7_alt - view.home_alt_amsl_m
        else:
            alt = self.params.get("MIS_TAKEOFF_ALT")
        alt = max(alt, 1.0)
        return None, alt, AUTO_TAKEOFF

    def auto_disarm_delays_s(self) -> tuple[float, float]:
        return self.params.get("COM_DISARM_LAND"), self.params.get("COM_DISARM_PRFLT")

    def accepts_setpoints_in(self, mode: Mode) -> bool:
        return mode is OFFBOARD

    def setpoints_lift_off(self) -> bool:
        return True

    def remembers_setpoints_outside_mode(self) -> bool:
        return True

    def mode_after_disarm(self, mode: Mode) -> Mode:
        # After an auto-disarm in Land/Return/Takeoff PX4 shows Hold again.
        return AUTO_LOITER if mode in (AUTO_LAND, AUTO_RTL, AUTO_TAKEOFF) else mode

    def estimator_texts(self) -> tuple[str, str]:
        return "[ekf2] origin set", "Ready for takeoff!"

    def interpret_local(
        self, sp: LocalSetpointFields, t_s: float, view: Callable[[], VehicleView]
    ) -> SetpointTarget | Refusal | None:
        frame = sp.frame
        if frame not in (MavFrame.LOCAL_NED, MavFrame.LOCAL_OFFSET_NED, MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED):
            return Refusal(MavResult.UNSUPPORTED, f"Offboard: frame {frame} unsupported")
        tm = sp.type_mask
        uses_acc = not (tm & TM.AX_IGNORE and tm & TM.AY_IGNORE and tm & TM.AZ_IGNORE)
        if uses_acc and tm & TM.FORCE_SET:
            return Refusal(MavResult.UNSUPPORTED, "Offboard: force setpoint unsupported")
        if (tm & ALL_AXES_IGNORED) == ALL_AXES_IGNORED and tm & TM.YAW_IGNORE and tm & TM.YAW_RATE_IGNORE:
            return None  # nothing commanded: PX4 publishes no offboard setpoint
        problem = validate_used_fields(sp, per_axis=True)
        if problem:
            return Refusal(MavResult.DENIED, f"Setpoint rejected: {problem}")
        if frame == MavFrame.LOCAL_NED and not tm & ALL_AXES_IGNORED:
            # Every axis used: the arrays are the target's as they are.
            return SetpointTarget(
                sp.pos,
                sp.vel,
                sp.acc,
                math.nan if tm & TM.YAW_IGNORE else sp.yaw,
                math.nan if tm & TM.YAW_RATE_IGNORE else sp.yaw_rate,
                t_s,
                tm,
                frame,
            )
        resolved = self.resolve_frame(sp, view, body_ned_is_offset=False, offset_frames=_OFFSET_FRAMES)
        pos, vel, acc = resolved.pos.copy(), resolved.vel.copy(), resolved.acc.copy()
        if frame in BODY_FRAMES:
            # Rotation mixes x and y: an axis is used if either body axis is.
            for vec, bx, by in (
                (pos, TM.X_IGNORE, TM.Y_IGNORE),
                (vel, TM.VX_IGNORE, TM.VY_IGNORE),
                (acc, TM.AX_IGNORE, TM.AY_IGNORE),
            ):
                if tm & bx and tm & by:
                    vec[:2] = math.nan
        else:
            for vec, bits in (
                (pos, (TM.X_IGNORE, TM.Y_IGNORE, TM.Z_IGNORE)),
                (vel, (TM.VX_IGNORE, TM.VY_IGNORE, TM.VZ_IGNORE)),
                (acc, (TM.AX_IGNORE, TM.AY_IGNORE, TM.AZ_IGNORE)),
            ):
                for i, b in enumerate(bits):
                    if tm & b:
                        vec[i] = math.nan
        for vec, bz in ((pos, TM.Z_IGNORE), (vel, TM.VZ_IGNORE), (acc, TM.AZ_IGNORE)):
            if tm & bz:
                vec[2] = math.nan
        return SetpointTarget(
            pos,
            vel,
            acc,
            math.nan if tm & TM.YAW_IGNORE else resolved.yaw,
            math.nan if tm & TM.YAW_RATE_IGNORE else resolved.yaw_rate,
            t_s,
            tm,
            frame,
        )

    def global_alt_frames(self) -> dict[int, str]:
        return {MavFrame.GLOBAL_INT: "amsl", MavFrame.GLOBAL_RELATIVE_ALT_INT: "relative"}

    def setpoint_loss(self, target: SetpointTarget, t_s: float) -> SetpointLossAction:
        if t_s - target.received_t_s <= self.params.get("COM_OF_LOSS_T"):
            return SetpointLossAction.NONE
        action = int(self.params.get("COM_OBL_RC_ACT"))
        return {3: SetpointLossAction.RTL, 4: SetpointLossAction.LAND}.get(action, SetpointLossAction.HOLD)

    def is_gcs_heartbeat(self, src_system: int, mav_type: int) -> bool:
        return mav_type == MavType.GCS  # PX4 watches heartbeats of type MAV_TYPE_GCS

    def gcs_loss(self, silence_s: float) -> SetpointLossAction:
        action = int(self.params.get("NAV_DLL_ACT"))
        if action == 0 or silence_s <= self.params.get("COM_DL_LOSS_T"):
            return SetpointLossAction.NONE
        return {1: SetpointLossAction.HOLD, 2: SetpointLossAction.RTL}.get(action, SetpointLossAction.LAND)

    def _motion_limits(self) -> MotionLimits:
        p = self.params
        return MotionLimits(
            horizontal_mps=p.get("MPC_XY_VEL_MAX"),
            cruise_mps=p.get("MPC_XY_CRUISE"),
            up_mps=p.get("MPC_Z_VEL_MAX_UP"),
            down_mps=p.get("MPC_Z_VEL_MAX_DN"),
            takeoff_up_mps=p.get("MPC_TKO_SPEED"),
            land_down_mps=p.get("MPC_LAND_SPEED"),
            yaw_rate_radps=math.radians(p.get("MPC_YAWRAUTO_MAX")),
            rtl_alt_m=p.get("RTL_RETURN_ALT"),
            takeoff_acceptance_m=p.get("NAV_MC_ALT_RAD"),
            # MulticopterPositionControl::Run limits the thrust vector's tilt to MPC_TILTMAX_AIR
            # (PositionControl::setTiltLimit); offboard setpoints are not shaped (target_shaping None).
            tilt_max_rad=math.radians(p.get("MPC_TILTMAX_AIR")),
        )

    def prearm_text(self) -> str:
        return "Preflight Fail: No valid position estimate"

    def sysid_param(self) -> str:
        return "MAV_SYS_ID"
