"""One smoother kernel (vehicle_sim.refsmooth.smooth_rows): the batch gives, row by row, what one row alone
gives, and the node's reference (VehicleNode._smooth, local NED) is the same kernel's in ENU."""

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
    node = VehicleNode(
        batch,
        0,
        make_personality("px4", 1),
        [],
        NodeConfig(sysid=1, home=GeodeticPoint(40.0, 29.0, 100.0), origin_delay_s=0.0, ready_delay_s=0.0),
    )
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
    node._ref.reset(p0_ned.copy(), np.zeros(3), np.zeros(3), node._ref.yaw, 0.0)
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
        node._smooth(SetpointTarget(pos, vel, acc, yaw), lim, dt)  # the node's row, made due
        node._bank.smooth()  # and stepped, as the runner steps its bank
        sm.step(
            np.array([0]),
            _enu_of_ned(pos)[None],
            _enu_of_ned(vel)[None],
            _enu_of_ned(acc)[None],
            np.array([math.pi / 2 - yaw if np.isfinite(yaw) else np.nan]),
            np.array([[lim[0], lim[1], lim[2]]]),
            np.array([limits.yaw_rate_radps]),
            batch.state.pos_enu_m.copy(),
            batch.state.vel_enu_mps.copy(),
            np.array([False]),
            dt,
        )
        out = node._ref.out
        for got, k in (
            (sm.pos_enu_m, 0),
            (sm.vel_enu_mps, 1),
            (sm.acc_enu_mps2, 2),
            (sm.jerk_enu_mps3, 3),
            (sm.snap_enu_mps4, 4),
        ):
            np.testing.assert_allclose(got[0], _enu_of_ned(out[k]), atol=1e-9)
        np.testing.assert_allclose(sm.stage1_pos_enu_m[0], _enu_of_ned(node._ref.pos), atol=1e-9)
        np.testing.assert_allclose(sm.stage1_vel_enu_mps[0], _enu_of_ned(node._ref.vel), atol=1e-9)
        yaw_enu = math.pi / 2 - node._ref.yaw
        assert math.remainder(sm.yaw_enu_rad[0] - yaw_enu, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert np.linalg.norm(sm.pos_enu_m[0] - _enu_of_ned(p0_ned)) > 0.05  # it moved


def test_batch_rows_are_the_single_row_call():
    """Many rows in one call give, bit for bit, what each row gives alone (and rows not stepped stay)."""
    rng = np.random.default_rng(3)
    n, dt = 5, 0.01
    p0 = rng.uniform(-3.0, 3.0, (n, 3))
    yaw0 = rng.uniform(-3.0, 3.0, n)
    batch = BatchSmoother(p0, yaw0)
    singles = [BatchSmoother(p0[i : i + 1], yaw0[i : i + 1]) for i in range(n)]
    limits = np.tile([2.0, 1.0, 0.7], (n, 1))
    yaw_max = np.full(n, 0.8)
    on_ground = np.array([False, False, True, False, False])
    for k in range(80):
        t = k * dt
        cmd_pos = p0 + np.array([1.5, -1.0, 0.5]) + 0.1 * t
        cmd_vel = np.full((n, 3), 0.1)
        cmd_acc = np.zeros((n, 3))
        cmd_pos[1] = np.nan  # row 1: velocity only
        cmd_vel[3] = np.nan  # row 3: position only
        cmd_acc[3] = np.nan
        cmd_yaw = np.where(np.arange(n) == 4, np.nan, 0.5)
        age = np.where(np.arange(n) % 2 == 0, 0.01 * (k % 3), np.nan)
        actual_pos = p0 + 0.05 * t
        actual_vel = np.full((n, 3), 0.05)
        rows = np.arange(n) if k % 10 else np.array([0, 2, 3])  # some steps leave rows 1 and 4 alone
        batch.step(
            rows, cmd_pos, cmd_vel, cmd_acc, cmd_yaw, limits, yaw_max, actual_pos, actual_vel, on_ground, dt, age
        )
        for i in rows:
            s = slice(i, i + 1)
            singles[i].step(
                np.array([0]),
                cmd_pos[s],
                cmd_vel[s],
                cmd_acc[s],
                cmd_yaw[s],
                limits[s],
                yaw_max[s],
                actual_pos[s],
                actual_vel[s],
                on_ground[s],
                dt,
                age[s],
            )
    for i in range(n):
        for name in (
            "pos_enu_m",
            "vel_enu_mps",
            "acc_enu_mps2",
            "jerk_enu_mps3",
            "snap_enu_mps4",
            "yaw_enu_rad",
            "yaw_rate_enu_radps",
            "stage1_pos_enu_m",
            "stage1_vel_enu_mps",
            "stage1_acc_enu_mps2",
        ):
            assert np.array_equal(getattr(batch, name)[i], getattr(singles[i], name)[0]), (i, name)
    assert np.isfinite(batch.snap_enu_mps4).all() and np.abs(batch.jerk_enu_mps3).max() > 0.0
