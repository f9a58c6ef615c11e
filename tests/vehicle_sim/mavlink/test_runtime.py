"""The paced clock and the run loop."""

from __future__ import annotations

import threading

import pytest

from tests.vehicle_sim.mavlink.harness import Harness
from vehicle_sim.runtime import PacedClock


class FakeMonotonic:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_paced_clock_scales_wall_time_and_rebases_when_behind():
    mono = FakeMonotonic()
    clock = PacedClock(4.0, monotonic=mono, max_lag_s=0.25)
    mono.now += 0.5
    assert clock.sim_target_s() == pytest.approx(2.0)
    assert clock.wall_delay_s(3.0) == pytest.approx(0.25)
    assert clock.wall_delay_s(1.0) == 0.0
    clock.keep_up(1.9)  # 0.1 s behind: fine
    assert clock.rebases == 0
    clock.keep_up(1.0)  # 1 s behind: re-based at the simulation's time, no burst
    assert clock.rebases == 1 and clock.sim_target_s() == pytest.approx(1.0)
    with pytest.raises(ValueError):
        PacedClock(0.0)


def test_runner_paces_simulated_time_and_stops_on_request():
    h = Harness()
    h.runner.clock = PacedClock(4.0)
    stopper = threading.Timer(1.0, h.runner.request_stop)
    stopper.start()
    try:
        stats = h.runner.run(until_sim_s=60.0)
    finally:
        stopper.cancel()
    assert 0.0 < h.batch.t_s < 30.0  # stopped by the request, long before 60 simulated seconds
    assert stats.sim_s <= 4.0 * stats.wall_s + 0.1  # never faster than the speed-up asked for
