"""The simulator's MAVLink protocol facts beyond the shared enums (:mod:`mavwire.enums`): the ids
of the messages it streams or sends on request, and what a keyed vehicle accepts unsigned."""

from __future__ import annotations

# Message ids of the messages the vehicle can stream or send on request
# (MAV_CMD_SET_MESSAGE_INTERVAL / MAV_CMD_REQUEST_MESSAGE address them by id).
MESSAGE_IDS: dict[str, int] = {
    "HEARTBEAT": 0,
    "SYS_STATUS": 1,
    "SYSTEM_TIME": 2,
    "GPS_RAW_INT": 24,
    "ATTITUDE": 30,
    "ATTITUDE_QUATERNION": 31,
    "LOCAL_POSITION_NED": 32,
    "GLOBAL_POSITION_INT": 33,
    "VFR_HUD": 74,
    "ATTITUDE_TARGET": 83,
    "POSITION_TARGET_LOCAL_NED": 85,
    "POSITION_TARGET_GLOBAL_INT": 87,
    "BATTERY_STATUS": 147,
    "AUTOPILOT_VERSION": 148,
    "GPS_GLOBAL_ORIGIN": 49,
    "EXTENDED_SYS_STATE": 245,
    "HOME_POSITION": 242,
    "MESSAGE_INTERVAL": 244,
    "ESTIMATOR_STATUS": 230,
    "EKF_STATUS_REPORT": 193,
}
MESSAGE_NAMES: dict[int, str] = {v: k for k, v in MESSAGE_IDS.items()}

# Signing: messages a keyed vehicle still accepts unsigned (both PX4 and
# ArduPilot let RADIO_STATUS from a radio modem through).
UNSIGNED_ALLOWED: frozenset[str] = frozenset({"RADIO_STATUS"})
