"""MAVLink 2 framing without pymavlink message objects: the per-message hot path at scale.

pymavlink builds a Python object per message and parses byte by byte; at
hundreds of vehicles x 50 Hz streams that is most of a core on each side of the
link (``bench/scale.py``). This module packs and splits plain
(unsigned) MAVLink 2 frames with one precompiled :class:`struct.Struct` per
message id and the C CRC of ``fastcrc`` (pymavlink's own dependency), reading
every layout from pymavlink's generated dialect classes, so the two can never
disagree about a field.

Frame (MAVLink 2, unsigned)::

    0xFD | len | incompat | compat | seq | sysid | compid | msgid (3 bytes, LE) | payload[len] | crc (LE)

``crc`` is CRC-16/MCRF4XX over everything after the magic byte, then the
message's ``crc_extra``. Trailing zero bytes of the payload are not sent
(MAVLink 2 truncation; at least one byte stays) and are restored on receipt,
as are extension fields an older sender did not know.

Only the common case is handled here: :func:`split_v2` returns ``None`` for
anything else (a MAVLink 1 frame, a signed frame, an unknown id, a bad CRC, a
partial frame, garbage) and the caller falls back to pymavlink's parser, which
keeps its exact behaviour for those (counting, signing checks, resync).
"""

from __future__ import annotations

import inspect
import operator
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Callable

from fastcrc import crc16

_mcrf4xx = crc16.mcrf4xx
_HEAD_V2 = struct.Struct("<B2xBBBHB")  # MAVLink 2 header after the magic byte (incompat/compat flags 0)
_CRC_LE = struct.Struct("<H")
_BYTE = tuple(bytes((i,)) for i in range(256))
MAGIC_V2 = 0xFD
HEADER_LEN_V2 = 10
CRC_LEN = 2


def _text(value: bytes) -> str:
    """A ``char[n]`` field as text: up to the first NUL, undecodable bytes replaced."""
    return value.split(b"\x00", 1)[0].decode("utf-8", errors="replace")


@dataclass(frozen=True)
class WireLayout:
    """Wire layout of one message id, from pymavlink's generated class.

    ``wire_names`` are the fields in wire order (by type size, as MAVLink
    sorts them); ``names`` in declared order (what the message definition
    lists and the fields dicts use).
    """

    msgid: int
    name: str
    crc_extra: int
    size: int
    """Full payload length in bytes, extensions included."""
    unpack: Callable[[bytes], tuple]
    pack: Callable[..., bytes]
    names: tuple[str, ...]
    wire_names: tuple[str, ...]
    required: frozenset[str]
    """Fields that are not MAVLink 2 extensions (an encoder must be given them)."""
    char_fields: frozenset[str]
    array_lengths: Mapping[str, int]
    """Numeric array fields (length > 1) and their lengths."""
    to_fields: Callable[[tuple], dict[str, Any]]
    """Unpacked struct items -> fields dict in declared order (char arrays as ``str``, arrays as lists)."""
    scalar_getter: Callable[[Mapping[str, Any]], tuple] | None
    """For messages of scalars only: fields -> wire-order values in one call (KeyError if one is missing)."""
    flat_getter: Callable[[Mapping[str, Any]], tuple] | None = None
    """For messages with numeric arrays and no chars: fields -> flattened wire-order values (KeyError if a
    field is missing or None or an array has the wrong length: :meth:`wire_values` then decides)."""
    decode_from: Callable[[bytes, int], dict[str, Any]] | None = None
    """``(buffer, offset) -> fields dict`` of the full payload at ``offset`` (:attr:`unpack` and :attr:`to_fields`
    in one generated call: the receive path's per-frame decode)."""

    @classmethod
    def from_class(cls, msg_cls: type) -> WireLayout:
        ordered = tuple(msg_cls.ordered_fieldnames)
        declared = tuple(msg_cls.fieldnames)
        items_per_field = list(msg_cls.lengths)  # wire order; a char[n] is one struct item
        types = dict(zip(declared, msg_cls.fieldtypes))  # declared order
        char_fields = frozenset(f for f in declared if types[f] == "char")
        start = {}
        offset = 0
        for name, k in zip(ordered, items_per_field):
            start[name] = offset
            offset += k
        arrays = {name: k for name, k in zip(ordered, items_per_field) if k > 1}
        to_fields = _field_builder(declared, start, arrays, char_fields)
        decode_from = _decoder(msg_cls.unpacker.unpack_from, _fields_display(declared, start, arrays, char_fields))
        try:
            params = inspect.signature(msg_cls.__init__).parameters
            required = frozenset(n for n in declared if n in params and params[n].default is inspect.Parameter.empty)
        except (TypeError, ValueError):  # pragma: no cover - generated classes always have a signature
            required = frozenset(declared)
        unpacker = msg_cls.unpacker
        return cls(
            msgid=int(msg_cls.id),
            name=str(msg_cls.msgname),
            crc_extra=int(msg_cls.crc_extra),
            size=int(unpacker.size),
            unpack=unpacker.unpack,
            pack=unpacker.pack,
            names=declared,
            wire_names=ordered,
            required=required,
            char_fields=char_fields,
            array_lengths=arrays,
            to_fields=to_fields,
            scalar_getter=(_tuple_getter(ordered) if not arrays and not char_fields else None),
            flat_getter=(_flat_getter(ordered, arrays) if arrays and not char_fields else None),
            decode_from=decode_from,
        )

    def wire_values(self, fields: Mapping[str, Any]) -> list:
        """Struct items in wire order for ``fields`` (missing extensions zero; ``str`` chars as UTF-8).

        Raises ``TypeError`` for a missing non-extension field or an array of the wrong length.
        """
        missing = self.required - fields.keys()
        if missing:
            raise TypeError(f"{self.name}: missing field(s) {sorted(missing)}")
        out: list = []
        arrays = self.array_lengths
        chars = self.char_fields
        for name in self.wire_names:
            value = fields.get(name)
            if name in arrays:
                if value is None:
                    value = (0,) * arrays[name]
                if len(value) != arrays[name]:
                    raise TypeError(f"{self.name}.{name}: {arrays[name]} values expected, got {len(value)}")
                out.extend(value)
            elif name in chars:
                if value is None:
                    value = b""
                out.append(value.encode("utf-8") if isinstance(value, str) else bytes(value))
            else:
                out.append(0 if value is None else value)
        return out


def _tuple_getter(names: tuple[str, ...]) -> Callable[[Mapping[str, Any]], tuple]:
    getter = operator.itemgetter(*names)
    return getter if len(names) > 1 else (lambda fields: (getter(fields),))


def _flat_getter(names: tuple[str, ...], arrays: Mapping[str, int]) -> Callable[[Mapping[str, Any]], tuple]:
    """A compiled ``fields -> flattened wire values`` for one layout (generated once per message id).

    Plain Python loops over the fields cost as much as packing the frame; the generated function
    reads each field once and splices the arrays in.
    """
    reads = "; ".join(f"v{i} = fields[{n!r}]" for i, n in enumerate(names))
    bad = " or ".join(
        f"v{i} is None" + (f" or len(v{i}) != {arrays[n]}" if n in arrays else "") for i, n in enumerate(names)
    )
    items = ", ".join(f"*v{i}" if n in arrays else f"v{i}" for i, n in enumerate(names))
    source = f"def flat(fields):\n    {reads}\n    if {bad}:\n        raise KeyError\n    return ({items},)\n"
    namespace: dict[str, Any] = {}
    exec(source, namespace)  # noqa: S102 - source built from the dialect's own field names only
    return namespace["flat"]


def _field_builder(
    declared: tuple[str, ...], start: Mapping[str, int], arrays: Mapping[str, int], char_fields: frozenset[str]
) -> Callable[[tuple], dict[str, Any]]:
    """A compiled ``items -> fields dict`` for one layout: one dict display in declared order (arrays as
    list displays, chars through :func:`_text`), generated once per message id."""
    namespace: dict[str, Any] = {"_text": _text}
    exec(f"def build(items):\n    return {_fields_display(declared, start, arrays, char_fields)}\n", namespace)  # noqa: S102 - the dialect's own names
    return namespace["build"]


def _decoder(unpack_from: Callable[[bytes, int], tuple], display: str) -> Callable[[bytes, int], dict[str, Any]]:
    """A compiled ``(buffer, offset) -> fields dict``: ``unpack_from`` then the fields' dict ``display``."""
    namespace: dict[str, Any] = {"_text": _text, "unpack_from": unpack_from}
    source = f"def decode(buf, offset):\n    items = unpack_from(buf, offset)\n    return {display}\n"
    exec(source, namespace)  # noqa: S102 - source built from the dialect's own field names only
    return namespace["decode"]


def _fields_display(
    declared: tuple[str, ...], start: Mapping[str, int], arrays: Mapping[str, int], char_fields: frozenset[str]
) -> str:
    """Source of the dict display that builds a fields dict from the struct items ``items``."""
    entries = []
    for n in declared:
        i = start[n]
        if n in arrays:
            value = "[" + ", ".join(f"items[{k}]" for k in range(i, i + arrays[n])) + "]"
        elif n in char_fields:
            value = f"_text(items[{i}])"
        else:
            value = f"items[{i}]"
        entries.append(f"{n!r}: {value}")
    return "{" + ", ".join(entries) + "}"


_TABLES: dict[str, dict[int, WireLayout]] = {}


def layouts_of(dialect: ModuleType) -> dict[int, WireLayout]:
    """Layouts of every message in a pymavlink dialect module, by message id (cached per dialect)."""
    table = _TABLES.get(dialect.__name__)
    if table is None:
        table = _TABLES[dialect.__name__] = {int(i): WireLayout.from_class(c) for i, c in dialect.mavlink_map.items()}
    return table


def encode_v2(layout: WireLayout, fields: Mapping[str, Any], *, seq: int, sysid: int, compid: int) -> bytes:
    """One unsigned MAVLink 2 frame of ``fields`` (payload truncated per MAVLink 2).

    Raises ``TypeError`` (missing field, wrong array length) or ``struct.error``
    (a value of the wrong type or out of range), as pymavlink would.
    """
    values = None
    getter = layout.scalar_getter or layout.flat_getter
    if getter is not None:
        try:
            values = getter(fields)  # the common case: every field given
        except KeyError:
            pass
    if values is None:
        values = layout.wire_values(fields)
    payload = layout.pack(*values).rstrip(b"\x00") or b"\x00"
    msgid = layout.msgid
    # Header after the magic byte (len, incompat 0, compat 0, seq, sysid, compid, msgid 24-bit LE) + payload:
    # what the CRC covers, in one buffer.
    body = _HEAD_V2.pack(len(payload), seq & 0xFF, sysid & 0xFF, compid & 0xFF, msgid & 0xFFFF, msgid >> 16) + payload
    crc = _mcrf4xx(_BYTE[layout.crc_extra], _mcrf4xx(body))
    return b"\xfd" + body + _CRC_LE.pack(crc)


class WireFrame:
    """One received frame: its layout, header ids, decoded fields and exact bytes."""

    __slots__ = ("layout", "sysid", "compid", "seq", "fields", "data")

    def __init__(
        self, layout: WireLayout, sysid: int, compid: int, seq: int, fields: dict[str, Any], data: bytes
    ) -> None:
        self.layout = layout
        self.sysid = sysid
        self.compid = compid
        self.seq = seq
        self.fields = fields
        self.data = data

    @property
    def name(self) -> str:
        return self.layout.name

    # The few pymavlink ``MAVLink_message`` accessors that code handling either kind uses.
    def get_type(self) -> str:
        return self.layout.name

    def get_msgbuf(self) -> bytes:
        return self.data

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self.sysid

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self.compid

    def to_dict(self) -> dict[str, Any]:
        return {"mavpackettype": self.layout.name, **self.fields}


_HEAD_RX = struct.Struct("<7B3s")
"""A received frame's header: magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes LE, the key)."""
_ZEROS = tuple(bytes(k) for k in range(256))
"""Zero bytes that restore a truncated payload (at most 255 are missing)."""
_RX_TABLES: dict[int, tuple[Mapping[int, WireLayout], dict[bytes, tuple]]] = {}
"""Per layout table (by ``id``, the table held so that its id stays its own): what :func:`split_v2` needs of
each layout, keyed by the msgid's three wire bytes."""


def _rx_table(table: Mapping[int, WireLayout]) -> dict[bytes, tuple]:
    """``msgid bytes -> (layout, crc_extra byte, payload size, decode_from)`` for the layouts of ``table``."""
    held = _RX_TABLES.get(id(table))
    if held is not None and held[0] is table and len(held[1]) == len(table):
        return held[1]
    rx = {}
    for msgid, layout in table.items():
        decode = layout.decode_from
        if decode is None:  # a layout built by hand, without the generated decoder
            decode = _decoder_of(layout)
        rx[int(msgid).to_bytes(3, "little")] = (layout, _BYTE[layout.crc_extra], layout.size, decode)
    _RX_TABLES[id(table)] = (table, rx)
    return rx


def _decoder_of(layout: WireLayout) -> Callable[[bytes, int], dict[str, Any]]:
    size = layout.size
    unpack, to_fields = layout.unpack, layout.to_fields
    return lambda buf, offset: to_fields(unpack(buf[offset : offset + size]))


def _frame_at(data: bytes, i: int, n: int, rx: dict[bytes, tuple]) -> tuple | None:
    """The frame starting at ``data[i]`` (``n = len(data)``) if it is whole, valid, unsigned MAVLink 2
    of a known id (``rx``: :func:`_rx_table`): ``(end, layout, seq, sysid, compid, fields)``; else None.

    One header unpack, the CRC, one generated decode of the payload (read in place unless truncated).
    """
    if n - i < HEADER_LEN_V2 + CRC_LEN:
        return None  # too short
    magic, mlen, incompat, _, seq, sysid, compid, msgid = _HEAD_RX.unpack_from(data, i)
    if magic != MAGIC_V2 or incompat:
        return None  # not MAVLink 2, or signed / unknown incompatibility flags
    body_end = i + HEADER_LEN_V2 + mlen
    end = body_end + CRC_LEN
    if end > n:
        return None
    entry = rx.get(msgid)
    if entry is None:
        return None
    layout, crc_extra, size, decode = entry
    if _mcrf4xx(crc_extra, _mcrf4xx(data[i + 1 : body_end])) != data[body_end] | (data[body_end + 1] << 8):
        return None
    if mlen < size:  # truncated trailing zeros restored
        fields = decode(data[i + HEADER_LEN_V2 : body_end] + _ZEROS[size - mlen], 0)
    else:  # a newer dialect's extensions we do not know (mlen > size) are ignored, as pymavlink does
        fields = decode(data, i + HEADER_LEN_V2)
    return end, layout, seq, sysid, compid, fields


def split_v2(data: bytes, table: Mapping[int, WireLayout]) -> list[WireFrame] | None:
    """Every frame of ``data`` if it is nothing but whole, valid, unsigned MAVLink 2 frames of known ids.

    ``None`` otherwise (the caller then parses ``data`` the slow, general way).
    """
    rx = _rx_table(table)
    frames: list[WireFrame] = []
    append = frames.append
    n = len(data)
    i = 0
    while i < n:
        got = _frame_at(data, i, n, rx)
        if got is None:
            return None
        end, layout, seq, sysid, compid, fields = got
        append(WireFrame(layout, sysid, compid, seq, fields, data[i:end]))
        i = end
    return frames


def decode_one_v2(data: bytes, table: Mapping[int, WireLayout]) -> tuple[WireLayout, int, int, int, dict] | None:
    """``(layout, seq, sysid, compid, fields)`` of ``data`` if it is exactly one frame :func:`split_v2`
    would take; None otherwise (most datagrams from a ground station hold one message: no list, no
    :class:`WireFrame`)."""
    n = len(data)
    got = _frame_at(data, 0, n, _rx_table(table))
    if got is None or got[0] != n:
        return None
    return got[1:]
