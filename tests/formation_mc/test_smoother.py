"""The batched smoother gives the reference vehicle-sim's node computes (VehicleNode._smooth)."""

import math

import numpy as np
import pytest

from formation_mc.smoother import BatchSmoother
from geoframes.geodesy import GeodeticPoint
from vehicle_sim.airframe import load_airframe
from vehicle_sim.autopilots import make_personality
from vehicle_sim.autopilots.base import SetpointTarget
from vehicle_sim.node import NodeConfig, VehicleNode
from vehicle_sim.sim import VehicleBatch


def _enu_of_ned(v):
    return np.array([v[1], v[0], -v[2]])


def _node_in_air():
    batch = VehicleBatch(load_airframe("os4"), 1, rng=np.random.default_rng(0), start_pos_enu_m=np.zeros((1, 3)))
    node = VehicleNode(batch, 0, make_personality("px4", 1), [],
                       NodeConfig(sysid=1, home=GeodeticPoint(40.0, 29.0, 100.0), origin_delay_s=0.0,
                                  ready_delay_s=0.0))
    # Lift the true state off the ground (the smoother's ground rule only applies on the ground).
    batch.state.pos_enu_m[0] = (0.3, -0.2, 4.0)
    batch.state.vel_enu_mps[0] = (0.5, 0.1, 0.0)
    batch.state.on_ground[0] = False
    node._snapshot = None
    return batch, node


@pytest.mark.parametrize("case", ["full", "velocity_z", "position_only"])
def test_batch_smoother_matches_vehicle_node(case):
    batch, node = _node_in_air()
    limits = node.ap.motion_limits()
    lim = (limits.horizontal_mps, limits.up_mps, limits.down_mps)
    dt = 0.01
    p0_ned = node.pos_ned()
    node._ref.pos = p0_ned.copy()
    node._ref.vel = np.zeros(3)
    sm = BatchSmoother(_enu_of_ned(p0_ned)[None, :], np.array([math.pi / 2 - node._ref.yaw]))
    for k in range(60):
        t = k * dt
        if case == "full":
            pos = np.array([1.0 + 0.5 * t, -0.5 + 0.2 * t * t, -4.0 - 0.3 * t])
            vel, acc, yaw = np.array([0.5, 0.4 * t, -0.3]), np.array([0.0, 0.4, 0.0]), 0.3
        elif case == "velocity_z":  # LAND-like: xy position, z velocity only
            pos, vel, acc, yaw = np.array([0.2, 0.1, np.nan]), np.array([0.0, 0.0, 0.7]), np.zeros(3), np.nan
        else:
            pos, vel, acc, yaw = np.array([2.0, 1.0, -3.0]), np.full(3, np.nan), np.full(3, np.nan), -0.4
        node._smooth(SetpointTarget(pos, vel, acc, yaw), lim, dt)
        sm.step(np.array([0]), _enu_of_ned(pos)[None], _enu_of_ned(vel)[None], _enu_of_ned(acc)[None],
                np.array([math.pi / 2 - yaw if np.isfinite(yaw) else np.nan]),
                np.array([[lim[0], lim[1], lim[2]]]), np.array([limits.yaw_rate_radps]),
                batch.state.pos_enu_m.copy(), batch.state.vel_enu_mps.copy(), np.array([False]), dt)
        np.testing.assert_allclose(sm.pos_enu_m[0], _enu_of_ned(node._ref.pos), atol=1e-9)
        np.testing.assert_allclose(sm.vel_enu_mps[0], _enu_of_ned(node._ref.vel), atol=1e-9)
        np.testing.assert_allclose(sm.acc_enu_mps2[0], _enu_of_ned(node._ref.acc), atol=1e-9)
        yaw_enu = math.pi / 2 - node._ref.yaw
        assert math.remainder(sm.yaw_enu_rad[0] - yaw_enu, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert np.linalg.norm(sm.pos_enu_m[0] - _enu_of_ned(p0_ned)) > 0.05  # it moved
