"""The vendored Foxglove JSON schemas against a second published source: the foxglove-sdk package.

``foxglove-sdk`` ships each official message schema as a protobuf FileDescriptorSet
(``foxglove.messages.<Name>.get_schema()``). Decoded here with a minimal protobuf wire-format reader
(no protobuf dependency), every message's field names, nesting and repeated-ness must match the JSON
schema the recorder embeds, recursively (``google.protobuf.Timestamp``/``Duration`` are ``{sec, nsec}``
in Foxglove JSON).
"""

from __future__ import annotations

import pytest

from gcs.recording.schemas import FoxgloveSchema, foxglove_json_schema


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    for _ in range(10):
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7
    raise ValueError("varint too long")


def _fields(buf: bytes) -> list[tuple[int, int | bytes]]:
    """(field number, value) of one protobuf message: varints as int, length-delimited as bytes."""
    out, i = [], 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i : i + n], i + n
        elif wire == 1:
            value, i = buf[i : i + 8], i + 8
        elif wire == 5:
            value, i = buf[i : i + 4], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        out.append((number, value))
    return out


LABEL_REPEATED, TYPE_MESSAGE = 3, 11


def _messages(descriptor_set: bytes) -> dict[str, list[tuple[str, bool, str | None]]]:
    """Full message name -> [(field name, repeated, message type name or None)] (descriptor.proto)."""
    out = {}
    for num, file_bytes in _fields(descriptor_set):
        if num != 1:  # FileDescriptorSet.file
            continue
        f = _fields(file_bytes)
        package = next((v.decode() for n, v in f if n == 2), "")
        for n, msg in f:
            if n != 4:  # FileDescriptorProto.message_type
                continue
            m = _fields(msg)
            name = next(v.decode() for k, v in m if k == 1)
            fields = []
            for k, fld in m:
                if k == 2:  # DescriptorProto.field
                    fd = dict(_fields(fld))
                    type_name = fd[6].decode().lstrip(".") if fd.get(5) == TYPE_MESSAGE else None
                    fields.append((fd[1].decode(), fd.get(4) == LABEL_REPEATED, type_name))
            out[f"{package}.{name}"] = fields
    return out


def _compare(json_node: dict, proto: dict, type_name: str, path: str) -> int:
    if type_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        assert set(json_node["properties"]) == {"sec", "nsec"}, path
        return 1
    fields = proto[type_name]
    assert set(json_node["properties"]) == {name for name, _, _ in fields}, path
    n = 1
    for name, repeated, sub in fields:
        node = json_node["properties"][name]
        if repeated and sub is not None:
            assert node["type"] == "array", f"{path}.{name}"
            node = node["items"]
        elif repeated:
            assert node["type"] == "array" or node.get("contentEncoding") == "base64", f"{path}.{name}"
        if sub is not None:
            assert node["type"] == "object", f"{path}.{name}"
            n += _compare(node, proto, sub, f"{path}.{name}")
    return n


@pytest.mark.parametrize("schema", list(FoxgloveSchema))
def test_vendored_json_schema_matches_the_foxglove_sdk_message_definition(schema):
    import foxglove.messages

    short = schema.value.split(".", 1)[1]
    published = getattr(foxglove.messages, short).get_schema()
    assert published.name == schema.value and published.encoding == "protobuf"
    proto = _messages(bytes(published.data))
    compared = _compare(foxglove_json_schema(schema), proto, schema.value, schema.value)
    assert compared >= 2  # the message and at least its timestamp / nested types
