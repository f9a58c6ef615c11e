"""Injected clocks for the ground station (CONTRIBUTING.md, "Time": never ``time.time()`` for intervals).

All ground-station timing — setpoint rate, heartbeat period, command
timeouts, heartbeat-loss detection — is expressed in *mission seconds* and
read from a :class:`Clock`. With ``speedup = S`` one wall second is ``S``
mission seconds, so a ground station and ``vehicle-sim --speedup S``
processes started together agree on elapsed time: both pace on the same
monotonic wall clock scaled by ``S``. A simulator may not reach the speedup
it was asked for (CPU); :class:`SimulationClock` then slows down with the
slowest vehicle, using the simulated timestamps (``time_boot_ms``) the
vehicles put in their messages, so mission-time timeouts still mean
simulated seconds.

Waits with a timeout (``asyncio.wait_for``) convert mission seconds to wall
seconds at the nominal speedup (:meth:`Clock.wall_s`); when the simulation
runs slower than nominal such a wait ends early in simulated time, which
callers handle by retrying (commands) or re-checking the clock (phases).
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import heapq
import itertools
import math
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

    def observe(self, source: object, source_time_s: float) -> None:
        """A vehicle reports its own (simulated) time; clocks that follow the simulation use it."""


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

    def observe(self, source: object, source_time_s: float) -> None:
        """Ignored: this clock follows the wall clock only."""


#: A source whose time steps back by more than this has rebooted (smaller steps are
#: message types stamped at slightly different instants).
_REBOOT_BACKSTEP_S = 5.0
#: In lockstep, the wall seconds the simulators ``gcs run`` starts wait for a setpoint before they fly
#: on without it (``vehicle-sim run --lockstep-timeout``). Waiting costs wall time only (the simulation
#: is held meanwhile), so it is long enough that a loaded machine's stall of the ground station (a few
#: tenths of a second were seen) does not let the vehicles run on and change the flight; a ground
#: station that died is still given up on within seconds.
LOCKSTEP_RELEASE_WALL_S = 2.0
#: In lockstep, wall seconds a vehicle must be silent before the clock goes on without it: below
#: :data:`LOCKSTEP_RELEASE_WALL_S`, so a dead vehicle is left out before the others give up waiting
#: and fly on without setpoints, and above a stall of a loaded machine, so a live one is not.
LOCKSTEP_STALE_WALL_S = 1.5

#: A time within this of the awaited one counts as reached (sums of setpoint periods and of
#: millisecond stamps differ in the last bits; in lockstep both sides would wait for the other).
_REACHED_EPS_S = 1e-6

_TIMED_OUT = object()
"""The result of a :meth:`SimulationClock.sleep_until` future its timer resolved (a report's is None)."""


def _time_out(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(_TIMED_OUT)


def _waiter_time(waiter: tuple) -> float:
    return waiter[0]


#: Mission seconds for which SimulationClock.now_s reuses its scan over the vehicles.
_CACHE_WALL_S = 0.002


class LogTimeNs:
    """Log time stamps on the simulated time line, ns since the Unix epoch (call it for one).

    Until ``clock`` follows a vehicle (the simulators are still starting) it is the wall clock;
    from then on the wall instant of that moment plus the mission seconds since. A flight at 20x
    therefore spans in its log the simulated seconds it flew, and plays in Foxglove at the speed it
    flew (at 1x, the two agree). Monotonic as long as ``clock`` is.
    """

    def __init__(self, clock: SimulationClock, wall_ns=time.time_ns) -> None:
        self.clock = clock
        self._wall_ns = wall_ns
        self._anchor: tuple[int, float] | None = None

    def __call__(self) -> int:
        anchor = self._anchor
        if anchor is None:
            if not self.clock.following:
                return self._wall_ns()
            anchor = self._anchor = (self._wall_ns(), self.clock.now_s())
        return anchor[0] + int(round((self.clock.now_s() - anchor[1]) * 1e9))


class SimulationClock(ScaledClock):
    """Mission time that follows the simulated vehicles' own time.

    A simulator asked for ``--speedup S`` runs *at most* S times faster
    than real time: on a loaded machine it runs slower, and a ground station
    pacing on ``wall * S`` alone would then time out on vehicles that are
    merely slow. This clock advances like :class:`ScaledClock` but never
    more than ``lead_s`` ahead of the slowest vehicle that is still
    reporting: sessions feed it each vehicle's message timestamps
    (``time_boot_ms``, simulated time) through :meth:`observe`.

    A source stops holding the clock back when it is both silent for
    ``stale_wall_s`` wall seconds and more than ``stale_s`` mission seconds
    behind the newest source: a dead vehicle is then still declared lost on
    time, while a ground station that was itself starved of CPU (every
    source silent, none behind the others) does not see its vehicles jump
    into the past. If every source is silent for ``fallback_wall_s``, the
    clock runs on the wall clock again (all vehicles gone). ``now_s`` is
    monotonic. With real vehicles (speedup 1) it is the wall clock.

    While the clock waits for a vehicle that just fell silent (a blacked-out
    link) no setpoint goes to the others, so the wait must stay well below the
    autopilots' setpoint-loss timeouts (PX4 ``COM_OF_LOSS_T`` 1 s): ``stale_s``
    defaults to 0.4 mission s and ``stale_wall_s`` to the same in wall time
    (``stale_s / speedup``). A wait of a second would put the other vehicles
    of a formation into their failsafe whenever one link drops.

    In lockstep (``lead_s == 0``) the other vehicles wait for their setpoints while the clock
    waits, so the wait costs them wall time, not simulated time: ``stale_wall_s`` defaults to at
    least :data:`LOCKSTEP_STALE_WALL_S` then. Sources first heard at different instants get
    offsets up to about half a second apart, so a healthy vehicle can sit more than ``stale_s``
    behind the newest; with ``stale_s / speedup`` (16 ms at 25x) any ground-station stall longer
    than that would silence it long enough to be left out at the first report after the stall (its
    own report still queued behind the others'): the clock would jump by the offset difference and
    skip a few hundred simulated ms of setpoints, and the tracking errors would grow with the
    gaps.
    """

    def __init__(
        self,
        speedup: float = 1.0,
        *,
        lead_s: float = 0.1,
        stale_s: float = 0.4,
        stale_wall_s: float | None = None,
        fallback_wall_s: float = 20.0,
        poll_wall_s: float | None = None,
    ) -> None:
        super().__init__(speedup)
        self.lead_s = lead_s
        self.stale_s = stale_s
        if stale_wall_s is None:
            stale_wall_s = stale_s / self.speedup
            if lead_s == 0.0:
                stale_wall_s = max(stale_wall_s, LOCKSTEP_STALE_WALL_S)
        self.stale_wall_s = stale_wall_s
        self.fallback_wall_s = fallback_wall_s
        self.poll_wall_s = 0.002 if poll_wall_s is None else poll_wall_s
        # In mission time: at 20x a 2 ms wall cache would be 40 mission ms stale.
        self._cache_wall_s = _CACHE_WALL_S / max(1.0, self.speedup)
        # source -> [offset to mission time s, latest source time s, wall time of that sample s]
        self._sources: dict[object, list[float]] = {}
        # What now_s needs of the sources without visiting each (see _held_s): the newest source's
        # mission time, the newest sample's wall time, and two heaps of (key, tie-break, mission time,
        # sample wall time, source), one entry per sample (an entry whose sample is no longer its
        # source's is dropped when it reaches the top). By mission time: the sources whose bound has
        # reached lead_s; by mission time minus sample wall time x speedup: those still extrapolated.
        self._newest_s = -math.inf
        self._newest_wall = -math.inf
        self._by_time: list[tuple] = []
        self._by_extrapolated: list[tuple] = []
        self._tie = itertools.count()
        self._last_s = 0.0
        # sleep_until callers waiting for the vehicles to report a time: (mission time, future).
        self._waiters: list[tuple[float, asyncio.Future]] = []
        # now_s() is called for every received message: its O(n) scan is reused for
        # _CACHE_WALL_S of mission time (see now_s).
        self._cached_wall = -math.inf

    @property
    def following(self) -> bool:
        """Whether any vehicle has reported its time yet (before, the clock is the scaled wall clock)."""
        return bool(self._sources)

    def observe(self, source: object, source_time_s: float) -> None:
        """Source ``source`` (a vehicle) reports that its simulated time is ``source_time_s``."""
        sources = self._sources
        entry = sources.get(source)
        old_at = -math.inf
        if entry is None:
            self._cached_wall = -math.inf  # a new source may hold the clock back: recompute on the next now_s
        else:
            old_at = entry[0] + entry[1]
        if entry is None or source_time_s < entry[1] - _REBOOT_BACKSTEP_S:  # new, or rebooted: align to now
            entry = sources[source] = [self.now_s() - source_time_s, source_time_s, time.monotonic()]
        elif time.monotonic() - entry[2] > self.stale_wall_s and self._left_behind(entry[0] + source_time_s):
            # Back after a silence during which the clock went on without it (a link that came
            # back): align it to now, or it would hold the clock still until it caught up (never).
            entry = sources[source] = [self._last_s - source_time_s, source_time_s, time.monotonic()]
        else:  # stamps of different message types may be slightly out of order: keep the newest
            if source_time_s > entry[1]:
                entry[1] = source_time_s
            entry[2] = time.monotonic()
        at = entry[0] + entry[1]
        seen_wall = entry[2]
        if seen_wall > self._newest_wall:
            self._newest_wall = seen_wall
        if at < old_at and old_at >= self._newest_s:  # the newest source moved back (re-aligned): find the next
            self._rebuild()
        else:
            if at > self._newest_s:
                self._newest_s = at
            tie = next(self._tie)
            heapq.heappush(self._by_time, (at, tie, at, seen_wall, source))
            if self.lead_s > 0.0:  # in lockstep every bound is the source's mission time: one heap
                heapq.heappush(self._by_extrapolated, (at - seen_wall * self.speedup, tie, at, seen_wall, source))
            if len(self._by_time) > 4 * len(sources) + 64:  # superseded samples: drop them all at once
                self._rebuild()
        if self._waiters:
            if at + self.lead_s + _REACHED_EPS_S >= self._waiters[0][0]:  # may have brought the clock there
                self._wake_waiters()

    def _rebuild(self) -> None:
        """The newest source and both heaps from every source's latest sample (O(n); rare: see observe)."""
        speedup = self.speedup
        by_time, by_extrapolated = [], []
        newest_s = newest_wall = -math.inf
        for source, (offset, source_s, seen_wall) in self._sources.items():
            at = offset + source_s
            newest_s = max(newest_s, at)
            newest_wall = max(newest_wall, seen_wall)
            tie = next(self._tie)
            by_time.append((at, tie, at, seen_wall, source))
            if self.lead_s > 0.0:
                by_extrapolated.append((at - seen_wall * speedup, tie, at, seen_wall, source))
        heapq.heapify(by_time)
        heapq.heapify(by_extrapolated)
        self._by_time, self._by_extrapolated = by_time, by_extrapolated
        self._newest_s, self._newest_wall = newest_s, newest_wall

    def _left_behind(self, at_s: float) -> bool:
        """A silent source whose time is ``at_s`` (mission s) is one :meth:`now_s` goes on without.

        The same test as there: more than ``stale_s`` behind the newest source (or behind the
        clock). A source that was left out and reports again is re-aligned to the clock; re-aligned
        only when behind the clock, one that lags the newest by more than ``stale_s`` (sources
        first heard at different instants get offsets that differ by up to a stream period) but
        not the clock would hold the clock still whenever it reports and let it jump whenever it
        is silent for ``stale_wall_s``: in lockstep at 20x, where a 20 ms ground-station stall
        silences every vehicle, the setpoints would stall every few periods and the run crawl at
        a fraction of its speed-up.
        """
        if at_s < self._last_s - self.stale_s:
            return True
        return self._newest_s - at_s > self.stale_s

    def _wake_waiters(self) -> None:
        """Resolve the sleepers whose time the vehicles' reports have now reached (fresh scan)."""
        self._cached_wall = -math.inf
        now = self.now_s()
        keep = []
        for target_s, fut in self._waiters:
            if target_s <= now + _REACHED_EPS_S:
                if not fut.done():
                    fut.set_result(None)
            else:
                keep.append((target_s, fut))
        self._waiters = keep  # kept sorted by target (sleep_until inserts in order)

    def now_s(self) -> float:
        """Mission seconds: the scaled wall clock, held back to the slowest live vehicle (monotonic).

        The bound is the least, over the live sources, of ``mission time + min(age x speedup, lead_s)``
        (a source is live unless silent for ``stale_wall_s`` and more than ``stale_s`` behind the
        newest). Kept in two heaps (:meth:`_held_s`), it costs O(log n) per report instead of a
        visit of every vehicle per reading. The value is still reused for :data:`_CACHE_WALL_S`
        mission seconds (unless a new vehicle reports): a reused value is at most that stale, and
        the clock is monotonic either way.
        """
        wall = time.monotonic()
        if wall - self._cached_wall < self._cache_wall_s:
            return self._last_s
        self._cached_wall = wall
        t = (wall - self._wall_zero_s) * self.speedup
        if self._sources:
            newest_s, newest_wall = self._newest_s, self._newest_wall
            if wall - newest_wall > self.fallback_wall_s:
                t = min(t, newest_s + (wall - newest_wall - self.fallback_wall_s) * self.speedup)
            else:
                held = self._held_s(wall, newest_s)
                # Lockstep (lead 0): the vehicles' time alone; they pace themselves, and a wall-clock
                # bound would make this loop tick at its own phase while they wait for it.
                t = held if self.lead_s == 0.0 and held < math.inf else min(t, held)
        self._last_s = max(self._last_s, t)
        return self._last_s

    def _held_s(self, wall: float, newest_s: float) -> float:
        """The least bound ``at + min((wall - seen) x speedup, lead_s)`` over the live sources (inf if none).

        A source's bound is the smaller of ``at + lead_s`` and ``at - seen x speedup + wall x speedup``:
        the least bound is the bound of the source with the least ``at`` or of the one with the least
        ``at - seen x speedup``, the tops of the two heaps once superseded samples and sources left
        out (silent and behind: they stay out until they report, as the wall time and the newest
        source only move on) are dropped. Each is evaluated as a scan over the sources would. In
        lockstep (``lead_s == 0``) a bound is the mission time itself and the first heap is enough.
        """
        sources = self._sources
        speedup, lead_s = self.speedup, self.lead_s
        stale_wall_s, stale_s = self.stale_wall_s, self.stale_s
        held = math.inf
        for heap in (self._by_time, self._by_extrapolated):
            while heap:
                _, _, at, seen_wall, source = heap[0]
                entry = sources.get(source)
                if entry is None or entry[2] != seen_wall or entry[0] + entry[1] != at:
                    heapq.heappop(heap)  # superseded by a later sample of its source
                    continue
                age_wall = wall - seen_wall
                if age_wall > stale_wall_s and newest_s - at > stale_s:
                    heapq.heappop(heap)  # silent and left behind: a dead vehicle
                    continue
                lead = age_wall * speedup
                at += lead if lead < lead_s else lead_s
                if at < held:
                    held = at
                break
        return held

    async def sleep(self, mission_s: float) -> None:
        await self.sleep_until(self.now_s() + mission_s)

    async def sleep_until(self, mission_t_s: float) -> None:
        """Sleep until ``now_s() >= mission_t_s``.

        The first wait is exact on the wall clock (a 50 Hz setpoint loop at 20x sleeps 1 ms). If the
        vehicles lag and the time is not reached then, the sleeper is woken by the report that
        brings the clock there (:meth:`observe`), re-checking at least every ``poll_wall_s``. With
        ``lead_s == 0`` (lockstep: the vehicles wait for this ground station, and only their
        reports move the clock) there is no wall-clock wait at all: polling would cost simulated
        time on both sides.
        """
        remaining = mission_t_s - self.now_s()
        if remaining <= _REACHED_EPS_S:
            return
        if self.lead_s > 0.0 or not self._sources:
            await asyncio.sleep(remaining / self.speedup)
        # else (lockstep: lead 0): only a vehicle's report can advance the clock; wait for it at once.
        loop = asyncio.get_running_loop()
        while True:
            self._cached_wall = -math.inf  # a fresh scan: the last report may have been the one awaited
            if (remaining := mission_t_s - self.now_s()) <= _REACHED_EPS_S:
                return
            fut = loop.create_future()
            entry = (mission_t_s, fut)
            bisect.insort(self._waiters, entry, key=_waiter_time)
            # A timer and the future itself rather than asyncio.wait(timeout=...), which wraps the
            # future in more futures and callbacks: the setpoint loop sleeps here every period.
            timer = loop.call_later(max(self.poll_wall_s, remaining / self.speedup), _time_out, fut)
            try:
                await fut
            finally:
                timer.cancel()
                if fut.cancelled() or fut.result() is _TIMED_OUT:  # not woken by a report: still listed
                    with contextlib.suppress(ValueError):
                        self._waiters.remove(entry)
