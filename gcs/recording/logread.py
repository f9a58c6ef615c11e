"""Reading flight logs back (the other half of :mod:`gcs.recording.recorder`)."""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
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
    for ci, wanted, raw in _wanted_chunks(stream, summary, channel_ids, path):
        found = _indexed(stream, ci, wanted, raw)
        if found is None:
            yield from _walk(raw, channel_ids)
        else:
            yield from found


def scan_batches(
    stream, summary, ranks: Mapping[int, int], path: str | Path
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, list]]:
    """The messages :func:`scan_open` gives for the channels in ``ranks``, a chunk at a time, grouped.

    Per chunk (in file order) with a wanted message: ``(channel ids, log times ns, offsets, datas)``,
    the messages ordered by their channel's rank (``ranks[channel id]``, smaller first), then by
    file order. Channels of one rank are therefore interleaved in file order, as :func:`scan_open`
    gives them; ``offsets`` (the message records' positions in the chunk) tell the file order
    across ranks. The datas are bytes-like (slices or views of the chunk's records).

    A chunk's message indexes and its records' heads are read and checked with NumPy, for all its
    wanted messages at once; a chunk whose index is missing or does not match its records is
    walked record by record, as :func:`scan_open` does. Both give the same batches.
    """
    if not ranks:
        return
    rank_of = np.zeros(max(ranks) + 1, dtype=np.int64)  # by channel id
    rank_of[list(ranks)] = list(ranks.values())
    for ci, wanted, raw in _wanted_chunks(stream, summary, set(ranks), path):
        found = _indexed_batch(stream, ci, wanted, raw)
        if found is None:
            found = _walked_batch(raw, ranks.keys())
        cids, times, offsets, datas = found
        if not len(cids):
            continue
        order = np.lexsort((offsets, rank_of[cids]))
        yield cids[order], times[order], offsets[order], [datas[i] for i in order.tolist()]


def _wanted_chunks(stream, summary, channel_ids: set[int], path: str | Path):
    """``(chunk index, [(channel id, message index offset)], the chunk's records)`` of every chunk with a
    wanted channel, in file order; UserError on a corrupt chunk."""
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
        yield ci, wanted, raw


_MESSAGE_HEAD = struct.Struct("<BQHIQ")  # opcode, record length, channel id, sequence, log time
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, byte length of the pairs
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_FIELDS = struct.Struct("<HIQ")  # channel id, sequence, log time (after the record head)


def _message_records(raw: memoryview, channel_ids) -> Iterator[tuple[int, int, int, int]]:
    """``(channel id, log time, record offset, record length)`` of every wanted message record of a
    chunk's records, visiting each record."""
    from gcs.recording.mcap_writer import OP_MESSAGE

    unpack_head, unpack_msg = _RECORD_HEAD.unpack_from, _MESSAGE_FIELDS.unpack_from
    pos, end = 0, len(raw)
    while pos + 9 <= end:
        op, n = unpack_head(raw, pos)
        if op == OP_MESSAGE:
            cid, _seq, log_time = unpack_msg(raw, pos + 9)
            if cid in channel_ids:
                yield cid, log_time, pos, n
        pos += 9 + n


def _walk(raw: memoryview, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """Every wanted message of a chunk's records, visiting each record."""
    for cid, log_time, pos, n in _message_records(raw, channel_ids):
        yield cid, log_time, bytes(raw[pos + _MESSAGE_DATA_AT : pos + 9 + n])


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


# A message record's head as NumPy reads it (what _MESSAGE_HEAD unpacks): opcode, record length, channel
# id, sequence, log time; the message's data starts after it and the publish time.
_MESSAGE_HEAD_DTYPE = np.dtype([("op", "u1"), ("length", "<u8"), ("cid", "<u2"), ("seq", "<u4"), ("log_time", "<u8")])
_MESSAGE_DATA_AT = 31
_INDEX_HEAD_DTYPE = np.dtype([("op", "u1"), ("length", "<u8"), ("cid", "<u2"), ("nbytes", "<u4")])  # _INDEX_HEAD


def _indexed_batch(stream, ci, wanted: list[tuple[int, int]], raw: memoryview):
    """The wanted messages of a chunk through its message indexes, in one NumPy pass for all of them:
    ``(channel ids, log times, offsets, datas)``; None when the index is missing or does not match the
    records (what :func:`_indexed` refuses)."""
    from gcs.recording.mcap_writer import OP_MESSAGE, OP_MESSAGE_INDEX

    if ci.message_index_length <= 0:
        return None
    base = min(ci.message_index_offsets.values())
    stream.seek(base)
    block = np.frombuffer(stream.read(ci.message_index_length), dtype=np.uint8)
    at = np.array([off - base for _, off in wanted], dtype=np.int64)
    if len(block) < _INDEX_HEAD.size or np.any(at < 0) or np.any(at > len(block) - _INDEX_HEAD.size):
        return None
    heads = block[at[:, None] + np.arange(_INDEX_HEAD.size)].view(_INDEX_HEAD_DTYPE).ravel()
    n_values = (heads["nbytes"] // 8).astype(np.int64)  # the (time, offset) values each index lists
    if (
        np.any(heads["op"] != OP_MESSAGE_INDEX)
        or np.any(heads["cid"] != np.array([cid for cid, _ in wanted]))
        or np.any(at + _INDEX_HEAD.size + 8 * n_values > len(block))
    ):
        return None
    counts = n_values // 2
    total = int(counts.sum())
    # Byte position of every listed message's offset: index head + 16 per pair + 8 (after its time).
    first = np.cumsum(counts) - counts
    where = np.repeat(at + _INDEX_HEAD.size + 8 - 16 * first, counts) + 16 * np.arange(total)
    offsets = block[where[:, None] + np.arange(8)].view("<u8").ravel()
    cids = np.repeat(heads["cid"].astype(np.int64), counts)
    end = len(raw)
    if total and int(offsets.max()) + _MESSAGE_HEAD_DTYPE.itemsize > end:
        return None
    offsets = offsets.astype(np.int64)
    records = np.frombuffer(raw, dtype=np.uint8)
    msg = records[offsets[:, None] + np.arange(_MESSAGE_HEAD_DTYPE.itemsize)].view(_MESSAGE_HEAD_DTYPE).ravel()
    lengths = msg["length"]
    if (
        np.any(msg["op"] != OP_MESSAGE)
        or np.any(msg["cid"] != cids)
        or np.any(lengths > (end - 9 - offsets).astype(np.uint64))
    ):
        return None
    stops = (offsets + 9 + lengths.astype(np.int64)).tolist()
    # Slices of bytes cost half of a memoryview's: the records themselves when the view is all of them.
    chunk = raw.obj if type(raw.obj) is bytes and raw.nbytes == len(raw.obj) else bytes(raw)
    datas = [chunk[a + _MESSAGE_DATA_AT : b] for a, b in zip(offsets.tolist(), stops)]
    return cids, msg["log_time"], offsets, datas


def _walked_batch(raw: memoryview, channel_ids):
    """:func:`_indexed_batch`'s answer from a walk over every record (a chunk without usable indexes)."""
    cids, times, offsets, datas = [], [], [], []
    for cid, log_time, pos, n in _message_records(raw, channel_ids):
        cids.append(cid)
        times.append(log_time)
        offsets.append(pos)
        datas.append(raw[pos + _MESSAGE_DATA_AT : pos + 9 + n])
    return (
        np.array(cids, dtype=np.int64),
        np.array(times, dtype=np.uint64),
        np.array(offsets, dtype=np.int64),
        datas,
    )
