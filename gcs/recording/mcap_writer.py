"""A small, fast MCAP writer (MCAP format version 0, https://mcap.dev/spec).

Why not ``mcap.writer.Writer``: it builds a record object per message and
writes it field by field, which caps a Python ground station at about
25,000 messages/s with JSON encoding on top (see ``bench/recorder.py``).
This writer packs a message in one ``struct.pack`` into the chunk buffer and
builds message indexes and statistics per chunk, not per message. The file
it produces is an ordinary MCAP file: zstd-compressed chunks with CRCs,
message indexes after each chunk, a data-end record with the data-section
CRC, and a summary (schemas, channels, statistics, chunk indexes, metadata
indexes, summary offsets) with its CRC in the footer. The test suite reads
its output with the reference ``mcap`` reader and ``validate_crcs=True``.

Chunk boundaries are explicit: :meth:`McapWriter.flush` closes the chunk
in progress, writes it with its message indexes and flushes the file object
(no ``fsync``: the data is safe from a killed process, not from a power
cut). A chunk is also closed when it exceeds ``chunk_size`` bytes.

Schemas and channels are written into the chunk in progress (before any
message that uses them) and repeated in the summary.

Not thread-safe: the caller serialises calls.
"""

from __future__ import annotations

import struct
import sys
from array import array
from collections.abc import Mapping
from typing import BinaryIO

import zstandard
from fastcrc import crc32 as _fastcrc32

#: CRC-32 as zlib's (ISO-HDLC), SIMD: 0.02 ms per MiB against 0.5 ms for zlib.crc32 here. The writer
#: sums every byte twice (a chunk's uncompressed CRC, and the file's data-end CRC).
_crc32 = _fastcrc32.iso_hdlc

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

# opcode u8, record length u64, channel_id u16, sequence u32, log_time u64, publish_time u64
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED_LEN = 2 + 4 + 8 + 8
_RECORD_HEAD = struct.Struct("<BQ")


def _str(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def _map_str_str(m: Mapping[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def _first(pair: tuple) -> int:
    return pair[0]


def _u64_le(values: list[int]) -> bytes:
    """Little-endian uint64s (MCAP's byte order) in one C call."""
    out = array("Q", values)
    if sys.byteorder != "little":
        out.byteswap()
    return out.tobytes()


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD_HEAD.pack(opcode, len(body)) + body


class McapWriter:
    """Writes an MCAP file to a binary stream opened for writing (positioned at 0).

    Same call shape as ``mcap.writer.Writer``: :meth:`start`,
    :meth:`register_schema`, :meth:`register_channel`, :meth:`add_message`,
    :meth:`add_metadata`, :meth:`flush`, :meth:`finish`.
    """

    def __init__(self, stream: BinaryIO, *, chunk_size: int = 1 << 20, compression_level: int = 1):
        """``compression_level``: zstd level; 1 compresses a flight log's JSON chunks faster than zstd's
        default 3 at about the same ratio, and compression runs on the ground station's receive path."""
        self._stream = stream
        self._chunk_size = int(chunk_size)
        self._zstd = zstandard.ZstdCompressor(level=compression_level)
        self._offset = 0
        self._crc = 0
        self._schemas: dict[int, bytes] = {}  # id -> full record
        self._channels: dict[int, bytes] = {}
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._chunk_count = 0
        self._finished = False
        self._reset_chunk()

    # ------------------------------------------------------------ low level
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._crc = _crc32(data, self._crc)
        self._offset += len(data)

    def _reset_chunk(self) -> None:
        self._buf = bytearray()
        self._index: dict[int, list[int]] = {}  # channel -> [log_time, offset, log_time, offset, ...]
        # The chunk's first and latest log time, and whether its messages came in log-time order
        # (then every channel's index is already sorted, and the chunk's time range is known).
        self._first_time: int | None = None
        self._last_time = 0
        self._in_order = True

    # ------------------------------------------------------------------ API
    def start(self, profile: str = "", library: str = "formation-sitl") -> None:
        """Write the magic and the header record."""
        self._write(MAGIC)
        self._write(_record(OP_HEADER, _str(profile) + _str(library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema; returns its id (1, 2, ...)."""
        sid = len(self._schemas) + 1
        rec = _record(
            OP_SCHEMA, struct.pack("<H", sid) + _str(name) + _str(encoding) + struct.pack("<I", len(data)) + bytes(data)
        )
        self._schemas[sid] = rec
        self._buf += rec
        return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str] | None = None
    ) -> int:
        """Add a channel; returns its id (1, 2, ...)."""
        cid = len(self._channels) + 1
        rec = _record(
            OP_CHANNEL,
            struct.pack("<HH", cid, schema_id) + _str(topic) + _str(message_encoding) + _map_str_str(metadata or {}),
        )
        self._channels[cid] = rec
        self._channel_counts[cid] = 0
        self._buf += rec
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """Append one message to the chunk in progress (times: ns, unsigned)."""
        self.add_messages(((channel_id, log_time, publish_time, data, sequence),))

    def add_messages(self, records) -> None:
        """Append several ``(channel_id, log_time, publish_time, data, sequence)`` messages in order.

        The chunk in progress is closed after the batch if it is full (one batch: a datagram's frames).
        """
        buf = self._buf
        index = self._index
        pack = _MESSAGE_HEAD.pack
        last = self._last_time
        in_order = self._in_order
        for channel_id, log_time, publish_time, data, sequence in records:
            idx = index.get(channel_id)
            if idx is None:
                if channel_id not in self._channels:
                    raise KeyError(f"MCAP channel {channel_id} is not registered")
                idx = index[channel_id] = []
            if self._first_time is None:
                self._first_time = last = log_time
            elif log_time < last:
                in_order = False
            else:
                last = log_time
            idx += (log_time, len(buf))
            buf += pack(OP_MESSAGE, _MESSAGE_FIXED_LEN + len(data), channel_id, sequence, log_time, publish_time)
            buf += data
        self._last_time = last
        self._in_order = in_order
        if len(buf) >= self._chunk_size:
            self._finalize_chunk()

    def add_messages_at(self, log_time: int, sequence: int, channel_ids, datas) -> int:
        """Append messages that share one log and publish time (ns): ``datas[k]`` on channel
        ``channel_ids[k]`` with sequence number ``sequence + 1 + k`` (mod 2**32). Returns the last
        sequence number given. The same records as :meth:`add_messages`, without a tuple per message
        (a datagram's frames are recorded this way).
        """
        buf = self._buf
        index = self._index
        pack = _MESSAGE_HEAD.pack
        if self._first_time is None:
            self._first_time = self._last_time = log_time
        elif log_time < self._last_time:
            self._in_order = False
        else:
            self._last_time = log_time
        for channel_id, data in zip(channel_ids, datas):
            sequence = (sequence + 1) & 0xFFFFFFFF
            idx = index.get(channel_id)
            if idx is None:
                if channel_id not in self._channels:
                    raise KeyError(f"MCAP channel {channel_id} is not registered")
                idx = index[channel_id] = []
            idx += (log_time, len(buf))
            buf += pack(OP_MESSAGE, _MESSAGE_FIXED_LEN + len(data), channel_id, sequence, log_time, log_time)
            buf += data
        if len(buf) >= self._chunk_size:
            self._finalize_chunk()
        return sequence

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record (outside chunks; the chunk in progress stays open)."""
        offset = self._offset
        rec = _record(OP_METADATA, _str(name) + _map_str_str(data))
        self._write(rec)
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, struct.pack("<QQ", offset, len(rec)) + _str(name)))

    def _finalize_chunk(self, even_without_messages: bool = False) -> None:
        # A chunk holding only schema/channel records waits for its first message.
        if not self._buf or (not self._index and not even_without_messages):
            return
        raw = bytes(self._buf)
        compressed = self._zstd.compress(raw)
        # Per channel: (offset, log time) pairs sorted by log time, and the chunk's time range.
        indexes = []
        start = end = None
        if self._in_order:  # every channel's pairs are in log-time order already
            index = self._index
            indexes = [(cid, index[cid]) for cid in sorted(index)]
            if indexes:
                start, end = self._first_time, self._last_time
        else:
            for cid in sorted(self._index):
                pairs = self._index[cid]
                times = pairs[0::2]
                ordered = sorted(times)
                if ordered != times:  # out-of-order log times: the index is sorted (stable)
                    order = sorted(zip(times, pairs[1::2]), key=_first)
                    pairs = [v for pair in order for v in pair]
                indexes.append((cid, pairs))
                start = ordered[0] if start is None or ordered[0] < start else start
                end = ordered[-1] if end is None or ordered[-1] > end else end
        start = 0 if start is None else start
        end = 0 if end is None else end
        body = (
            struct.pack("<QQQI", start, end, len(raw), _crc32(raw)) + _str("zstd") + struct.pack("<Q", len(compressed))
        )
        chunk_offset = self._offset
        head = _RECORD_HEAD.pack(OP_CHUNK, len(body) + len(compressed))
        self._write(head + body)
        self._write(compressed)
        chunk_length = self._offset - chunk_offset
        index_offsets = []
        index_start = self._offset
        parts = []
        pos = index_start
        for cid, pairs in indexes:
            n = len(pairs)
            rec = _record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, 8 * n) + _u64_le(pairs))
            index_offsets.append(struct.pack("<HQ", cid, pos))
            parts.append(rec)
            pos += len(rec)
            self._channel_counts[cid] += n // 2
            self._message_count += n // 2
        if parts:
            self._write(b"".join(parts))
        offsets_blob = b"".join(index_offsets)
        self._chunk_indexes.append(
            _record(
                OP_CHUNK_INDEX,
                struct.pack("<QQQQ", start, end, chunk_offset, chunk_length)
                + struct.pack("<I", len(offsets_blob))
                + offsets_blob
                + struct.pack("<Q", self._offset - index_start)
                + _str("zstd")
                + struct.pack("<QQ", len(compressed), len(raw)),
            )
        )
        if self._index:
            self._start_time = start if self._start_time is None else min(self._start_time, start)
            self._end_time = max(self._end_time, end)
        self._chunk_count += 1
        self._reset_chunk()

    def flush(self) -> None:
        """Close the chunk in progress (if any), write it and flush the stream."""
        self._finalize_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """Close the last chunk and write data end, summary and footer. Idempotent."""
        if self._finished:
            return
        self._finalize_chunk(even_without_messages=True)
        self._write(_record(OP_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._offset
        self._crc = 0  # from here on: the summary CRC
        groups = []

        def group(opcode: int, records: list[bytes]) -> None:
            if records:
                start = self._offset
                self._write(b"".join(records))
                groups.append(struct.pack("<BQQ", opcode, start, self._offset - start))

        counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(self._channel_counts.items()))
        stats = _record(
            OP_STATISTICS,
            struct.pack(
                "<QHIIIIQQ",
                self._message_count,
                len(self._schemas),
                len(self._channels),
                0,
                len(self._metadata_indexes),
                self._chunk_count,
                self._start_time or 0,
                self._end_time,
            )
            + struct.pack("<I", len(counts))
            + counts,
        )
        group(OP_SCHEMA, list(self._schemas.values()))
        group(OP_CHANNEL, list(self._channels.values()))
        group(OP_STATISTICS, [stats])
        group(OP_CHUNK_INDEX, self._chunk_indexes)
        group(OP_METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = self._offset
        for g in groups:
            self._write(_record(OP_SUMMARY_OFFSET, g))
        footer_head = _RECORD_HEAD.pack(OP_FOOTER, 20) + struct.pack("<QQ", summary_start, summary_offset_start)
        crc = _crc32(footer_head, self._crc)
        self._stream.write(footer_head + struct.pack("<I", crc) + MAGIC)
        self._stream.flush()
        self._finished = True
