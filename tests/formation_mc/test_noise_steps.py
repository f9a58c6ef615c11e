"""PerVehicleNormals.standard_normal_steps: one draw for many steps, the same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from formation_mc.noise import PerVehicleNormals


@pytest.mark.parametrize("block", [5, 64, 8192])
def test_steps_draw_equals_successive_draws(block):
    def src():
        return PerVehicleNormals([np.random.default_rng(s) for s in (1, 2, 3)], block=block)

    a, b = src(), src()
    a.standard_normal((3, 2))
    b.standard_normal((3, 2))
    got = a.standard_normal_steps(7, 4)
    want = np.stack([b.standard_normal((3, 4)) for _ in range(7)])
    assert got.shape == (7, 3, 4) and got.flags.c_contiguous
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(a.standard_normal((3, 4)), b.standard_normal((3, 4)))  # streams continue alike
    assert not np.array_equal(got[0, 0], got[0, 1])  # rows are distinct streams
