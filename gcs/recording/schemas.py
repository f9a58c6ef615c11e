"""JSON Schemas for the recording (SPEC §8).

Three families:

* ``mavlink.<MSGNAME>``: generated from pymavlink's message definitions
  (field names, C types, array lengths, units, enums) of the
  ``ardupilotmega`` dialect, which includes ``common``. One schema per
  message type; generated once per process and cached.
* ``foxglove.*``: the official Foxglove JSON schemas, vendored verbatim in
  ``foxglove_schemas/`` (see the README there).
* ``formation_sitl.*``: this project's own channels (raw MAVLink frames,
  coordinator state).

This module is at the recording edge and may import pymavlink.
"""

from __future__ import annotations

import functools
import json
from enum import Enum
from importlib import resources
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink_dialect

JSON_SCHEMA_ENCODING = "jsonschema"
JSON_MESSAGE_ENCODING = "json"

# Inclusive value ranges of MAVLink's integer C types.
_INT_RANGES: dict[str, tuple[int, int]] = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    # MAVLink's uint8_t_mavlink_version (HEARTBEAT.mavlink_version) is a uint8.
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}
_FLOAT_TYPES = frozenset({"float", "double"})


class FoxgloveSchema(Enum):
    """Official Foxglove schema names used by the recorder (value = schema name)."""

    FRAME_TRANSFORMS = "foxglove.FrameTransforms"
    POSE_IN_FRAME = "foxglove.PoseInFrame"
    LOCATION_FIX = "foxglove.LocationFix"
    SCENE_UPDATE = "foxglove.SceneUpdate"
    LOG = "foxglove.Log"


MAVLINK_RAW_SCHEMA_NAME = "formation_sitl.MavlinkRaw"
COORDINATOR_STATE_SCHEMA_NAME = "formation_sitl.CoordinatorState"
ATTITUDE_ERROR_SCHEMA_NAME = "formation_sitl.AttitudeTrackingError"
POSITION_ERROR_SCHEMA_NAME = "formation_sitl.PositionTrackingError"


def mavlink_schema_name(msg_name: str) -> str:
    """``mavlink.<MSGNAME>`` (SPEC §8)."""
    return f"mavlink.{msg_name}"


def mavlink_message_class(msg_name: str) -> type:
    """The pymavlink class of message ``msg_name`` (e.g. ``"ATTITUDE"``).

    Raises ``KeyError`` naming the message if the dialect does not define it.
    """
    cls = _classes_by_name().get(msg_name)
    if cls is None:
        raise KeyError(f"MAVLink message {msg_name!r} is not defined in the ardupilotmega/common dialect")
    return cls


@functools.cache
def _classes_by_name() -> dict[str, type]:
    return {cls.msgname: cls for cls in mavlink_dialect.mavlink_map.values()}


def _field_schema(ctype: str, array_length: int, unit: str, enum: str) -> dict[str, Any]:
    notes = []
    if unit:
        notes.append(f"unit: {unit}")
    if enum:
        notes.append(f"enum: {enum}")
    notes.append(f"MAVLink type: {ctype}" + (f"[{array_length}]" if array_length else ""))
    description = "; ".join(notes)
    if ctype == "char":
        # pymavlink decodes char arrays as (NUL-stripped) text.
        return {"type": "string", "maxLength": max(array_length, 1), "description": description}
    if ctype in _FLOAT_TYPES:
        element: dict[str, Any] = {"type": ["number", "null"]}  # NaN / inf are logged as null
    elif ctype in _INT_RANGES:
        lo, hi = _INT_RANGES[ctype]
        element = {"type": "integer", "minimum": lo, "maximum": hi}
    else:  # pragma: no cover - guards against a future pymavlink type
        raise ValueError(f"unknown MAVLink field type {ctype!r}")
    if array_length:
        return {
            "type": "array",
            "items": element,
            "minItems": array_length,
            "maxItems": array_length,
            "description": description,
        }
    return {**element, "description": description}


@functools.cache
def mavlink_json_schema(msg_name: str) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) for the decoded JSON of MAVLink message ``msg_name``.

    Properties are the message's fields in wire-definition order (including
    MAVLink 2 extension fields); all are required and no others are allowed.
    Cached: callers must not mutate the returned dict.
    """
    cls = mavlink_message_class(msg_name)
    units = getattr(cls, "fieldunits_by_name", {}) or {}
    enums = getattr(cls, "fieldenums_by_name", {}) or {}
    # pymavlink: fieldtypes follow fieldnames (definition order), array_lengths
    # follow ordered_fieldnames (wire order).
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    properties = {
        name: _field_schema(ctype, lengths[name], units.get(name, ""), enums.get(name, ""))
        for name, ctype in zip(cls.fieldnames, cls.fieldtypes)
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": mavlink_schema_name(msg_name),
        "description": f"MAVLink message {msg_name} (id {cls.id}) decoded by pymavlink",
        "type": "object",
        "properties": properties,
        "required": list(cls.fieldnames),
        "additionalProperties": False,
    }


@functools.cache
def mavlink_json_schema_bytes(msg_name: str) -> bytes:
    """:func:`mavlink_json_schema` serialised (the MCAP schema record's data)."""
    return json.dumps(mavlink_json_schema(msg_name), separators=(",", ":")).encode()


@functools.cache
def foxglove_json_schema(schema: FoxgloveSchema) -> dict[str, Any]:
    """The vendored official Foxglove JSON schema (cached; do not mutate)."""
    file_name = schema.value.split(".", 1)[1] + ".json"
    text = resources.files("gcs.recording").joinpath("foxglove_schemas", file_name).read_text("utf-8")
    return json.loads(text)


_TIME = {
    "type": "object",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
    "required": ["sec", "nsec"],
}

MAVLINK_RAW_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": MAVLINK_RAW_SCHEMA_NAME,
    "description": "One MAVLink frame exactly as it crossed the link (SPEC §8)",
    "type": "object",
    "properties": {
        "sysid": {"type": "integer", "minimum": 0, "maximum": 255, "description": "sender system id"},
        "compid": {"type": "integer", "minimum": 0, "maximum": 255, "description": "sender component id"},
        "msgid": {"type": "integer", "minimum": 0, "maximum": 2**24 - 1},
        "seq": {"type": "integer", "minimum": 0, "maximum": 255},
        "direction": {"enum": ["rx", "tx"], "description": "rx: received by the ground station; tx: sent"},
        "vehicle": {
            "type": "integer",
            "minimum": 0,
            "maximum": 255,
            "description": "system id of the vehicle this frame came from (rx) or went to (tx)",
        },
        "data_base64": {"type": "string", "contentEncoding": "base64", "description": "the whole frame"},
    },
    "required": ["sysid", "compid", "msgid", "seq", "direction", "vehicle", "data_base64"],
    "additionalProperties": False,
}

COORDINATOR_STATE_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": COORDINATOR_STATE_SCHEMA_NAME,
    "description": "Virtual-structure coordinator state (SPEC §8)",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "stage": {"type": "string", "description": "mission/coordinator stage name"},
        "k_coord": {"type": ["number", "null"], "description": "coordination spring coefficient k_coord, N/m"},
        "vehicles": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "sysid": {"type": "integer", "minimum": 0, "maximum": 255},
                    "d_c_m": {
                        "type": ["number", "null"],
                        "description": "coordination spring rest length d_c in use (SPEC §5), m",
                    },
                },
                "required": ["sysid", "d_c_m"],
                "additionalProperties": False,
            },
        },
        "max_d_c_m": {"type": ["number", "null"], "description": "largest d_c over the vehicles, m"},
    },
    "required": ["timestamp", "stage", "k_coord", "vehicles", "max_d_c_m"],
    "additionalProperties": False,
}


def _error_schema(title: str, axes: tuple[str, str, str], unit: str, what: str) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": (
            f"Live {what} tracking error of one vehicle, reference minus actual (SPEC §6), "
            "thesis frames (FLU body / world ENU), latest reference held; for display. "
            "The report recomputes RMS values with time alignment."
        ),
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "time_boot_ms": {"type": "integer", "minimum": 0, "description": "of the actual sample"},
            **{a: {"type": ["number", "null"], "description": f"e_{a}, {unit}"} for a in axes},
        },
        "required": ["timestamp", "time_boot_ms", *axes],
        "additionalProperties": False,
    }


ATTITUDE_ERROR_SCHEMA = _error_schema(ATTITUDE_ERROR_SCHEMA_NAME, ("phi", "theta", "psi"), "rad", "attitude")
POSITION_ERROR_SCHEMA = _error_schema(POSITION_ERROR_SCHEMA_NAME, ("x", "y", "z"), "m", "position")


WALL_CLOCK_SCHEMA_NAME = "formation_sitl.WallClock"
WALL_CLOCK_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": WALL_CLOCK_SCHEMA_NAME,
    "description": "The wall-clock instant of a log time: a gcs run log is on the simulated time line, "
    "these samples (about one per wall second) say when it really was",
    "type": "object",
    "properties": {"wall_time_ns": {"type": "integer", "description": "ns since the Unix epoch, wall clock"}},
    "required": ["wall_time_ns"],
}

FORMATION_CONFIG_SCHEMA_NAME = "formation_sitl.FormationConfig"
FORMATION_CHECK_SCHEMA_NAME = "formation_sitl.FormationCheck"
FLIGHT_OUTCOME_SCHEMA_NAME = "formation_sitl.FlightOutcome"

_NUMBER_OR_NULL = {"type": ["number", "null"]}


def _numbers(description: str) -> dict[str, Any]:
    return {**_NUMBER_OR_NULL, "description": description}


FORMATION_CONFIG_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": FORMATION_CONFIG_SCHEMA_NAME,
    "description": "What the formation is judged by (gcs.formation.convergence), written when the formation starts",
    "type": "object",
    "properties": {
        "sysids": {
            "type": "array",
            "items": {"type": "integer", "minimum": 1, "maximum": 255},
            "description": "every mission vehicle",
        },
        "radius_tolerance_m": _numbers("references' radius (and altitude) tolerance, m"),
        "spacing_tolerance_m": _numbers("references' neighbour-spacing tolerance, m"),
        "tracking_tolerance_m": _numbers("reported position against reference, m"),
        "speed_tolerance_mps": _numbers("references slower than this, m/s"),
        "hold_time_s": _numbers("the rule must hold this long, s"),
        "timeout_s": _numbers("give up this long after the formation began, s"),
        "climb_time_s": _numbers("quintic climb duration, s"),
        "d_targ_m": _numbers("circle radius, m"),
        "altitude_m": _numbers("target altitude, m"),
        "safety_distance_m": _numbers("minimum separation guard, m"),
        "reported_accuracy_m": {
            "type": "object",
            "additionalProperties": _NUMBER_OR_NULL,
            "description": "per sysid: the horizontal position accuracy it reports "
            "(GPS_RAW_INT h_acc), m; null: none reported",
        },
    },
    "required": [
        "sysids",
        "radius_tolerance_m",
        "spacing_tolerance_m",
        "tracking_tolerance_m",
        "speed_tolerance_mps",
        "hold_time_s",
        "timeout_s",
        "climb_time_s",
        "d_targ_m",
        "altitude_m",
    ],
}

FORMATION_CHECK_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": FORMATION_CHECK_SCHEMA_NAME,
    "description": "One convergence check of the formation (gcs.formation.convergence): references against the circle, "
    "reported positions against references; null where undefined",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "mission seconds since the formation began"},
        "phase": {"type": "string"},
        "sysids": {"type": "array", "items": {"type": "integer"}, "description": "vehicles flying in the formation"},
        "after_climb": {"type": "boolean"},
        "ref_radius_error_m": _numbers("references: max | |r_i - T| - d_targ |, m"),
        "ref_spacing_error_m": _numbers("references: max | d_ij - d_near | over two nearest neighbours, m"),
        "ref_altitude_error_m": _numbers("references: max | z - target altitude |, m"),
        "ref_speed_mps": _numbers("references: largest horizontal speed, m/s"),
        "tracking_error_m": _numbers("max |p_i - r_i|, reported position against reference, m"),
        "tracking_m": {"type": "array", "items": _NUMBER_OR_NULL, "description": "|p_i - r_i| per vehicle, m"},
        "radius_error_m": _numbers("reported positions: radius error, m"),
        "spacing_error_m": _numbers("reported positions: spacing error, m"),
        "altitude_error_m": _numbers("reported positions: altitude error, m"),
        "speed_mps": _numbers("reported positions: largest horizontal speed, m/s"),
        "d_near_m": _numbers("neighbour spacing of the circle for the vehicles flying, m"),
        "min_separation_m": _numbers("smallest measured 3-D separation since the previous check, m"),
    },
    "required": [
        "t_s",
        "sysids",
        "after_climb",
        "ref_radius_error_m",
        "ref_spacing_error_m",
        "ref_altitude_error_m",
        "ref_speed_mps",
        "tracking_error_m",
        "tracking_m",
    ],
}

FLIGHT_OUTCOME_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": FLIGHT_OUTCOME_SCHEMA_NAME,
    "description": "How the mission and each vehicle ended (gcs.flight.Ending), written at the end",
    "type": "object",
    "properties": {
        "completed": {"type": "boolean"},
        "stopped_by_user": {"type": "boolean"},
        "errors": {"type": "array", "items": {"type": "string"}},
        "min_separation_m": _numbers("smallest measured 3-D separation since the last formation check, m"),
        "vehicles": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "sysid": {"type": "integer"},
                    "ending": {
                        "enum": [
                            "landed_disarmed",
                            "landed_by_failsafe",
                            "lost_airborne",
                            "left_airborne",
                            "landed_armed",
                            "never_flew",
                        ]
                    },
                    "ending_text": {"type": "string", "description": "the ending, in words"},
                    "engaged": {"type": "boolean"},
                    "lost": {"type": "boolean"},
                    "error": {"type": ["string", "null"]},
                },
                "required": ["sysid", "ending"],
            },
        },
    },
    "required": ["completed", "vehicles"],
}
