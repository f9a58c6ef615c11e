"""MAVLink numbers the ground station's domain uses, as enums.

Values are those of the MAVLink ``common`` and ``ardupilotmega`` XML
definitions (checked against pymavlink in ``tests/gcs/test_link.py``), so the
domain can name commands and results without importing pymavlink.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class MavCmd(IntEnum):
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    COMPONENT_ARM_DISARM = 400
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512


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


class MavAutopilot(IntEnum):
    GENERIC = 0
    ARDUPILOTMEGA = 3
    INVALID = 8
    PX4 = 12


class MavType(IntEnum):
    GENERIC = 0
    QUADROTOR = 2
    GCS = 6


class MavModeFlag(IntFlag):
    CUSTOM_MODE_ENABLED = 1
    GUIDED_ENABLED = 8
    SAFETY_ARMED = 128


class MavFrame(IntEnum):
    LOCAL_NED = 1


class MavLandedState(IntEnum):
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavComponent(IntEnum):
    ALL = 0
    AUTOPILOT1 = 1
    MISSIONPLANNER = 190


# Ground-station identity defaults (SPEC §7).
GCS_SYSID_DEFAULT = 255
GCS_COMPID_DEFAULT = int(MavComponent.MISSIONPLANNER)
