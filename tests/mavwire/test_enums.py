"""The shared MAVLink enums (mavwire.enums) hold pymavlink's values, member by member."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common

from mavwire import enums as e

_PREFIX = {
    e.MavCmd: "MAV_CMD_",
    e.MavResult: "MAV_RESULT_",
    e.MavFrame: "MAV_FRAME_",
    e.MavModeFlag: "MAV_MODE_FLAG_",
    e.MavState: "MAV_STATE_",
    e.MavLandedState: "MAV_LANDED_STATE_",
    e.MavSeverity: "MAV_SEVERITY_",
    e.MavParamType: "MAV_PARAM_TYPE_",
    e.MavProtocolCapability: "MAV_PROTOCOL_CAPABILITY_",
    e.MavMissionResult: "MAV_MISSION_",
    e.MavType: "MAV_TYPE_",
    e.MavAutopilot: "MAV_AUTOPILOT_",
    e.MavComponent: "MAV_COMP_ID_",
    e.PositionTargetTypemask: "POSITION_TARGET_TYPEMASK_",
    e.AttitudeTargetTypemask: "ATTITUDE_TARGET_TYPEMASK_",
}
_NAMES = {
    e.MavComponent: {"ALL": "MAV_COMP_ID_ALL"},
    e.MavSysStatusSensor: {
        "GYRO_3D": "MAV_SYS_STATUS_SENSOR_3D_GYRO",
        "ACCEL_3D": "MAV_SYS_STATUS_SENSOR_3D_ACCEL",
        "MAG_3D": "MAV_SYS_STATUS_SENSOR_3D_MAG",
        "AHRS": "MAV_SYS_STATUS_AHRS",
        "PREARM_CHECK": "MAV_SYS_STATUS_PREARM_CHECK",
    },
}
# In common.xml but newer than some pymavlink releases' bundled definitions.
_NEWER_THAN_PYMAVLINK = {
    "MAV_RESULT_CANCELLED",
    "MAV_RESULT_COMMAND_LONG_ONLY",
    "MAV_RESULT_COMMAND_INT_ONLY",
    "ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET",
}


def _pymavlink_name(enum_cls, member) -> str:
    special = _NAMES.get(enum_cls, {})
    if member.name in special:
        return special[member.name]
    if enum_cls is e.MavSysStatusSensor:
        return "MAV_SYS_STATUS_SENSOR_" + member.name
    return _PREFIX[enum_cls] + member.name


def test_every_member_of_every_enum_has_pymavlinks_value():
    checked = 0
    for enum_cls in (*_PREFIX, e.MavSysStatusSensor):
        for member in enum_cls:
            name = _pymavlink_name(enum_cls, member)
            value = getattr(common, name, getattr(apm, name, None))
            if value is None and name in _NEWER_THAN_PYMAVLINK:
                continue
            assert value == member.value, name
            checked += 1
    assert checked > 100


def test_the_plain_int_typemask_bits_equal_the_flags():
    for member in e.PositionTargetTypemask:
        assert getattr(e.PositionTargetTypemaskBits, member.name) == int(member)
