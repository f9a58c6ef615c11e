"""Injected clocks for the ground station (STYLE: never ``time.time()`` for intervals).

All ground-station timing — setpoint rate, heartbeat period, command
timeouts, heartbeat-loss detection — is expressed in *mission seconds* and
read from a :class:`Clock`. With ``speedup = S`` one wall second is ``S``
mission seconds, so a ground station and ``vehicle-sim --speedup S``
processes started together agree on elapsed time: both pace on the same
monotonic wall clock scaled by ``S``. The vehicles timestamp their messages in
their own simulated time; the ground station never compares its clock with
those stamps, only intervals on its own clock.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol


class Clock(Protocol):
    """Time source in mission seconds."""

    speedup: float

    def now_s(self) -> float:
        """Mission seconds on a monotonic scale (arbitrary zero)."""

    def wall_s(self, mission_s: float) -> float:
        """Wall seconds that ``mission_s`` mission seconds take (for asyncio timeouts)."""

    async def sleep(self, mission_s: float) -> None:
        """Sleep ``mission_s`` mission seconds (cancellable)."""


class ScaledClock:
    """Monotonic wall clock scaled by ``speedup`` (1.0: real time).

    ``now_s()`` starts near zero when the clock is created.
    """

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0.0:
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        self.speedup = float(speedup)
        self._wall_zero_s = time.monotonic()

    def now_s(self) -> float:
        return (time.monotonic() - self._wall_zero_s) * self.speedup

    def wall_s(self, mission_s: float) -> float:
        return max(0.0, mission_s) / self.speedup

    async def sleep(self, mission_s: float) -> None:
        await asyncio.sleep(self.wall_s(mission_s))

    async def sleep_until(self, mission_t_s: float) -> None:
        """Sleep until ``now_s() >= mission_t_s`` (returns at once if already past)."""
        await asyncio.sleep(self.wall_s(mission_t_s - self.now_s()))
