"""Many MAVLink 2 frames packed from arrays of numbers in one compiled pass.

A simulator's fast telemetry streams and a ground station's setpoint stream are a handful of
message types sent for every vehicle at tens of hertz; encoding them one by one from field dicts
(:func:`mavwire.wire.encode_v2`) is much of either side's per-vehicle work. :class:`FrameKind`
describes one message type as a pymavlink dialect lays it out (wire order, item types,
``crc_extra``); :func:`pack_frames_kernel` writes any number of unsigned frames of such kinds from
rows of float64 values into one buffer, byte for byte what :func:`~mavwire.wire.encode_v2` writes
for the same numbers: payload in wire order
(floats as IEEE single or double, integers little-endian), trailing zero bytes dropped (MAVLink 2
truncation, at least one kept), header ``0xFD len 0 0 seq sysid compid msgid[3]``, CRC-16/MCRF4XX
over header and payload, then ``crc_extra``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numba import njit

MAX_FRAME_BYTES = 12 + 255
"""Longest unsigned MAVLink 2 frame: 10 header bytes, 255 of payload, 2 of CRC."""
_F32, _F64 = -4, -8
"""Item codes of floats; an integer item's code is its size in bytes (1, 2, 4, 8)."""
_CODES = {"f": _F32, "d": _F64, "b": 1, "B": 1, "h": 2, "H": 2, "i": 4, "I": 4, "q": 8, "Q": 8}


@dataclass(frozen=True)
class FrameKind:
    """One message type as :func:`pack_frames_kernel` packs it.

    ``columns`` name the value rows' columns, ``(field, element)`` (element 0 for a scalar
    field); a wire item no column names is sent as zero (e.g. an extension not set).
    """

    name: str
    msgid: int
    crc_extra: int
    codes: np.ndarray
    """(items,) int64 per wire item: its size in bytes (integers) or -4 / -8 (floats)."""
    columns: np.ndarray
    """(items,) int64 per wire item: the value column it comes from, -1 for zero."""

    @classmethod
    def from_class(cls, msg_cls: type, columns: tuple[tuple[str, int], ...]) -> FrameKind:
        """From a pymavlink dialect's generated message class."""
        return cls.of(
            str(msg_cls.msgname),
            int(msg_cls.id),
            int(msg_cls.crc_extra),
            msg_cls.unpacker.format,
            tuple(msg_cls.ordered_fieldnames),
            columns,
        )

    @classmethod
    def of(
        cls,
        name: str,
        msgid: int,
        crc_extra: int,
        struct_format: str,
        wire_names: tuple[str, ...],
        columns: tuple[tuple[str, int], ...],
    ) -> FrameKind:
        """From the dialect's layout: the payload's ``struct_format`` (little-endian, one item per
        scalar field, ``<count><type>`` per array field, in wire order) and field names."""
        items = re.findall(r"(\d*)([a-zA-Z?])", struct_format.lstrip("<"))
        if len(items) != len(wire_names):
            raise ValueError(f"{name}: {struct_format!r} does not match fields {wire_names}")
        index = {col: k for k, col in enumerate(columns)}
        codes, cols = [], []
        for field, (count, kind) in zip(wire_names, items):
            if kind not in _CODES:
                raise ValueError(f"{name}.{field}: item type {kind!r} cannot be packed from numbers")
            for element in range(int(count or 1)):
                codes.append(_CODES[kind])
                cols.append(index.pop((field, element), -1))
        if index:
            raise ValueError(f"{name}: no such field(s) {sorted(index)}")
        return cls(name, int(msgid), int(crc_extra), np.array(codes, np.int64), np.array(cols, np.int64))


def kind_tables(kinds: list[FrameKind]) -> tuple[np.ndarray, ...]:
    """The arrays :func:`pack_frames_kernel` takes for ``kinds`` (indexed by position in the list):
    codes (K, items), columns (K, items), item counts, msgids, crc_extras."""
    width = max(len(k.codes) for k in kinds)
    codes = np.zeros((len(kinds), width), np.int64)
    columns = np.full((len(kinds), width), -1, np.int64)
    for j, k in enumerate(kinds):
        codes[j, : len(k.codes)] = k.codes
        columns[j, : len(k.columns)] = k.columns
    return (
        codes,
        columns,
        np.array([len(k.codes) for k in kinds], np.int64),
        np.array([k.msgid for k in kinds], np.int64),
        np.array([k.crc_extra for k in kinds], np.int64),
    )


@njit(cache=True)
def _crc_accumulate(byte: int, crc: int) -> int:
    """One byte into a CRC-16/MCRF4XX (MAVLink's X.25 accumulate)."""
    tmp = (byte ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@njit(cache=True)
def pack_frames_kernel(values, kind, seq, sysid, compid, codes, columns, items, msgid, crc_extra, out, frame_end):
    """Frame ``f`` of kind ``kind[f]`` (into the :func:`kind_tables` arrays) from ``values[f]``, with
    header ids ``seq[f]``, ``sysid[f]``, ``compid[f]``, written one after the other into ``out``
    (uint8, at least ``len(kind) * MAX_FRAME_BYTES``); ``frame_end[f]`` is the offset just past frame
    ``f``. Integers are the values truncated toward zero, floats rounded to the item's precision."""
    f32 = np.empty(1, np.float32)
    f32_bytes = f32.view(np.uint8)
    f64 = np.empty(1, np.float64)
    f64_bytes = f64.view(np.uint8)
    pos = 0
    for f in range(kind.shape[0]):
        k = kind[f]
        p = pos + 10
        n = 0
        for w in range(items[k]):
            c = columns[k, w]
            v = values[f, c] if c >= 0 else 0.0
            code = codes[k, w]
            if code == _F32:
                f32[0] = v
                for b in range(4):
                    out[p + n + b] = f32_bytes[b]
                n += 4
            elif code == _F64:
                f64[0] = v
                for b in range(8):
                    out[p + n + b] = f64_bytes[b]
                n += 8
            else:
                iv = np.int64(v)
                for b in range(code):
                    out[p + n + b] = (iv >> (8 * b)) & 0xFF
                n += code
        while n > 1 and out[p + n - 1] == 0:  # MAVLink 2 truncation: trailing zeros are not sent
            n -= 1
        m = msgid[k]
        out[pos] = 0xFD
        out[pos + 1] = n
        out[pos + 2] = 0
        out[pos + 3] = 0
        out[pos + 4] = seq[f] & 0xFF
        out[pos + 5] = sysid[f] & 0xFF
        out[pos + 6] = compid[f] & 0xFF
        out[pos + 7] = m & 0xFF
        out[pos + 8] = (m >> 8) & 0xFF
        out[pos + 9] = (m >> 16) & 0xFF
        crc = 0xFFFF
        for b in range(pos + 1, p + n):
            crc = _crc_accumulate(out[b], crc)
        crc = _crc_accumulate(crc_extra[k], crc)
        out[p + n] = crc & 0xFF
        out[p + n + 1] = crc >> 8
        pos = p + n + 2
        frame_end[f] = pos
