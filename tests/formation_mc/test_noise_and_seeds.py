"""Per-vehicle random streams and seed lists."""

import numpy as np
import pytest

from formation_mc.noise import PerVehicleNormals, vehicle_generator
from formation_mc.seeds import parse_seeds


def test_each_row_continues_its_own_stream_whatever_the_batch():
    alone = PerVehicleNormals([vehicle_generator(7, 1)], block=5)
    mixed = PerVehicleNormals([vehicle_generator(3, 0), vehicle_generator(7, 1), vehicle_generator(9, 2)], block=7)
    a = np.concatenate(
        [alone.standard_normal((1, 8)), alone.standard_normal((1, 4)), alone.standard_normal((1, 4))], axis=1
    )
    b = np.concatenate(
        [mixed.standard_normal((3, 8)), mixed.standard_normal((3, 4)), mixed.standard_normal((3, 4))], axis=1
    )
    np.testing.assert_array_equal(a[0], b[1])
    np.testing.assert_array_equal(a[0], vehicle_generator(7, 1).standard_normal(16))
    assert not np.allclose(b[0], b[1])


def test_streams_differ_between_seeds_and_vehicles():
    x = vehicle_generator(1, 0).standard_normal(4)
    assert not np.allclose(x, vehicle_generator(2, 0).standard_normal(4))
    assert not np.allclose(x, vehicle_generator(1, 1).standard_normal(4))
    # gcs run's seed + index scheme would make these equal; ours keeps seeds independent.
    assert not np.allclose(vehicle_generator(1, 1).standard_normal(4), vehicle_generator(2, 0).standard_normal(4))


def test_wrong_shape_is_refused():
    src = PerVehicleNormals([vehicle_generator(1, 0), vehicle_generator(1, 1)])
    with pytest.raises(ValueError, match="expected size"):
        src.standard_normal((3, 4))
    with pytest.raises(ValueError):
        src.standard_normal(4)


@pytest.mark.parametrize(
    "spec, seeds",
    [
        ("1-5", (1, 2, 3, 4, 5)),
        ("1-3,20", (1, 2, 3, 20)),
        (" 7 ", (7,)),
        ("0", (0,)),
        ("10-10, 2", (10, 2)),
    ],
)
def test_seed_specs(spec, seeds):
    assert parse_seeds(spec) == seeds


@pytest.mark.parametrize(
    "spec, message",
    [
        ("", "empty"),
        ("a", "not a seed"),
        ("5-1", "below its start"),
        ("1-3,2", "listed twice"),
        ("-3", "not a seed"),
        ("1,,2", "not a seed"),
        ("3.5", "not a seed"),
        ("0-100000", "more than"),
    ],
)
def test_bad_seed_specs(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_seeds(spec)
