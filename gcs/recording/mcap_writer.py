"""A small, fast MCAP writer (MCAP format version 0, https://mcap.dev/spec).

Why not ``mcap.writer.Writer``: it builds a record object per message and
writes it field by field, which caps a Python ground station at about
25,000 messages/s with JSON encoding on top (see ``bench/recorder.py``).
This writer appends a message as its packed record head and its data to the
chunk's list of pieces (joined once, when the chunk closes) and keeps per
message only its channel id and data length: a chunk's message indexes and
statistics are built when it closes, with NumPy, not per message. The file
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
from array import array
from collections.abc import Mapping, Sequence
from typing import BinaryIO

import numpy as np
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
_MESSAGE_RECORD_LEN = 9 + _MESSAGE_FIXED_LEN  # a message record's bytes besides its data
_RECORD_HEAD = struct.Struct("<BQ")
# A message index record's head (opcode, record length, channel id, byte length of its (time, offset) pairs)
# and a chunk index's (channel id, message index offset) entry, packed little-endian as NumPy records.
_INDEX_HEAD_DTYPE = np.dtype([("op", "u1"), ("length", "<u8"), ("cid", "<u2"), ("nbytes", "<u4")])
_INDEX_OFFSET_DTYPE = np.dtype([("cid", "<u2"), ("offset", "<u8")])
_SEQ_MASK = 0xFFFFFFFF


def _str(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def _map_str_str(m: Mapping[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def _int64s(values: list[int]) -> np.ndarray:
    """A list of Python ints as an int64 array (through ``array``: a tenth of ``np.array``'s cost per item)."""
    return np.frombuffer(array("q", values), dtype=np.int64)


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD_HEAD.pack(opcode, len(body)) + body


def append_messages_py(
    parts: list[bytes],
    cids: list[int],
    lens: list[int],
    channels: Mapping[int, object],
    channel_ids: Sequence[int],
    datas: Sequence[bytes],
    log_time: int,
    sequence: int,
) -> tuple[int, int]:
    """Append one Message record per ``datas[k]`` to a chunk's ``parts`` (channel ``channel_ids[k]``,
    sequence number ``sequence + 1 + k`` mod 2**32, log and publish time ``log_time`` ns), the
    channel ids to ``cids`` and the data lengths to ``lens``. Returns ``(last sequence number,
    bytes of data appended)``. Raises ValueError if the two sequences differ in length, KeyError
    (appending nothing) if a channel id is not in ``channels``.

    The reference of :func:`append_messages`, which is this function compiled
    (``_framerecords.c``) unless the package was installed without its C extension.
    """
    k = len(datas)
    if len(channel_ids) != k:
        raise ValueError(f"{len(channel_ids)} channel ids for {k} messages")
    for channel_id in channel_ids:
        if channel_id not in channels:
            raise KeyError(f"MCAP channel {channel_id} is not registered")
    pack = _MESSAGE_HEAD.pack
    total = 0
    for channel_id, data in zip(channel_ids, datas):
        sequence = (sequence + 1) & _SEQ_MASK
        n = len(data)
        parts.append(pack(OP_MESSAGE, _MESSAGE_FIXED_LEN + n, channel_id, sequence, log_time, log_time) + data)
        total += n
    cids += channel_ids
    lens += map(len, datas)
    return sequence, total


try:
    from gcs.recording._framerecords import append_messages
except ImportError:  # pragma: no cover - installed without the C extension
    append_messages = append_messages_py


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
        # The chunk's records as the pieces they were appended in (joined once, when it closes) and
        # their total length in bytes.
        self._parts: list[bytes] = []
        self._size = 0
        # Per message of the chunk, in file order: its channel id and its data's length; per run of
        # messages appended together (one offset, one log time): [offset in the chunk, count, log time]
        # flat. The message indexes are built from these when the chunk closes (_index_records).
        self._cids: list[int] = []
        self._lens: list[int] = []
        self._runs: list[int] = []
        # The chunk's first and latest log time, and whether its messages came in log-time order
        # (then the chunk's time range is known without looking at every message).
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
        self._parts.append(rec)
        self._size += len(rec)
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
        self._parts.append(rec)
        self._size += len(rec)
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """Append one message to the chunk in progress (times: ns, unsigned)."""
        self.add_messages(((channel_id, log_time, publish_time, data, sequence),))

    def add_messages(self, records) -> None:
        """Append several ``(channel_id, log_time, publish_time, data, sequence)`` messages in order.

        The chunk in progress is closed after the batch if it is full (one batch: a datagram's frames).
        Raises KeyError, and appends nothing, if a channel is not registered.
        """
        records = list(records)
        for record in records:
            if record[0] not in self._channels:
                raise KeyError(f"MCAP channel {record[0]} is not registered")
        pack = _MESSAGE_HEAD.pack
        last = self._last_time
        in_order = self._in_order
        runs = self._runs
        lens = self._lens
        parts = self._parts
        offset = self._size
        for channel_id, log_time, publish_time, data, sequence in records:
            if self._first_time is None:
                self._first_time = last = log_time
            elif log_time < last:
                in_order = False
            else:
                last = log_time
            n = len(data)
            runs += (offset, 1, log_time)
            lens.append(n)
            parts += (pack(OP_MESSAGE, _MESSAGE_FIXED_LEN + n, channel_id, sequence, log_time, publish_time), data)
            offset += _MESSAGE_RECORD_LEN + n
        self._cids += [record[0] for record in records]
        self._size = offset
        self._last_time = last
        self._in_order = in_order
        if offset >= self._chunk_size:
            self._finalize_chunk()

    def add_messages_at(self, log_time: int, sequence: int, channel_ids: list[int], datas: list[bytes]) -> int:
        """Append messages that share one log and publish time (ns): ``datas[k]`` on channel
        ``channel_ids[k]`` with sequence number ``sequence + 1 + k`` (mod 2**32). Returns the last
        sequence number given. The same records as :meth:`add_messages`, without a tuple per message
        (a datagram's frames are recorded this way). Raises KeyError, and appends nothing, if a
        channel is not registered.
        """
        if self._first_time is None:
            self._first_time = self._last_time = log_time
        elif log_time < self._last_time:
            self._in_order = False
        else:
            self._last_time = log_time
        k = len(datas)
        if k:
            start = self._size
            sequence, n_bytes = append_messages(
                self._parts, self._cids, self._lens, self._channels, channel_ids, datas, log_time, sequence
            )
            self._runs += (start, k, log_time)
            self._size = start + n_bytes + _MESSAGE_RECORD_LEN * k
        if self._size >= self._chunk_size:
            self._finalize_chunk()
        return sequence

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record (outside chunks; the chunk in progress stays open)."""
        offset = self._offset
        rec = _record(OP_METADATA, _str(name) + _map_str_str(data))
        self._write(rec)
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, struct.pack("<QQ", offset, len(rec)) + _str(name)))

    def _index_records(self) -> tuple[bytes, np.ndarray, int, int]:
        """The chunk in progress's message index records: one per channel, by channel id, each listing
        its messages' (log time, offset in the chunk) sorted by log time, ties in file order, as the
        bytes to write after the chunk; the chunk index's (channel id, offset) entries for them, the
        offsets counted from the first record; the chunk's first and last log time. Counts the
        messages into the statistics."""
        cids = _int64s(self._cids)
        m = len(cids)
        sizes = _int64s(self._lens) + _MESSAGE_RECORD_LEN
        runs = self._runs
        run_offsets = _int64s(runs[0::3])
        run_counts = _int64s(runs[1::3])
        run_times = np.frombuffer(array("Q", runs[2::3]), dtype=np.uint64)
        ends = np.cumsum(sizes)
        starts_in_runs = ends - sizes  # each message's offset if the chunk held nothing but messages
        run_first = np.cumsum(run_counts) - run_counts  # index of each run's first message
        offsets = np.repeat(run_offsets - starts_in_runs[run_first], run_counts) + starts_in_runs
        times = np.repeat(run_times, run_counts)
        order = np.lexsort((times, cids))  # by channel, then log time; stable: ties keep file order
        sorted_cids = cids[order]
        first = np.flatnonzero(np.concatenate(([True], sorted_cids[1:] != sorted_cids[:-1])))
        counts = np.diff(np.append(first, m))
        channel_ids = sorted_cids[first]
        head = np.empty(len(first), dtype=_INDEX_HEAD_DTYPE)
        head["op"] = OP_MESSAGE_INDEX
        head["length"] = 6 + 16 * counts
        head["cid"] = channel_ids
        head["nbytes"] = 16 * counts
        pairs = np.empty((m, 2), dtype="<u8")
        pairs[:, 0] = times[order]
        pairs[:, 1] = offsets[order]
        # Each channel's head goes before its first pair: its 15 bytes inserted at byte 16 * (first pair).
        block = np.insert(
            pairs.view(np.uint8).ravel(),
            np.repeat(16 * first, _INDEX_HEAD_DTYPE.itemsize),
            head.view(np.uint8).ravel(),
        )
        record_lengths = _INDEX_HEAD_DTYPE.itemsize + 16 * counts
        located = np.empty(len(first), dtype=_INDEX_OFFSET_DTYPE)
        located["cid"] = channel_ids
        located["offset"] = np.cumsum(record_lengths) - record_lengths
        channel_counts = self._channel_counts
        for cid, n in zip(channel_ids.tolist(), counts.tolist()):
            channel_counts[cid] += n
        self._message_count += m
        if self._in_order:
            start, end = self._first_time, self._last_time
        else:
            start, end = int(times.min()), int(times.max())
        return block.tobytes(), located, start, end

    def _finalize_chunk(self, even_without_messages: bool = False) -> None:
        # A chunk holding only schema/channel records waits for its first message.
        has_messages = bool(self._cids)
        if not self._parts or (not has_messages and not even_without_messages):
            return
        raw = b"".join(self._parts)
        compressed = self._zstd.compress(raw)
        if has_messages:
            index_block, located, start, end = self._index_records()
        else:
            index_block, located, start, end = b"", np.empty(0, dtype=_INDEX_OFFSET_DTYPE), 0, 0
        body = (
            struct.pack("<QQQI", start, end, len(raw), _crc32(raw)) + _str("zstd") + struct.pack("<Q", len(compressed))
        )
        chunk_offset = self._offset
        head = _RECORD_HEAD.pack(OP_CHUNK, len(body) + len(compressed))
        self._write(head + body)
        self._write(compressed)
        chunk_length = self._offset - chunk_offset
        index_start = self._offset
        if index_block:
            self._write(index_block)
        located["offset"] += index_start
        offsets_blob = located.tobytes()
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
        if has_messages:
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
