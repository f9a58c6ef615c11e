"""Reading flight logs back (the other half of :mod:`gcs.recording.recorder`)."""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from clikit.errors import UserError
from gcs.link.messages import Direction
from gcs.recording.recorder import COUNTERS_METADATA_NAME, RAW_TOPIC


@dataclass(frozen=True)
class RawFrame:
    """One MAVLink frame from ``/mavlink/raw``."""

    log_time_ns: int
    direction: Direction
    vehicle_sysid: int
    frame: bytes


def open_reader(path: str | Path):
    """An indexed MCAP reader with CRC validation; UserError if the file is unusable."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such file")
    stream = open(path, "rb")  # noqa: SIM115 - owned by the caller via reader.stream
    try:
        reader = make_reader(stream, validate_crcs=True)
        if reader.get_summary() is None:
            raise UserError(f"{path}: MCAP file has no summary (unfinished?); run `gcs recover {path}` first")
    except (McapError, ValueError) as exc:
        stream.close()
        raise UserError(
            f"{path}: not a readable MCAP file ({exc}); if the recording was interrupted, run `gcs recover {path}`"
        ) from exc
    except UserError:
        stream.close()
        raise
    return stream, reader


def iter_json(path: str | Path, topics: list[str] | None = None) -> Iterator[tuple[str, int, dict]]:
    """``(topic, log_time_ns, decoded JSON)`` for JSON channels, in log-time order."""
    stream, reader = open_reader(path)
    with stream:
        for _schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            if channel.message_encoding == "json":
                yield channel.topic, message.log_time, json.loads(message.data)


def iter_raw_frames(path: str | Path, direction: Direction | None = None) -> Iterator[RawFrame]:
    """The ``/mavlink/raw`` frames in log-time order (optionally one direction only)."""
    for _topic, t, rec in iter_json(path, [RAW_TOPIC]):
        d = Direction(rec["direction"])
        if direction is None or d is direction:
            yield RawFrame(t, d, int(rec["vehicle"]), base64.b64decode(rec["data_base64"]))


def read_counters(path: str | Path) -> dict[str, int]:
    """The recorder's ``formation_sitl.counters`` metadata (empty for a recovered crash log)."""
    stream, reader = open_reader(path)
    with stream:
        return counters_of(reader)


def counters_of(reader) -> dict[str, int]:
    """:func:`read_counters` from a reader :func:`open_reader` gave."""
    out: dict[str, int] = {}
    for meta in reader.iter_metadata():
        if meta.name == COUNTERS_METADATA_NAME:
            out.update({k: int(v) for k, v in meta.metadata.items()})
    return out


def scan_messages(path: str | Path, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """``(channel_id, log_time_ns, data)`` of the given channels, in file order (fast path).

    Reads the chunks listed in the summary's chunk indexes directly, checks
    each chunk's CRC and skips the reference reader's per-message objects
    and time ordering (about ten times faster). Callers that need log-time
    order sort what they collect. Raises UserError on a corrupt chunk.
    """
    stream, reader = open_reader(path)
    with stream:
        yield from scan_open(stream, reader.get_summary(), channel_ids, path)


def scan_open(stream, summary, channel_ids: set[int], path: str | Path) -> Iterator[tuple[int, int, bytes]]:
    """:func:`scan_messages` over a log already open (``stream`` and its reader's ``summary``, from
    :func:`open_reader`); ``path`` names it in errors.

    A chunk whose message indexes are in the file is read through them: the wanted messages'
    offsets, put in file order, and only those records (the others are never visited). A chunk
    without them (a recovered log) or whose index does not match its records is walked record by
    record. Both give the same messages in the same order.
    """
    import zstandard

    from gcs.recording.mcap_writer import OP_CHUNK
    from gcs.recording.recover import _chunk_records

    decompressor = zstandard.ZstdDecompressor()
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        wanted = [(cid, off) for cid, off in ci.message_index_offsets.items() if cid in channel_ids]
        if not wanted:
            continue
        stream.seek(ci.chunk_start_offset)
        record = stream.read(ci.chunk_length)
        if len(record) != ci.chunk_length or record[0] != OP_CHUNK:
            raise UserError(f"{path}: chunk at offset {ci.chunk_start_offset} is missing or damaged")
        try:
            raw = memoryview(_chunk_records(memoryview(record)[9:], decompressor))
        except (ValueError, zstandard.ZstdError) as exc:
            raise UserError(f"{path}: chunk at offset {ci.chunk_start_offset}: {exc}") from exc
        found = _indexed(stream, ci, wanted, raw)
        if found is None:
            yield from _walk(raw, channel_ids)
        else:
            yield from found


_MESSAGE_HEAD = struct.Struct("<BQHIQ")  # opcode, record length, channel id, sequence, log time
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, byte length of the pairs
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_FIELDS = struct.Struct("<HIQ")  # channel id, sequence, log time (after the record head)


def _walk(raw: memoryview, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """Every wanted message of a chunk's records, visiting each record."""
    from gcs.recording.mcap_writer import OP_MESSAGE

    unpack_head, unpack_msg = _RECORD_HEAD.unpack_from, _MESSAGE_FIELDS.unpack_from
    pos, end = 0, len(raw)
    while pos + 9 <= end:
        op, n = unpack_head(raw, pos)
        if op == OP_MESSAGE:
            cid, _seq, log_time = unpack_msg(raw, pos + 9)
            if cid in channel_ids:
                yield cid, log_time, bytes(raw[pos + 9 + 22 : pos + 9 + n])
        pos += 9 + n


def _indexed(stream, ci, wanted: list[tuple[int, int]], raw: memoryview) -> list[tuple[int, int, bytes]] | None:
    """The wanted messages of a chunk through its message indexes, in file order; None when the
    index is missing or does not match the records (the caller walks the chunk instead)."""
    from gcs.recording.mcap_writer import OP_MESSAGE, OP_MESSAGE_INDEX

    if ci.message_index_length <= 0:
        return None
    base = min(ci.message_index_offsets.values())
    stream.seek(base)
    block = stream.read(ci.message_index_length)
    located: list[tuple[int, int]] = []  # (offset in the chunk's records, channel id)
    try:
        for cid, off in wanted:
            op, _n, index_cid, nbytes = _INDEX_HEAD.unpack_from(block, off - base)
            if op != OP_MESSAGE_INDEX or index_cid != cid:
                return None
            pairs = struct.unpack_from(f"<{nbytes // 8}Q", block, off - base + _INDEX_HEAD.size)  # (time, offset)...
            located.extend((at, cid) for at in pairs[1::2])
    except struct.error:
        return None
    located.sort()  # file order (one record per offset)
    out = []
    unpack = _MESSAGE_HEAD.unpack_from
    end = len(raw)
    try:
        for pos, cid in located:
            op, n, record_cid, _seq, log_time = unpack(raw, pos)
            if op != OP_MESSAGE or record_cid != cid or pos + 9 + n > end:
                return None
            out.append((cid, log_time, bytes(raw[pos + 31 : pos + 9 + n])))
    except struct.error:
        return None
    return out
