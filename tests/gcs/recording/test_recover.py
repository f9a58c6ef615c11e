import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from clikit.errors import UserError
from gcs.recording.recover import recover_mcap
from tests.gcs.recording.crash_writer import BATCH

REPO = Path(__file__).resolve().parents[3]


def _count(path, topic=None):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return sum(1 for _ in reader.iter_messages(topics=[topic] if topic else None))


def test_complete_file_recovers_unchanged(synth_log, tmp_path):
    out = tmp_path / "r.mcap"
    res = recover_mcap(synth_log.path, out)
    assert res.was_complete and res.bytes_dropped == 0
    assert res.messages == _count(synth_log.path) == _count(out)


def test_truncated_file_keeps_every_complete_chunk(synth_log, tmp_path):
    data = Path(synth_log.path).read_bytes()
    with open(synth_log.path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    # Cut in the middle of the third chunk: the first two (and their messages) survive.
    third = chunks[2]
    cut = third.chunk_start_offset + third.chunk_length // 2
    src = tmp_path / "cut.mcap"
    src.write_bytes(data[:cut])
    out = tmp_path / "cut.recovered.mcap"
    res = recover_mcap(src, out)
    with open(synth_log.path, "rb") as f:
        first_two = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)][:2]
    expected = sum(isinstance(r, Message) for c in first_two for r in breakup_chunk(c, validate_crc=True))
    assert not res.was_complete and res.stop_reason == "truncated record"
    assert res.chunks == 2
    assert res.bytes_dropped == len(data[:cut]) - chunks[2].chunk_start_offset
    assert _count(out) == res.messages == expected > 0


def test_not_mcap_is_a_user_error(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world")
    with pytest.raises(UserError, match="not an MCAP file"):
        recover_mcap(p, tmp_path / "y.mcap")
    with pytest.raises(UserError, match="no such file"):
        recover_mcap(tmp_path / "missing.mcap", tmp_path / "y.mcap")


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_sigkilled_writer_loses_at_most_one_second(tmp_path):
    rate_hz = 1000.0
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.gcs.recording.crash_writer", str(path), str(rate_hz), "30"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 5.0
        for _ in range(100_000):  # ~500 lines expected before the deadline
            line = proc.stdout.readline()
            if not line or time.monotonic() > deadline:
                break
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        rest = proc.stdout.read().split()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    written = int(rest[-1]) if rest else int(line)
    assert written >= 1000  # it ran for a few seconds
    out = tmp_path / "killed.recovered.mcap"
    res = recover_mcap(path, out)
    assert not res.was_complete
    with open(out, "rb") as f:
        boots = [
            json.loads(m.data)["time_boot_ms"]
            for _s, _c, m in make_reader(f, validate_crcs=True).iter_messages(topics=["/mavlink/1/rx/ATTITUDE"])
        ]
    # A prefix of what was written, missing at most one second of messages
    # (the writer may have recorded up to one more batch than it printed).
    assert boots == list(range(len(boots)))
    assert written + BATCH - len(boots) <= rate_hz * 1.0
    assert len(boots) <= written + BATCH
