"""Reference trajectories are self-consistent (velocity and acceleration are derivatives)."""

import numpy as np
import pytest

from vehicle_sim.trajectories import ClimbThenCircle, quintic


def test_quintic_endpoints_and_derivatives():
    x, xd, xdd = quintic(np.array([0.0, 2.5, 5.0]), 0.0, 5.0, 0.0, 5.0)
    assert x.tolist() == pytest.approx([0.0, 2.5, 5.0])
    assert xd[0] == 0.0 and xd[2] == 0.0 and xd[1] == pytest.approx(1.875)
    assert xdd[1] == pytest.approx(0.0, abs=1e-12)


def test_climb_then_circle_is_consistent_by_finite_differences():
    traj = ClimbThenCircle()
    h = 1e-4
    for t in np.linspace(0.1, traj.duration_s - 0.1, 57):
        p0, v0, a0 = traj.sample(t - h)
        p1, v1, a1 = traj.sample(t + h)
        _, v, a = traj.sample(t)
        assert np.allclose((p1 - p0) / (2 * h), v, atol=1e-5)
        assert np.allclose((v1 - v0) / (2 * h), a, atol=1e-4)


def test_circle_has_requested_radius_and_speed():
    traj = ClimbThenCircle()
    p, v, _ = traj.sample(traj.climb_s + traj.ramp_s + 3.0)
    assert np.hypot(p[0], p[1]) == pytest.approx(traj.radius_m)
    assert np.hypot(v[0], v[1]) == pytest.approx(traj.speed_mps)
    assert p[2] == pytest.approx(traj.altitude_m)
    assert np.allclose(traj.sample(0.0)[0], traj.start_enu_m)
