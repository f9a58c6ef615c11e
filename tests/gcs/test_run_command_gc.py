"""``gcs run``'s and ``vehicle-sim run``'s garbage-collector settings while they fly.

The two commands keep their own copy (the packages never import each other); bench/scale.py uses both.
"""

from __future__ import annotations

import gc

import pytest

from gcs.commands.run import quiet_garbage_collector as gcs_quiet
from vehicle_sim.commands.run import quiet_garbage_collector as vehicle_quiet

BOTH = pytest.mark.parametrize("quiet", [gcs_quiet, vehicle_quiet], ids=["gcs", "vehicle_sim"])


@BOTH
def test_the_collector_is_quieter_in_flight_and_restored_after(quiet):
    before = gc.get_threshold()
    assert gc.get_freeze_count() == 0
    with quiet():
        assert gc.get_threshold() == (20_000, 50, 50)
        assert gc.get_freeze_count() > 0  # the set-up's objects frozen
        in_flight = []
        in_flight.append(in_flight)  # a cycle made in flight is still collected
        del in_flight
        assert gc.collect() >= 1
    assert gc.get_threshold() == before
    assert gc.get_freeze_count() == 0


@BOTH
def test_a_callers_own_frozen_objects_stay_frozen(quiet):
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        with quiet():
            pass
        assert gc.get_freeze_count() >= frozen > 0
    finally:
        gc.unfreeze()


@BOTH
def test_settings_are_restored_when_the_flight_raises(quiet):
    before = gc.get_threshold()
    with pytest.raises(RuntimeError, match="boom"):
        with quiet():
            raise RuntimeError("boom")
    assert gc.get_threshold() == before and gc.get_freeze_count() == 0
