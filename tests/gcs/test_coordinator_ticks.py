"""The setpoint loop's coordinator stepping: exactly one step per tick once the motion began (issue 8)."""

from __future__ import annotations

import random

from gcs.flight import coordinator_steps_due

PERIOD_S = 1.0 / 50.0
CLIMB_S = 5.0


def _ticks(start_s: float, t0_tick: int, steps_due, n: int = 1500) -> list[int]:
    """Steps per tick as the setpoint loop takes them: ``next_s`` a float sum of periods from
    ``start_s`` (the vehicles' clock at the loop's start), the formation starting at a tick."""
    next_s, t0_s, coordinator_t_s, out = start_s, None, 0.0, []
    for k in range(n):
        next_s += PERIOD_S
        if k == t0_tick:
            t0_s = next_s  # lockstep: the formation starts at a vehicle time stamp, on the tick grid
        if t0_s is None:
            continue
        steps = steps_due(coordinator_t_s, (next_s - t0_s) - CLIMB_S, PERIOD_S)
        coordinator_t_s += steps * PERIOD_S
        out.append(steps)
    return out


def _exact(coordinator_t_s: float, horizontal_t_s: float, period_s: float) -> int:
    """The comparison the loop made before: exact, float against float."""
    n = 0
    while n < 25 and coordinator_t_s + period_s <= horizontal_t_s:
        coordinator_t_s += period_s
        n += 1
    return n


def test_one_step_per_tick_whatever_the_clock_offset():
    rng = random.Random(8)
    cases = [(rng.uniform(5.0, 60.0), rng.randint(50, 400)) for _ in range(200)]
    climb_ticks = round(CLIMB_S / PERIOD_S)
    for start_s, t0_tick in cases:
        steps = _ticks(start_s, t0_tick, coordinator_steps_due)
        assert set(steps[:climb_ticks - 1]) == {0}, (start_s, t0_tick)  # climbing: no horizontal motion
        assert set(steps[climb_ticks + 1:]) == {1}, (start_s, t0_tick)  # then one step every tick
    # The same ticks compared exactly stutter (0 then 2 steps) in most of these runs.
    stutters = sum(1 for start_s, t0_tick in cases
                   if set(_ticks(start_s, t0_tick, _exact)[climb_ticks + 1:]) != {1})
    assert stutters > 50


def test_a_stalled_loop_catches_up_at_most_max_steps():
    assert coordinator_steps_due(0.0, 10 * PERIOD_S, PERIOD_S) == 10
    assert coordinator_steps_due(0.0, 100 * PERIOD_S, PERIOD_S, max_steps=25) == 25
    assert coordinator_steps_due(0.0, 0.5 * PERIOD_S, PERIOD_S) == 0
    assert coordinator_steps_due(0.0, -1.0, PERIOD_S) == 0
