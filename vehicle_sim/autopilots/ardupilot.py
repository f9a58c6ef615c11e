"""ArduPilot personality (ArduCopter 4.5 as seen on MAVLink).

Modes: HEARTBEAT ``custom_mode`` is the copter mode number (SPEC §7):
STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17
(others are refused: MAV_RESULT_FAILED, "Mode change failed"). Without RC
input the simulated pilot holds the sticks centred, so STABILIZE and
ALT_HOLD hold position like LOITER. Boots in STABILIZE.

Rules reproduced:

* Estimator start-up as ArduCopter SITL: EKF origin after ~20 s, position
  estimate, home and pre-arm checks passing after ~42 s (tests shorten both).
  Until then arming fails with MAV_RESULT_FAILED and "PreArm: Need Position
  Estimate". Disarmed, every mode change is allowed (ArduCopter leaves the
  checks to arming); armed without a position, GUIDED/LOITER/RTL/AUTO/BRAKE
  are refused ("requires position"). SYS_STATUS's GPS bit is the receiver's
  health (good from boot, as ArduCopter's GCS_MAVLINK reports a connected
  GPS), so a ground station that waits for a good global position and a home
  arms at once.
* MAV_CMD_NAV_TAKEOFF only when armed, landed and in GUIDED
  (else MAV_RESULT_FAILED); param7 is the altitude above home. A GUIDED
  vehicle on the ground ignores position targets until it has taken off.
* Telemetry streams start on a link only after a MAVLink packet has been
  received on it (HEARTBEAT is always sent). Legacy REQUEST_DATA_STREAM is
  honoured with the SRx stream groups.
* SET_POSITION_TARGET_LOCAL_NED is acted on in GUIDED only and understood as
  ArduCopter does: position, velocity and acceleration are used or ignored
  as *groups* (a group counts as ignored only if all three of its bits are
  set); pos+vel(+acc), pos, vel(+acc) and acc are valid combinations, any
  other stops the vehicle where it is. Frames LOCAL_NED, LOCAL_OFFSET_NED
  (position offset), BODY_NED and BODY_OFFSET_NED (rotated by the heading,
  position offset from the vehicle; yaw relative in BODY_OFFSET_NED); other
  frames are ignored. The force bit is not supported (ignored message).
  Position targets persist; velocity and acceleration targets time out
  after ``GUID_TIMEOUT`` s (default 3) and the vehicle stops and holds.
  With yaw and yaw rate ignored the heading is held.
* GUIDED shapes its target as ArduCopter does (SPEC §7.2):
  ArduCopter/mode_guided.cpp ``ModeGuided::pva_control_start`` sets the
  limits and ``ModeGuided::posvelaccel_control_run`` feeds the target to
  ``AC_PosControl::input_pos_vel_accel_NE_m`` / ``_U_m``
  (libraries/AC_AttitudeControl/AC_PosControl.cpp), which move it on by its
  own velocity and acceleration and shape the position controller's
  reference toward it with ``shape_pos_vel_accel_xy`` /
  ``shape_pos_vel_accel`` (libraries/AP_Math/control.cpp): corrections
  bounded by ``WPNAV_SPEED`` (cm/s, 1000), ``WPNAV_SPEED_UP`` (250),
  ``WPNAV_SPEED_DN`` (150), ``WPNAV_ACCEL`` (cm/s/s, 250), ``WPNAV_ACCEL_Z``
  (100), the whole acceleration's rate of change by ``PSC_JERK_XY`` and
  ``PSC_JERK_Z`` (m/s/s/s, 5). A target within those limits is followed
  without lag; one beyond them (the coordinator's 3 m/s^2 and 10 m/s^3)
  trails, by up to a metre. Here: :func:`vehicle_sim.refsmooth.shape_translation`.
  POSITION_TARGET_LOCAL_NED reports the target as received, moved on by
  its velocity and acceleration (yaw ignored), not the shaped reference
  (``GCS_MAVLINK_Copter::send_position_target_local_ned``), so a ground
  station's tracking error includes the shaping's lag, as on the real
  vehicle. Take-off, LOITER, LAND and RTL go through the reference smoother.
* GCS failsafe: once a heartbeat from ``SYSID_MYGCS`` (255) has been
  heard, an armed vehicle that hears none for ``FS_GCS_TIMEOUT`` s (5)
  acts per ``FS_GCS_ENABLE`` (0 disabled, the default; 1, 2, 3, 6 RTL;
  4, 5, 7 land -- no SmartRTL path or mission here). Until then a GUIDED
  vehicle keeps its last target: one with a velocity or acceleration moves
  on with them for ``GUID_TIMEOUT`` s (as ArduCopter's does: its GUIDED
  target is integrated every loop), then the vehicle holds where it stops.
* SET_POSITION_TARGET_GLOBAL_INT: GLOBAL(_INT) AMSL and
  GLOBAL_RELATIVE_ALT(_INT); terrain frames fail (no terrain data).
* Integer parameters are sent as float casts (PARAM_ENCODE_C_CAST). The
  system id is ``SYSID_THISMAV`` (4.5); ``MAV_SYSID`` (its 4.7 name) is kept
  in step.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from mavwire.enums import MavAutopilot, MavFrame, MavModeFlag, MavProtocolCapability, MavResult
from mavwire.enums import PositionTargetTypemaskBits as TM
from vehicle_sim.autopilots.base import (
    Behaviour,
    FirmwareIdentity,
    LocalSetpointFields,
    Mode,
    MotionLimits,
    Personality,
    Refusal,
    SetpointLossAction,
    SetpointTarget,
    TargetShaping,
    VehicleView,
    validate_used_fields,
)
from vehicle_sim.mavlink.codec import Dialect
from vehicle_sim.mavlink.params import ParamDef, ParamEncoding, ParamKind

# Frames of SET_POSITION_TARGET_LOCAL_NED resolved against the current state (Personality.resolve_frame).
_OFFSET_FRAMES = frozenset({MavFrame.LOCAL_OFFSET_NED, MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED})

_FLAGS = int(MavModeFlag.STABILIZE_ENABLED | MavModeFlag.MANUAL_INPUT_ENABLED)
_GUIDED_FLAGS = _FLAGS | int(MavModeFlag.GUIDED_ENABLED)

STABILIZE = Mode("STABILIZE", 0, Behaviour.HOLD, False, _FLAGS)
ALT_HOLD = Mode("ALT_HOLD", 2, Behaviour.HOLD, False, _FLAGS)
AUTO = Mode("AUTO", 3, Behaviour.HOLD, True, _GUIDED_FLAGS | int(MavModeFlag.AUTO_ENABLED))
GUIDED = Mode("GUIDED", 4, Behaviour.EXTERNAL, True, _GUIDED_FLAGS)
LOITER = Mode("LOITER", 5, Behaviour.HOLD, True, _FLAGS)
RTL = Mode("RTL", 6, Behaviour.RTL, True, _GUIDED_FLAGS | int(MavModeFlag.AUTO_ENABLED))
LAND = Mode("LAND", 9, Behaviour.LAND, False, _GUIDED_FLAGS | int(MavModeFlag.AUTO_ENABLED))
BRAKE = Mode("BRAKE", 17, Behaviour.HOLD, True, _FLAGS)

_MODES = (STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE)
_BY_NUMBER = {m.custom_mode: m for m in _MODES}

_POS = TM.X_IGNORE | TM.Y_IGNORE | TM.Z_IGNORE
_VEL = TM.VX_IGNORE | TM.VY_IGNORE | TM.VZ_IGNORE
_ACC = TM.AX_IGNORE | TM.AY_IGNORE | TM.AZ_IGNORE

# MAV_DATA_STREAM ids (legacy REQUEST_DATA_STREAM) -> the messages of that SRx group we send.
_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    2: ("SYS_STATUS", "EXTENDED_SYS_STATE", "POSITION_TARGET_LOCAL_NED", "GPS_RAW_INT"),  # EXTENDED_STATUS
    6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),  # POSITION
    10: ("ATTITUDE",),  # EXTRA1
    11: (),  # EXTRA2 (VFR_HUD: not sent)
    12: ("EKF_STATUS_REPORT",),  # EXTRA3
}


class ArduPilotPersonality(Personality):
    """ArduCopter personality."""

    name = "ardupilot"
    mav_autopilot = MavAutopilot.ARDUPILOTMEGA
    dialect = Dialect.ARDUPILOTMEGA
    param_encoding = ParamEncoding.C_CAST
    streams_need_inbound = True

    def identity(self) -> FirmwareIdentity:
        caps = (
            MavProtocolCapability.MISSION_FLOAT
            | MavProtocolCapability.PARAM_FLOAT
            | MavProtocolCapability.MISSION_INT
            | MavProtocolCapability.COMMAND_INT
            | MavProtocolCapability.PARAM_ENCODE_C_CAST
            | MavProtocolCapability.SET_POSITION_TARGET_LOCAL_NED
            | MavProtocolCapability.SET_POSITION_TARGET_GLOBAL_INT
            | MavProtocolCapability.MAVLINK2
        )
        # Copter 4.5.0, FIRMWARE_VERSION_TYPE_OFFICIAL (255)
        return FirmwareIdentity((4 << 24) | (5 << 16) | (0 << 8) | 255, 0, 0, int(caps))

    def param_defs(self) -> list[ParamDef]:
        R, I = ParamKind.REAL32, ParamKind.INT32

        def keep_alias(other: str):
            def hook(value: float) -> None:
                if self.params.get(other) != value:
                    self.params.set(other, value)

            return hook

        return [
            ParamDef(
                "SYSID_THISMAV",
                I,
                self.sysid,
                1,
                255,
                "MAVLink system id (after restart)",
                on_set=keep_alias("MAV_SYSID"),
            ),
            ParamDef(
                "MAV_SYSID",
                I,
                self.sysid,
                1,
                255,
                "MAVLink system id (4.7 name of SYSID_THISMAV)",
                on_set=keep_alias("SYSID_THISMAV"),
            ),
            ParamDef("GUID_TIMEOUT", R, 3.0, 0.1, 5.0, "Guided velocity/acceleration target timeout, s"),
            ParamDef("SYSID_MYGCS", I, 255, 1, 255, "System id of the ground station whose heartbeat is watched"),
            ParamDef(
                "FS_GCS_ENABLE",
                I,
                0,
                0,
                7,
                "GCS failsafe: 0 disabled, 1 RTL, 2 RTL (no mission to continue), 3 SmartRTL->RTL, "
                "4 SmartRTL->land, 5 land, 6 RTL, 7 brake->land",
            ),
            ParamDef("FS_GCS_TIMEOUT", R, 5.0, 2.0, 120.0, "GCS failsafe timeout, s"),
            ParamDef("DISARM_DELAY", I, 10, 0, 127, "Auto-disarm delay when landed, s (0 off)"),
            ParamDef("ARMING_CHECK", I, 1, 0, 0x7FFFFFFF, "Pre-arm checks (bitmask, 1 = all)"),
            # libraries/AC_WPNav/AC_WPNav.cpp var_info (defaults, ranges); GUIDED shapes with them
            # (ArduCopter/mode_guided.cpp ModeGuided::pva_control_start).
            ParamDef("WPNAV_SPEED", R, 1000.0, 10.0, 2000.0, "Horizontal speed of autonomous motion, cm/s"),
            ParamDef("WPNAV_SPEED_UP", R, 250.0, 10.0, 1000.0, "Climb speed, cm/s"),
            ParamDef("WPNAV_SPEED_DN", R, 150.0, 10.0, 500.0, "Descent speed, cm/s"),
            ParamDef("WPNAV_ACCEL", R, 250.0, 50.0, 500.0, "Horizontal acceleration (GUIDED target shaping), cm/s/s"),
            ParamDef("WPNAV_ACCEL_Z", R, 100.0, 50.0, 500.0, "Vertical acceleration (GUIDED target shaping), cm/s/s"),
            # libraries/AC_AttitudeControl/AC_PosControl.cpp var_info.
            ParamDef("PSC_JERK_XY", R, 5.0, 1.0, 20.0, "Jerk limit of the horizontal target shaping, m/s/s/s"),
            ParamDef("PSC_JERK_Z", R, 5.0, 5.0, 50.0, "Jerk limit of the vertical target shaping, m/s/s/s"),
            ParamDef("PILOT_SPEED_UP", R, 250.0, 50.0, 500.0, "Take-off climb speed, cm/s"),
            ParamDef("LAND_SPEED", R, 50.0, 30.0, 200.0, "Final landing descent speed, cm/s"),
            ParamDef("RTL_ALT", R, 1500.0, 200.0, 8000.0, "Return altitude above home, cm"),
            ParamDef("ATC_RATE_Y_MAX", R, 60.0, 5.0, 1080.0, "Maximum yaw rate of autonomous yaw, deg/s"),
        ]

    def default_stream_rates_hz(self) -> dict[str, float]:
        # SRx defaults of a copter telemetry port, trimmed to what we send.
        return {
            "HEARTBEAT": 1.0,
            "SYS_STATUS": 2.0,
            "EXTENDED_SYS_STATE": 2.0,
            "POSITION_TARGET_LOCAL_NED": 2.0,
            "ATTITUDE": 4.0,
            "GLOBAL_POSITION_INT": 3.0,
            "LOCAL_POSITION_NED": 3.0,
            "GPS_RAW_INT": 2.0,  # SRx_EXT_STAT, with SYS_STATUS
            "EKF_STATUS_REPORT": 1.0,  # SRx_EXTRA3
        }

    def request_data_stream_groups(self) -> dict[int, tuple[str, ...]]:
        return dict(_STREAM_GROUPS)

    def estimator_delays_s(self) -> tuple[float, float]:
        return (20.0, 42.0)

    def gps_health_from_receiver(self) -> bool:
        return True  # GCS_MAVLINK: a healthy GPS of at least NO_FIX status (copter) is healthy

    def prearm_check_in_present_and_enabled(self) -> bool:
        return True  # GCS_MAVLINK: present always, enabled with any arming check, healthy while they pass

    def estimator_report_message(self) -> str:
        return "EKF_STATUS_REPORT"

    def set_home_refusal(self, view: VehicleView) -> Refusal | None:
        if not view.estimator_ready:
            return Refusal(MavResult.FAILED, "")
        return None

    def modes(self) -> tuple[Mode, ...]:
        return _MODES

    def boot_mode(self) -> Mode:
        return STABILIZE

    def mode_for(self, behaviour: Behaviour) -> Mode:
        return {
            Behaviour.HOLD: LOITER,
            Behaviour.TAKEOFF: GUIDED,
            Behaviour.LAND: LAND,
            Behaviour.RTL: RTL,
            Behaviour.EXTERNAL: GUIDED,
        }[behaviour]

    def mode_after_takeoff(self) -> Mode:
        return GUIDED

    def decode_mode(self, base_mode: int, custom_mode: int, custom_sub_mode: int) -> Mode | None:
        if not base_mode & MavModeFlag.CUSTOM_MODE_ENABLED:
            return None
        return _BY_NUMBER.get(int(custom_mode))

    def decode_heartbeat_custom(self, custom_mode: int) -> Mode | None:
        return _BY_NUMBER.get(int(custom_mode))

    def unknown_mode_refusal(self) -> Refusal:
        return Refusal(MavResult.FAILED, "Mode change failed: unknown mode")

    def mode_refusal(self, mode: Mode, view: VehicleView) -> Refusal | None:
        if mode.needs_position and not view.origin_set and view.armed:
            return Refusal(MavResult.FAILED, f"Mode change to {mode.name} failed: requires position")
        if mode is AUTO:
            return Refusal(MavResult.FAILED, "Mode change to AUTO failed: no mission")
        return None

    def arm_refusal(self, view: VehicleView) -> Refusal | None:
        if not view.estimator_ready and self.params.get("ARMING_CHECK") != 0:
            return Refusal(MavResult.FAILED, self.prearm_text())
        if view.mode in (RTL, LAND, AUTO):
            return Refusal(MavResult.FAILED, "Arm: Mode not armable")
        return None

    def disarm_refusal(self, view: VehicleView, forced: bool) -> Refusal | None:
        if not view.landed and not forced:
            return Refusal(MavResult.FAILED, "Disarm: not landed")
        return None

    def takeoff(self, view: VehicleView, param7_alt: float) -> tuple[Refusal | None, float, Mode | None]:
        if view.mode is not GUIDED or not view.armed or not view.landed:
            return Refusal(MavResult.FAILED, ""), 0.0, None
        if not math.isfinite(param7_alt) or param7_alt <= 0.0:
            return Refusal(MavResult.FAILED, "Takeoff: altitude must be positive"), 0.0, None
        return None, float(param7_alt), None

    def auto_disarm_delays_s(self) -> tuple[float, float]:
        delay = self.params.get("DISARM_DELAY")
        return 1.0, delay

    def accepts_setpoints_in(self, mode: Mode) -> bool:
        return mode is GUIDED

    def setpoints_lift_off(self) -> bool:
        return False

    def estimator_texts(self) -> tuple[str, str]:
        return "EKF3 IMU0 origin set", "EKF3 IMU0 is using GPS"

    def interpret_local(
        self, sp: LocalSetpointFields, t_s: float, view: Callable[[], VehicleView]
    ) -> SetpointTarget | Refusal | None:
        if sp.frame not in (MavFrame.LOCAL_NED, MavFrame.LOCAL_OFFSET_NED, MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED):
            return None  # ArduCopter ignores other frames silently
        tm = sp.type_mask
        if tm & TM.FORCE_SET:
            return None
        problem = validate_used_fields(sp, per_axis=False)
        if problem:
            return Refusal(MavResult.DENIED, f"Guided: setpoint rejected: {problem}")
        pos_ignore = (tm & _POS) == _POS
        vel_ignore = (tm & _VEL) == _VEL
        acc_ignore = (tm & _ACC) == _ACC
        resolved = self.resolve_frame(sp, view, body_ned_is_offset=True, offset_frames=_OFFSET_FRAMES)
        nan3 = np.full(3, math.nan)
        zero3 = np.zeros(3)
        yaw = math.nan if tm & TM.YAW_IGNORE else resolved.yaw
        yaw_rate = math.nan if tm & TM.YAW_RATE_IGNORE else resolved.yaw_rate
        if not pos_ignore and not vel_ignore:
            pos, vel, acc = resolved.pos, resolved.vel, (zero3 if acc_ignore else resolved.acc)
        elif not pos_ignore and vel_ignore and acc_ignore:
            pos, vel, acc = resolved.pos, zero3, zero3
        elif pos_ignore and not vel_ignore:
            pos, vel, acc = nan3, resolved.vel, (zero3 if acc_ignore else resolved.acc)
        elif pos_ignore and vel_ignore and not acc_ignore:
            pos, vel, acc = nan3, nan3, resolved.acc
        else:  # invalid combination: stop where we are
            state = view()
            return SetpointTarget.hold_at(state.pos_ned_m, state.yaw_ned_rad, state.t_s)
        return SetpointTarget(
            np.array(pos, dtype=float),
            np.array(vel, dtype=float),
            np.array(acc, dtype=float),
            yaw,
            yaw_rate,
            t_s,
            tm,
            sp.frame,
        )

    def global_alt_frames(self) -> dict[int, str]:
        return {
            MavFrame.GLOBAL: "amsl",
            MavFrame.GLOBAL_INT: "amsl",
            MavFrame.GLOBAL_RELATIVE_ALT: "relative",
            MavFrame.GLOBAL_RELATIVE_ALT_INT: "relative",
        }

    def setpoint_loss(self, target: SetpointTarget, t_s: float) -> SetpointLossAction:
        if target.has_position or not target.has_velocity_or_acceleration:
            return SetpointLossAction.NONE  # position targets persist
        if t_s - target.received_t_s > self.params.get("GUID_TIMEOUT"):
            return SetpointLossAction.STOP_MOTION
        return SetpointLossAction.NONE

    def is_gcs_heartbeat(self, src_system: int, mav_type: int) -> bool:
        return src_system == int(self.params.get("SYSID_MYGCS"))  # any heartbeat from SYSID_MYGCS

    def gcs_loss(self, silence_s: float) -> SetpointLossAction:
        action = int(self.params.get("FS_GCS_ENABLE"))
        if action == 0 or silence_s <= self.params.get("FS_GCS_TIMEOUT"):
            return SetpointLossAction.NONE
        return SetpointLossAction.LAND if action in (4, 5, 7) else SetpointLossAction.RTL

    def _motion_limits(self) -> MotionLimits:
        p = self.params
        cm = 0.01
        return MotionLimits(
            horizontal_mps=p.get("WPNAV_SPEED") * cm,
            cruise_mps=p.get("WPNAV_SPEED") * cm,
            up_mps=p.get("WPNAV_SPEED_UP") * cm,
            down_mps=p.get("WPNAV_SPEED_DN") * cm,
            takeoff_up_mps=p.get("PILOT_SPEED_UP") * cm,
            land_down_mps=p.get("LAND_SPEED") * cm,
            yaw_rate_radps=math.radians(p.get("ATC_RATE_Y_MAX")),
            rtl_alt_m=p.get("RTL_ALT") * cm,
            takeoff_acceptance_m=0.1,
            # ModeGuided::pva_control_start: AC_PosControl::set_max_speed_accel_NE_m (WPNAV_SPEED,
            # WPNAV_ACCEL; jerk PSC_JERK_XY) and set_max_speed_accel_U_m (WPNAV_SPEED_DN, WPNAV_SPEED_UP,
            # WPNAV_ACCEL_Z; jerk PSC_JERK_Z). The caps those functions put on the jerk (the attitude
            # controller's rate and angular-acceleration limits, the vertical acceleration filter) do
            # not bind at ArduCopter's defaults and are not modelled.
            target_shaping=TargetShaping(
                speed_xy_mps=p.get("WPNAV_SPEED") * cm,
                speed_up_mps=p.get("WPNAV_SPEED_UP") * cm,
                speed_down_mps=p.get("WPNAV_SPEED_DN") * cm,
                accel_xy_mps2=p.get("WPNAV_ACCEL") * cm,
                accel_z_mps2=p.get("WPNAV_ACCEL_Z") * cm,
                jerk_xy_mps3=p.get("PSC_JERK_XY"),
                jerk_z_mps3=p.get("PSC_JERK_Z"),
                target_timeout_s=p.get("GUID_TIMEOUT"),
            ),
        )

    def reports_received_target(self) -> bool:
        # ArduCopter/GCS_MAVLink_Copter.cpp GCS_MAVLINK_Copter::send_position_target_local_ned sends
        # ModeGuided::get_target_pos/_vel/_accel: the GUIDED target, which
        # AC_PosControl::input_pos_vel_accel_NE_m moves on by its own velocity and acceleration.
        return True

    def prearm_text(self) -> str:
        return "PreArm: Need Position Estimate"

    def sysid_param(self) -> str:
        return "SYSID_THISMAV"
