"""``gcs run``'s garbage-collector settings while the mission flies (issue 8)."""

from __future__ import annotations

import gc

from gcs.commands.run import quiet_garbage_collector


def test_the_collector_is_quieter_in_flight_and_restored_after():
    before = gc.get_threshold()
    assert gc.get_freeze_count() == 0
    with quiet_garbage_collector():
        assert gc.get_threshold() == (20_000, 50, 50)
        assert gc.get_freeze_count() > 0  # the set-up's objects frozen
    assert gc.get_threshold() == before
    assert gc.get_freeze_count() == 0


def test_a_callers_own_frozen_objects_stay_frozen():
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        with quiet_garbage_collector():
            pass
        assert gc.get_freeze_count() >= frozen > 0
    finally:
        gc.unfreeze()
