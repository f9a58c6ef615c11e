"""Flight recording (SPEC §8): MCAP logs for Foxglove, recovery, reports, tlog export and replay.

Edge package of the ground station: it writes and reads files and handles
pymavlink message objects; the report's numerical core
(:mod:`gcs.recording.report`) works on plain numpy arrays.
"""

from gcs.link.messages import Direction
from gcs.recording.recorder import FlightRecorder, LinkCounts, RecorderCounts

__all__ = ["Direction", "FlightRecorder", "LinkCounts", "RecorderCounts"]
