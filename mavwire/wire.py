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
    if not arrays and not char_fields:  # scalars only: one generated dict display in declared order
        entries = ", ".join(f"{n!r}: items[{start[n]}]" for n in declared)
        namespace: dict[str, Any] = {}
        exec(f"def build(items):\n    return {{{entries}}}\n", namespace)  # noqa: S102 - the dialect's own names
        return namespace["build"]
    plan = tuple((n, start[n], arrays.get(n, 0), n in char_fields) for n in declared)

    def build(items: tuple) -> dict[str, Any]:
        out = {}
        for name, i, length, is_char in plan:
            if length:
                out[name] = list(items[i : i + length])
            elif is_char:
                out[name] = _text(items[i])
            else:
                out[name] = items[i]
        return out

    return build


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


def split_v2(data: bytes, table: Mapping[int, WireLayout]) -> list[WireFrame] | None:
    """Every frame of ``data`` if it is nothing but whole, valid, unsigned MAVLink 2 frames of known ids.

    ``None`` otherwise (the caller then parses ``data`` the slow, general way).
    """
    frames: list[WireFrame] = []
    n = len(data)
    i = 0
    while i < n:
        if n - i < HEADER_LEN_V2 + CRC_LEN or data[i] != MAGIC_V2 or data[i + 2]:
            return None  # not MAVLink 2, too short, or signed / unknown incompatibility flags
        mlen = data[i + 1]
        end = i + HEADER_LEN_V2 + mlen + CRC_LEN
        if end > n:
            return None
        layout = table.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        if layout is None:
            return None
        body_end = end - CRC_LEN
        crc = _mcrf4xx(_BYTE[layout.crc_extra], _mcrf4xx(data[i + 1 : body_end]))
        if crc != data[body_end] | (data[body_end + 1] << 8):
            return None
        payload = data[i + HEADER_LEN_V2 : body_end]
        size = layout.size
        if mlen < size:
            payload += bytes(size - mlen)
        elif mlen > size:  # a newer dialect's extensions we do not know: ignored, as pymavlink does
            payload = payload[:size]
        frames.append(
            WireFrame(
                layout, data[i + 5], data[i + 6], data[i + 4], layout.to_fields(layout.unpack(payload)), data[i:end]
            )
        )
        i = end
    return frames
