"""Export ``/mavlink/raw`` to a telemetry log (``.tlog``).

A tlog is what MAVProxy, MAVExplorer, Mission Planner and pymavlink's
``mavlink_connection(path)`` read: for every frame, its time as an 8-byte
big-endian count of microseconds since the Unix epoch, then the frame's
bytes, repeated. Both directions are exported, in log-time order.
"""

from __future__ import annotations

import struct
from pathlib import Path

from gcs.link.messages import Direction
from gcs.recording.logread import iter_raw_frames

_STAMP = struct.Struct(">Q")


def export_tlog(mcap_path: str | Path, tlog_path: str | Path, direction: Direction | None = None) -> int:
    """Write the tlog; returns the number of frames written."""
    n = 0
    with open(tlog_path, "wb") as out:
        for frame in iter_raw_frames(mcap_path, direction):
            out.write(_STAMP.pack(frame.log_time_ns // 1000))
            out.write(frame.frame)
            n += 1
    return n
