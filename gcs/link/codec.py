"""MAVLink 2 codec for one peer: the only place that builds or reads pymavlink messages.

A :class:`MavCodec` owns one pymavlink ``MAVLink`` state machine, so sequence
numbers and partially received packets are per peer address (a shared link
keeps one codec per address it hears from). Encoding turns a
:class:`~gcs.link.messages.MessageSpec` into bytes; decoding turns bytes into
pymavlink objects (handed to the recorder) and :class:`~gcs.link.messages.Message`
values (handed to the domain).
"""

from __future__ import annotations

import functools
import time
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link.messages import Message, MessageSpec
from mavwire import WireFrame, encode_v2, layouts_of, split_v2

#: Wire layouts of the dialect, by message id and by name (the unsigned fast path, :mod:`mavwire`).
_LAYOUTS = layouts_of(mavlink)
_LAYOUT_BY_NAME = {layout.name: layout for layout in _LAYOUTS.values()}

# MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
_SIGNING_EPOCH_UNIX_S = 1420070400


class _ByteSink:
    """File-like sink pymavlink's ``MAVLink.send`` writes one packet into."""

    def __init__(self) -> None:
        self.data = b""

    def write(self, buf: bytes) -> None:
        self.data = bytes(buf)


class Decoded(NamedTuple):
    """One received packet: the wire record (for the recorder) and the domain view.

    A named tuple, not a dataclass: one is built per received message (hot path).
    """

    raw: Any  # mavwire.WireFrame (unsigned MAVLink 2) or pymavlink MAVLink_message (anything else)
    message: Message


def message_id(name: str) -> int:
    """MAVLink message id of ``name`` (``ValueError`` if unknown)."""
    try:
        return int(getattr(mavlink, f"MAVLINK_MSG_ID_{name.upper()}"))
    except AttributeError:
        raise ValueError(f"unknown MAVLink message {name!r}") from None


def _message_class(name: str) -> type:
    try:
        return mavlink.mavlink_map[message_id(name)]
    except KeyError:
        raise ValueError(f"unknown MAVLink message {name!r}") from None


@functools.lru_cache(maxsize=None)
def _layout(name: str) -> tuple[type, dict[str, Any], tuple[str, ...]]:
    """(pymavlink class, default value per field, ``char`` fields) of message ``name``."""
    cls = _message_class(name)
    lengths = cls.array_lengths or [0] * len(cls.fieldnames)
    defaults = {f: _default_value(t, n) for f, t, n in zip(cls.fieldnames, cls.fieldtypes, lengths)}
    return cls, defaults, tuple(f for f, t in zip(cls.fieldnames, cls.fieldtypes) if t == "char")


def _default_value(fieldtype: str, array_length: int) -> Any:
    if fieldtype == "char":
        return b""
    zero = 0.0 if fieldtype in ("float", "double") else 0
    return [zero] * array_length if array_length else zero


def to_message(raw: Any) -> Message:
    """Domain view of a pymavlink message (``char`` arrays as ``str``)."""
    fields = {}
    for name in raw.get_fieldnames():
        value = getattr(raw, name)
        if isinstance(value, bytes):
            value = value.split(b"\x00", 1)[0].decode("utf-8", errors="replace")  # as mavwire does
        fields[name] = value
    return Message(name=raw.get_type(), src_sysid=raw.get_srcSystem(), src_compid=raw.get_srcComponent(), fields=fields)


def _all_fields(spec: MessageSpec) -> dict[str, Any]:
    """Every field of ``spec``'s message: the given values, zero for the rest; ``ValueError`` for unknown ones."""
    _, defaults, _ = _layout(spec.name)
    given = spec.fields
    if not defaults.keys() >= given.keys():
        raise ValueError(f"{spec.name} has no field(s) {sorted(given.keys() - defaults.keys())}")
    if len(given) == len(defaults) and type(given) is dict:  # all given (the setpoint stream): no copy
        return given
    fields = dict(defaults)
    fields.update(given)
    return fields


class MavCodec:
    """Encoder/decoder with per-peer MAVLink 2 state.

    ``signing_key`` (32 bytes) signs every outgoing packet (MAVLink 2 signing).
    Bad packets (CRC errors, garbage) are counted in ``bad_packets`` and dropped.
    """

    def __init__(self, src_sysid: int, src_compid: int, *, signing_key: bytes | None = None) -> None:
        self._sink = _ByteSink()
        self._mav = mavlink.MAVLink(self._sink, srcSystem=src_sysid, srcComponent=src_compid)
        self._mav.robust_parsing = True
        self.bad_packets = 0
        self._signing_key = signing_key
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("MAVLink signing key must be 32 bytes")
            self._mav.signing.secret_key = signing_key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = 0
            self._mav.signing.timestamp = int((time.time() - _SIGNING_EPOCH_UNIX_S) * 1e5)

    def build(self, spec: MessageSpec) -> Any:
        """The pymavlink message for ``spec``; missing fields are zero."""
        cls, _, char_fields = _layout(spec.name)
        kwargs = dict(_all_fields(spec))  # changed below: never the caller's dict
        for name in char_fields:
            if isinstance(kwargs[name], str):
                kwargs[name] = kwargs[name].encode("utf-8")
        return cls(**kwargs)

    def encode(self, spec: MessageSpec) -> tuple[Any, bytes]:
        """Build and pack ``spec``; returns (wire record for the recorder, packet bytes). Advances the sequence.

        Unsigned links pack with :func:`mavwire.encode_v2` (byte-identical to pymavlink, a
        fraction of its cost); signed ones through pymavlink's signing.
        """
        if self._signing_key is None:
            fields = _all_fields(spec)  # ValueError for an unknown message or field
            layout = _LAYOUT_BY_NAME[spec.name]
            mav = self._mav
            seq = mav.seq
            data = encode_v2(layout, fields, seq=seq, sysid=mav.srcSystem, compid=mav.srcComponent)
            mav.seq = (seq + 1) % 256
            return WireFrame(layout, mav.srcSystem, mav.srcComponent, seq, fields, data), data
        raw = self.build(spec)
        self._mav.send(raw)
        return raw, self._sink.data

    def decode(self, data: bytes) -> list[Decoded]:
        """Feed received bytes; yields every complete, valid packet in them (see :meth:`decode_split`)."""
        raws, messages = self.decode_split(data)
        return [Decoded(raw, message) for raw, message in zip(raws, messages)]

    def decode_split(self, data: bytes) -> tuple[list[Any], list[Message]]:
        """Feed received bytes: the wire records and the domain views of every complete, valid packet
        in them, as two lists in the order received (one object per message and list, none per pair).

        A datagram of whole, valid, unsigned MAVLink 2 frames (the normal case) is split by
        :func:`mavwire.split_v2`; anything else — a signed link, MAVLink 1, a partial or bad
        frame, garbage — goes through pymavlink's parser, which counts and resynchronises.
        """
        if self._signing_key is None and not self._mav.buf_len():
            frames = split_v2(data, _LAYOUTS)
            if frames is not None:
                return frames, [Message(f.layout.name, f.sysid, f.compid, f.fields) for f in frames]
        try:
            packets = self._mav.parse_buffer(data) or []
        except mavlink.MAVError:
            self.bad_packets += 1
            return [], []
        raws, messages = [], []
        for raw in packets:
            if raw.get_type() == "BAD_DATA":
                self.bad_packets += 1
                continue
            raws.append(raw)
            messages.append(to_message(raw))
        return raws, messages
