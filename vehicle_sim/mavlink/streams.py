"""Telemetry stream schedule: which message is due when, in simulated time.

Intervals are simulated seconds (the vehicle's time_boot_ms advances at the
simulated rate), so a ground station measuring rates from message time
stamps sees the requested rate at any speed-up. MAV_CMD_SET_MESSAGE_INTERVAL
semantics: ``interval_us > 0`` sets the interval, ``0`` restores the
personality's default, ``-1`` disables the stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

_OWN_GRID_MAX = 5
"""Streams of up to this many grid steps per message are aligned to a grid of their own interval."""


@dataclass
class _Stream:
    interval_s: float | None
    next_due_s: float = 0.0


@dataclass
class StreamSchedule:
    """Per-message intervals and next due times (simulated seconds)."""

    defaults_hz: dict[str, float]
    _streams: dict[str, _Stream] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, hz in self.defaults_hz.items():
            self._streams[name] = _Stream(1.0 / hz if hz > 0 else None)
        self._earliest_due_s = self.next_due_s()

    def set_interval(self, name: str, interval_s: float | None, now_s: float) -> None:
        """``interval_s`` None disables; the first message follows at once."""
        self._streams[name] = _Stream(interval_s, now_s)
        self._earliest_due_s = min(self._earliest_due_s, now_s) if interval_s is not None else self.next_due_s()

    def reset_default(self, name: str, now_s: float) -> None:
        hz = self.defaults_hz.get(name, 0.0)
        self.set_interval(name, 1.0 / hz if hz > 0 else None, now_s)

    def interval_s(self, name: str) -> float | None:
        s = self._streams.get(name)
        return None if s is None else s.interval_s

    def due(self, now_s: float) -> list[str]:
        """Names due at ``now_s``; advances their next due time by whole intervals (no burst catch-up)."""
        if now_s + 1e-9 < self._earliest_due_s:  # called every tick: most ticks nothing is due
            return []
        out: list[str] = []
        earliest = math.inf  # next_due_s(), found in the same pass
        for name, s in self._streams.items():
            interval = s.interval_s
            if interval is None:
                continue
            nxt = s.next_due_s
            if now_s + 1e-9 >= nxt:
                out.append(name)
                nxt += interval
                if nxt <= now_s:  # fell behind by more than one interval: re-phase instead of bursting
                    nxt = now_s + interval
                s.next_due_s = nxt
            if nxt < earliest:
                earliest = nxt
        self._earliest_due_s = earliest
        return out

    def align(self, origin_s: float, grid_s: float) -> None:
        """Move every stream's next due time to the first ``origin_s + k * grid_s`` at or after it;
        a stream whose interval is a whole number of grid steps, up to :data:`_OWN_GRID_MAX`, to the
        first ``origin_s + k * interval``.

        Lockstep: streams whose intervals are whole windows then go out at the windows' ends, where
        the vehicle reports its time anyway (one message less per window), and a 25 Hz stream on
        20 ms windows always on the same windows. Each stream is delayed once by less than its
        grid step.
        """
        for s in self._streams.values():
            if s.interval_s is not None:
                m = s.interval_s / grid_s
                # A fast stream of a whole number of windows on its own grid: with origin_s on the same
                # instants in every run (lockstep's window grid), so are its stamps.
                step = s.interval_s if 1.0 <= round(m) <= _OWN_GRID_MAX and abs(m - round(m)) < 1e-9 else grid_s
                k = math.ceil((s.next_due_s - origin_s) / step - 1e-9)
                s.next_due_s = origin_s + max(k, 0) * step
        self._earliest_due_s = self.next_due_s()

    def next_due_s(self) -> float:
        """Earliest due time of any enabled stream (inf if none)."""
        return min((s.next_due_s for s in self._streams.values() if s.interval_s is not None), default=math.inf)
