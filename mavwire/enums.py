"""MAVLink numbers both sides name, as typed enums (a leaf: imports nothing of the project).

Domain code on either side (the ground station's flight and adapters, the simulator's node and
personalities) never imports pymavlink; it names messages by their MAVLink name (``"HEARTBEAT"``)
and uses these enums for field values. The values are those of the MAVLink ``common`` message set
(and ``ardupilotmega`` for ArduPilot-only names); ``tests/mavwire/test_enums.py`` checks every
member against pymavlink, so a typo cannot go unnoticed.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class MavCmd(IntEnum):
    """The MAV_CMD values the project sends or handles (a vehicle answers any other UNSUPPORTED)."""

    NAV_WAYPOINT = 16
    NAV_LOITER_UNLIM = 17
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    CONDITION_YAW = 115
    DO_SET_MODE = 176
    DO_CHANGE_SPEED = 178
    DO_SET_HOME = 179
    DO_REPOSITION = 192
    PREFLIGHT_REBOOT_SHUTDOWN = 246
    COMPONENT_ARM_DISARM = 400
    GET_MESSAGE_INTERVAL = 510
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_AUTOPILOT_CAPABILITIES = 520


class MavResult(IntEnum):
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6  # common.xml; pymavlink's bundled XML may predate it
    COMMAND_LONG_ONLY = 7
    COMMAND_INT_ONLY = 8


class MavFrame(IntEnum):
    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    LOCAL_ENU = 4
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11
    BODY_FRD = 12
    LOCAL_FRD = 20
    LOCAL_FLU = 21


class PositionTargetTypemask(IntFlag):
    """POSITION_TARGET_TYPEMASK: a set bit means *ignore* that field (SPEC §7)."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048


class PositionTargetTypemaskBits:
    """The same bits as plain ints, for per-setpoint code (``int & IntFlag`` builds an enum member each time)."""

    X_IGNORE = int(PositionTargetTypemask.X_IGNORE)
    Y_IGNORE = int(PositionTargetTypemask.Y_IGNORE)
    Z_IGNORE = int(PositionTargetTypemask.Z_IGNORE)
    VX_IGNORE = int(PositionTargetTypemask.VX_IGNORE)
    VY_IGNORE = int(PositionTargetTypemask.VY_IGNORE)
    VZ_IGNORE = int(PositionTargetTypemask.VZ_IGNORE)
    AX_IGNORE = int(PositionTargetTypemask.AX_IGNORE)
    AY_IGNORE = int(PositionTargetTypemask.AY_IGNORE)
    AZ_IGNORE = int(PositionTargetTypemask.AZ_IGNORE)
    FORCE_SET = int(PositionTargetTypemask.FORCE_SET)
    YAW_IGNORE = int(PositionTargetTypemask.YAW_IGNORE)
    YAW_RATE_IGNORE = int(PositionTargetTypemask.YAW_RATE_IGNORE)


class MavModeFlag(IntFlag):
    CUSTOM_MODE_ENABLED = 1
    TEST_ENABLED = 2
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    HIL_ENABLED = 32
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


class MavState(IntEnum):
    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6
    POWEROFF = 7


class MavType(IntEnum):
    GENERIC = 0
    QUADROTOR = 2
    GCS = 6


class MavAutopilot(IntEnum):
    GENERIC = 0
    ARDUPILOTMEGA = 3
    INVALID = 8
    PX4 = 12


class MavComponent(IntEnum):
    ALL = 0
    AUTOPILOT1 = 1
    MISSIONPLANNER = 190


class MavLandedState(IntEnum):
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavSeverity(IntEnum):
    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class MavParamType(IntEnum):
    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    REAL32 = 9


class MavMissionResult(IntEnum):
    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4


class MavProtocolCapability(IntFlag):
    MISSION_FLOAT = 1
    PARAM_FLOAT = 2
    MISSION_INT = 4
    COMMAND_INT = 8
    PARAM_ENCODE_BYTEWISE = 16
    FTP = 32
    SET_ATTITUDE_TARGET = 64
    SET_POSITION_TARGET_LOCAL_NED = 128
    SET_POSITION_TARGET_GLOBAL_INT = 256
    TERRAIN = 512
    MAVLINK2 = 8192
    PARAM_ENCODE_C_CAST = 131072


class MavSysStatusSensor(IntFlag):
    GYRO_3D = 1
    ACCEL_3D = 2
    MAG_3D = 4
    ABSOLUTE_PRESSURE = 8
    GPS = 32
    ANGULAR_RATE_CONTROL = 1024
    ATTITUDE_STABILIZATION = 2048
    YAW_POSITION = 4096
    Z_ALTITUDE_CONTROL = 8192
    XY_POSITION_CONTROL = 16384
    MOTOR_OUTPUTS = 32768
    AHRS = 2097152
    PREARM_CHECK = 268435456


class AttitudeTargetTypemask(IntFlag):
    BODY_ROLL_RATE_IGNORE = 1
    BODY_PITCH_RATE_IGNORE = 2
    BODY_YAW_RATE_IGNORE = 4
    THRUST_BODY_SET = 32
    THROTTLE_IGNORE = 64
    ATTITUDE_IGNORE = 128
