import json

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs.recording.recorder import _MavlinkEncoder
from gcs.recording.schemas import (
    FoxgloveSchema,
    foxglove_json_schema,
    mavlink_json_schema,
    mavlink_message_class,
)

ALL_NAMES = sorted(cls.msgname for cls in mav.mavlink_map.values())


def test_every_dialect_message_has_a_valid_json_schema():
    for name in ALL_NAMES:
        schema = mavlink_json_schema(name)
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["title"] == f"mavlink.{name}"
        assert list(schema["properties"]) == list(mavlink_message_class(name).fieldnames)


def test_field_types_ranges_arrays_and_units():
    att = mavlink_json_schema("ATTITUDE_TARGET")["properties"]
    assert att["q"]["type"] == "array" and att["q"]["minItems"] == att["q"]["maxItems"] == 4
    assert att["q"]["items"]["type"] == ["number", "null"]
    assert att["type_mask"]["minimum"] == 0 and att["type_mask"]["maximum"] == 255
    assert "unit: rad/s" in att["body_roll_rate"]["description"]
    assert "enum: ATTITUDE_TARGET_TYPEMASK" in att["type_mask"]["description"]
    lp = mavlink_json_schema("LOCAL_POSITION_NED")["properties"]
    assert lp["time_boot_ms"]["maximum"] == 2**32 - 1 and "unit: ms" in lp["time_boot_ms"]["description"]
    st_ = mavlink_json_schema("STATUSTEXT")["properties"]["text"]
    assert st_ == {**st_, "type": "string", "maxLength": 50}
    gp = mavlink_json_schema("GLOBAL_POSITION_INT")["properties"]["lat"]
    assert (gp["minimum"], gp["maximum"]) == (-(2**31), 2**31 - 1)


def test_schema_rejects_out_of_range_and_unknown_fields():
    v = jsonschema.Draft202012Validator(mavlink_json_schema("HEARTBEAT"))
    good = {"type": 2, "autopilot": 12, "base_mode": 0, "custom_mode": 0, "system_status": 4, "mavlink_version": 3}
    assert v.is_valid(good)
    assert not v.is_valid({**good, "type": 256})
    assert not v.is_valid({**good, "extra": 1})
    assert not v.is_valid({k: x for k, x in good.items() if k != "type"})


def test_unknown_message_name_is_a_clear_error():
    with pytest.raises(KeyError, match="NOT_A_MESSAGE"):
        mavlink_json_schema("NOT_A_MESSAGE")


@pytest.mark.parametrize("schema", list(FoxgloveSchema))
def test_vendored_foxglove_schemas_are_the_official_ones(schema):
    s = foxglove_json_schema(schema)
    jsonschema.Draft7Validator.check_schema(s)
    assert s["title"] == schema.value


finite = st.floats(allow_nan=False, allow_infinity=False, width=32)
any_float = st.floats(width=32)


@settings(max_examples=60, deadline=None)
@given(
    roll=any_float,
    pitch=finite,
    q=st.lists(any_float, min_size=4, max_size=4),
    boot=st.integers(0, 2**32 - 1),
    mask=st.integers(0, 255),
)
def test_encoded_messages_round_trip_and_validate(roll, pitch, q, boot, mask):
    link = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    for msg in (
        mav.MAVLink_attitude_message(boot, roll, pitch, 0.0, 0.0, 0.0, 0.0),
        mav.MAVLink_attitude_target_message(boot, mask, q, 0.0, 0.0, 0.0, 0.0),
    ):
        d = link.decode(bytearray(msg.pack(link)))
        doc = json.loads(_MavlinkEncoder(type(d))(d))
        jsonschema.validate(doc, mavlink_json_schema(d.get_type()))
        assert doc["time_boot_ms"] == boot
        for name in d.fieldnames:
            value = getattr(d, name)
            values = value if isinstance(value, list) else [value]
            docs = doc[name] if isinstance(value, list) else [doc[name]]
            for a, b in zip(values, docs):
                if isinstance(a, float) and a != a or a in (float("inf"), float("-inf")):
                    assert b is None
                else:
                    assert a == b
