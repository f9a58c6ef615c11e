"""Recover an unfinished MCAP file (SPEC §8).

A ground station killed mid-flight leaves a file with complete chunks, then
perhaps a partly written chunk, and no data-end record, summary or footer.
:func:`recover_mcap` scans the records from the start, keeps every
complete record whose CRC checks (schemas, channels and messages inside
valid chunks, and records outside chunks), stops at the first truncated or
corrupt record, and writes all it kept into a new, complete, indexed file.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import zstandard

from clikit.errors import UserError
from gcs.recording.mcap_writer import (
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    McapWriter,
    _crc32,
)


@dataclass(frozen=True)
class RecoveryResult:
    """What :func:`recover_mcap` kept and dropped."""

    messages: int
    """Messages written to the recovered file."""
    chunks: int
    """Complete chunks read."""
    schemas: int
    channels: int
    metadata: int
    was_complete: bool
    """The input already had its data-end record (it was not truncated)."""
    bytes_dropped: int
    """Bytes at the end of the input that were not a complete, valid record."""
    stop_reason: str
    """Why the scan stopped (``"data end"``, ``"end of file"``, ``"truncated record"``, ...)."""


def _u16(b, o):
    return struct.unpack_from("<H", b, o)[0]


def _u32(b, o):
    return struct.unpack_from("<I", b, o)[0]


def _u64(b, o):
    return struct.unpack_from("<Q", b, o)[0]


def _string(b, o):
    n = _u32(b, o)
    return bytes(b[o + 4 : o + 4 + n]).decode("utf-8"), o + 4 + n


def _map(b, o):
    n = _u32(b, o)
    end = o + 4 + n
    o += 4
    out = {}
    while o < end:
        k, o = _string(b, o)
        v, o = _string(b, o)
        out[k] = v
    return out, end


class _Rewriter:
    def __init__(self, writer: McapWriter):
        self.w = writer
        self.schema_ids: dict[int, int] = {0: 0}
        self.channel_ids: dict[int, int] = {}
        self.messages = self.schemas = self.channels = self.metadata = 0

    def record(self, opcode: int, body: memoryview) -> None:
        if opcode == OP_SCHEMA:
            sid = _u16(body, 0)
            name, o = _string(body, 2)
            encoding, o = _string(body, o)
            n = _u32(body, o)
            if sid not in self.schema_ids:
                self.schema_ids[sid] = self.w.register_schema(name, encoding, bytes(body[o + 4 : o + 4 + n]))
                self.schemas += 1
        elif opcode == OP_CHANNEL:
            cid, sid = _u16(body, 0), _u16(body, 2)
            topic, o = _string(body, 4)
            encoding, o = _string(body, o)
            meta, o = _map(body, o)
            if cid not in self.channel_ids:
                self.channel_ids[cid] = self.w.register_channel(topic, encoding, self.schema_ids.get(sid, 0), meta)
                self.channels += 1
        elif opcode == OP_MESSAGE:
            cid, seq, log_time, pub_time = struct.unpack_from("<HIQQ", body, 0)
            new = self.channel_ids.get(cid)
            if new is not None:  # a message before its channel is malformed: dropped
                self.w.add_message(new, log_time, bytes(body[22:]), pub_time, seq)
                self.messages += 1
        elif opcode == OP_METADATA:
            name, o = _string(body, 0)
            meta, _ = _map(body, o)
            self.w.add_metadata(name, meta)
            self.metadata += 1
        # Indexes, statistics, attachments and summary records are rebuilt or dropped.


def _chunk_records(body: memoryview, decompressor: zstandard.ZstdDecompressor) -> bytes:
    """The uncompressed records of a chunk; raises ValueError if it is corrupt."""
    uncompressed_size = _u64(body, 16)
    crc = _u32(body, 24)
    compression, o = _string(body, 28)
    n = _u64(body, o)
    data = bytes(body[o + 8 : o + 8 + n])
    if len(data) != n:
        raise ValueError("chunk shorter than its length")
    if compression == "zstd":
        raw = decompressor.decompress(data, max_output_size=uncompressed_size)
    elif compression == "":
        raw = data
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(raw) != uncompressed_size:
        raise ValueError("chunk size mismatch")
    if crc != 0 and _crc32(raw) != crc:
        raise ValueError("chunk CRC mismatch")
    return raw


def recover_mcap(src: str | Path, dst: str | Path) -> RecoveryResult:
    """Rewrite ``src`` (possibly unfinished) as a complete, indexed MCAP file ``dst``.

    Raises :class:`clikit.errors.UserError` if ``src`` is missing or not MCAP,
    or if ``dst`` is the same file.
    """
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise UserError(f"{src}: no such file")
    if src.resolve() == dst.resolve():
        raise UserError(f"{dst}: the recovered file must not overwrite its source")
    data = memoryview(src.read_bytes())
    if bytes(data[:8]) != MAGIC:
        raise UserError(f"{src}: not an MCAP file (bad magic)")
    decompressor = zstandard.ZstdDecompressor()
    with open(dst, "wb") as out:
        writer = McapWriter(out)
        writer.start(library="formation-sitl gcs recover")
        rw = _Rewriter(writer)
        pos, chunks, complete, reason = 8, 0, False, "end of file"
        while True:
            if pos == len(data):
                break
            if pos + 9 > len(data):
                reason = "truncated record"
                break
            opcode, length = data[pos], _u64(data, pos + 1)
            if pos + 9 + length > len(data):
                reason = "truncated record"
                break
            body = data[pos + 9 : pos + 9 + length]
            if opcode in (OP_DATA_END, OP_FOOTER):
                complete, reason = True, "data end"
                pos += 9 + length
                break
            if opcode == OP_CHUNK:
                try:
                    raw = memoryview(_chunk_records(body, decompressor))
                except (ValueError, zstandard.ZstdError, struct.error) as exc:
                    reason = f"corrupt chunk ({exc})"
                    break
                inner = 0
                while inner + 9 <= len(raw):
                    op, n = raw[inner], _u64(raw, inner + 1)
                    rw.record(op, raw[inner + 9 : inner + 9 + n])
                    inner += 9 + n
                chunks += 1
            else:
                try:
                    rw.record(opcode, body)
                except (struct.error, UnicodeDecodeError) as exc:
                    reason = f"corrupt record ({exc})"
                    break
            pos += 9 + length
        writer.finish()
    dropped = 0 if complete else len(data) - pos
    return RecoveryResult(
        messages=rw.messages,
        chunks=chunks,
        schemas=rw.schemas,
        channels=rw.channels,
        metadata=rw.metadata,
        was_complete=complete,
        bytes_dropped=dropped,
        stop_reason=reason,
    )
