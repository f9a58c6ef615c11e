"""The setpoint loop's coordinator stepping: exactly one step per tick once the motion began; its 10 Hz
records: every fifth tick."""

from __future__ import annotations

import math
import random

from gcs.flight import coordinator_steps_due, next_record_due_s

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
        assert set(steps[: climb_ticks - 1]) == {0}, (start_s, t0_tick)  # climbing: no horizontal motion
        assert set(steps[climb_ticks + 1 :]) == {1}, (start_s, t0_tick)  # then one step every tick
    # The same ticks compared exactly stutter (0 then 2 steps) in most of these runs.
    stutters = sum(1 for start_s, t0_tick in cases if set(_ticks(start_s, t0_tick, _exact)[climb_ticks + 1 :]) != {1})
    assert stutters > 50


def test_a_stalled_loop_catches_up_at_most_max_steps():
    assert coordinator_steps_due(0.0, 10 * PERIOD_S, PERIOD_S) == 10
    assert coordinator_steps_due(0.0, 100 * PERIOD_S, PERIOD_S, max_steps=25) == 25
    assert coordinator_steps_due(0.0, 0.5 * PERIOD_S, PERIOD_S) == 0
    assert coordinator_steps_due(0.0, -1.0, PERIOD_S) == 0


def _record_ticks(offset_s: float, boot0_ms: int, due, n: int = 1500) -> list[int]:
    """Ticks at which the 10 Hz records fall, with the clock as lockstep gives it: a vehicle's
    ``time_boot_ms`` (20 ms apart) in seconds plus the clock's offset for that vehicle."""
    state, out = -math.inf, []
    for k in range(n):
        now_s = offset_s + (boot0_ms + 20 * k) * 1e-3
        state, recorded = due(now_s, state)
        if recorded:
            out.append(k)
    return out


def _grid(now_s: float, due_s: float):
    nxt = next_record_due_s(now_s, due_s, RECORD_PERIOD_S)
    return (due_s, False) if nxt is None else (nxt, True)


def _since_last(now_s: float, last_s: float):
    """The naive test, for comparison: the time since the last record against the period."""
    return (now_s, True) if now_s - last_s >= RECORD_PERIOD_S else (last_s, False)


RECORD_PERIOD_S = 1.0 / 10.0


def test_records_every_fifth_tick_whatever_the_clock_offset():
    rng = random.Random(10)
    cases = [(rng.uniform(-30.0, 30.0), rng.randint(0, 400_000)) for _ in range(200)]
    late = 0
    for offset_s, boot0_ms in cases:
        ticks = _record_ticks(offset_s, boot0_ms, _grid)
        assert len(ticks) == 300 and set(b - a for a, b in zip(ticks, ticks[1:])) == {5}, (offset_s, boot0_ms)
        old = _record_ticks(offset_s, boot0_ms, _since_last)
        late += any(b - a > 5 for a, b in zip(old, old[1:]))
    assert late > 150  # the inputs are ones where testing the time since the last record takes a later tick


def test_records_start_a_new_grid_after_a_stall():
    due = next_record_due_s(0.0, -math.inf, 0.1)
    assert due == 0.1
    assert next_record_due_s(0.05, due, 0.1) is None
    assert next_record_due_s(0.1 - 1e-9, due, 0.1) == 0.1 + 0.1  # due a rounding error early
    assert next_record_due_s(0.75, due, 0.1) == 0.75 + 0.1  # fell behind: from now on
