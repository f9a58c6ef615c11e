"""SimulationClock's incremental bound against the plain scan over every source it replaces."""

from __future__ import annotations

import math
import random

import pytest

import gcs.clock as clock_module
from gcs.clock import SimulationClock


def _scan_s(clock: SimulationClock, wall: float) -> float:
    """The unclamped bound of a fresh reading at ``wall``: one visit of every source (SPEC of now_s)."""
    t = (wall - clock._wall_zero_s) * clock.speedup
    entries = list(clock._sources.values())
    if not entries:
        return t
    newest_s = max(offset + source_s for offset, source_s, _ in entries)
    newest_wall = max(seen for _, _, seen in entries)
    if wall - newest_wall > clock.fallback_wall_s:
        return min(t, newest_s + (wall - newest_wall - clock.fallback_wall_s) * clock.speedup)
    held = math.inf
    for offset, source_s, seen_wall in entries:
        age_wall, at = wall - seen_wall, offset + source_s
        if age_wall > clock.stale_wall_s and newest_s - at > clock.stale_s:
            continue
        held = min(held, at + min(age_wall * clock.speedup, clock.lead_s))
    return held if clock.lead_s == 0.0 and held < math.inf else min(t, held)


@pytest.mark.parametrize("seed", range(40))
def test_the_clock_reads_what_a_scan_of_every_source_gives(monkeypatch, seed):
    """Random reports (late, silent, dead, rebooted and re-aligned sources, lockstep or free-running):
    every fresh reading is the monotonic maximum of the scan's bound."""
    rng = random.Random(seed)
    wall = [1000.0]
    monkeypatch.setattr(clock_module.time, "monotonic", lambda: wall[0])
    speedup = rng.choice([1.0, 5.0, 20.0])
    clock = SimulationClock(
        speedup, lead_s=rng.choice([0.0, 0.05, 0.1]), stale_wall_s=rng.choice([None, 0.02, 1.0]), fallback_wall_s=2.0
    )
    n = rng.randint(1, 12)
    times = [rng.uniform(0.0, 5.0) for _ in range(n)]
    rates = [rng.choice([0.0, 0.5, 1.0, 1.5]) for _ in range(n)]
    last = -math.inf
    for _ in range(300):
        if rng.random() < 0.6:
            i = rng.randrange(n)
            times[i] += rates[i] * rng.uniform(0.0, 0.05) * speedup if rng.random() > 0.02 else -10.0
            clock.observe(i, times[i])
        else:
            wall[0] += rng.choice([0.0, 0.001, 0.01, 0.05, 0.3, 3.0])
        clock._cached_wall = -math.inf
        expected = max(last, clock._last_s, _scan_s(clock, wall[0]))
        last = clock.now_s()
        assert last == pytest.approx(expected, abs=1e-9)
