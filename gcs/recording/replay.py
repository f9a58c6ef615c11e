"""Re-send recorded MAVLink traffic (``gcs replay``).

The frames of ``/mavlink/raw`` are sent again, byte for byte, with their
recorded spacing divided by ``rate``, so QGroundControl or MAVProxy
listening on the link shows the flight again. By default only the vehicle
traffic (``rx``, what the ground station received) is replayed.

:func:`replay_frames` is the scheduler, independent of sockets and clocks:
it takes a ``send`` callable, a monotonic clock and a ``wait`` callable
(returns True to stop early), so it runs in tests without real time.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from clikit.errors import UserError
from gcs.link.messages import Direction
from gcs.recording.logread import RawFrame, iter_raw_frames


@dataclass(frozen=True)
class ReplayResult:
    frames: int
    """Frames sent."""
    stopped: bool
    """True if ``wait`` asked to stop before the end."""
    log_span_s: float
    """Recorded time between the first and last frame sent."""


def replay_frames(
    frames: Iterable[RawFrame],
    send: Callable[[bytes], None],
    *,
    rate: float = 1.0,
    monotonic_s: Callable[[], float] = time.monotonic,
    wait: Callable[[float], bool] | None = None,
) -> ReplayResult:
    """Send ``frames`` in order, frame ``k`` at ``start + (t_k - t_0) / rate``.

    ``rate``: playback speed (1.0 real time, 10 ten times faster; ``0`` or
    ``inf``: as fast as possible). ``wait(dt_s)`` sleeps up to ``dt_s`` and
    returns True to stop early; default: a wait on a private
    :class:`threading.Event`, which never stops. Blocking.
    """
    if rate < 0 or math.isnan(rate):
        raise ValueError(f"replay rate must be >= 0, got {rate}")
    if wait is None:
        event = threading.Event()
        wait = event.wait
    paced = 0 < rate < math.inf
    start_s = monotonic_s()
    t0_ns = None
    last_ns = None
    n = 0
    for frame in frames:
        if t0_ns is None:
            t0_ns = frame.log_time_ns
        if paced:
            due_s = start_s + (frame.log_time_ns - t0_ns) * 1e-9 / rate
            delay = due_s - monotonic_s()
            if delay > 0 and wait(delay):
                return ReplayResult(n, True, _span(t0_ns, last_ns))
        send(frame.frame)
        last_ns = frame.log_time_ns
        n += 1
    return ReplayResult(n, False, _span(t0_ns, last_ns))


def _span(t0_ns, last_ns) -> float:
    return 0.0 if t0_ns is None or last_ns is None else (last_ns - t0_ns) * 1e-9


def replay_log(
    path: str | Path,
    url: str,
    *,
    rate: float = 1.0,
    direction: Direction | None = Direction.RX,
    stop: threading.Event | None = None,
) -> ReplayResult:
    """Replay a flight log's frames to a pymavlink connection URL (``udpout:``, ``tcp:``, serial).

    Raises UserError if the URL cannot be opened. Set ``stop`` to end early.
    """
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(url, source_system=255, autoreconnect=False)
    except Exception as exc:  # pymavlink raises bare OSError/ValueError/SerialException variants
        raise UserError(f"cannot open link {url!r}: {exc}") from exc
    stop = stop or threading.Event()
    try:
        return replay_frames(iter_raw_frames(path, direction), conn.write, rate=rate, wait=stop.wait)
    finally:
        conn.close()
