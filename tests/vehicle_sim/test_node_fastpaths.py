"""The per-tick shortcuts of the vehicle node give what the general code gives (bench/node_tick.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geoframes.geodesy import GeodeticPoint
from mavwire.enums import MavFrame
from vehicle_sim.airframe import load_airframe
from vehicle_sim.autopilots import make_personality
from vehicle_sim.autopilots.base import (
    MAX_ACCEL_MPS2,
    MAX_POSITION_M,
    MAX_SPEED_MPS,
    LocalSetpointFields,
    SetpointTarget,
    validate_used_fields,
)
from vehicle_sim.node import NodeConfig, VehicleNode
from vehicle_sim.sim import VehicleBatch

HOME = GeodeticPoint(47.397742, 8.545594, 488.0)
STARTS = np.array([[0.0, 0.0, 0.0], [3.0, -1.5, 0.25], [-2.0, 4.0, 1.0]])


def _batch() -> VehicleBatch:
    return VehicleBatch(
        load_airframe("os4"),
        3,
        rng=np.random.default_rng(1),
        start_pos_enu_m=STARTS,
        start_yaw_enu_rad=np.array([0.0, 1.0, -2.0]),
    )


def _fly(batch: VehicleBatch, steps: int) -> None:
    batch.set_armed([0, 1, 2], True)
    batch.set_reference([0, 1, 2], STARTS + [0.5, -0.3, 2.0], np.zeros(3), np.zeros(3), [0.3, 1.2, -1.8])
    batch.step(steps)


def test_state_rows_and_local_ned_state_are_the_state_exactly_once_per_step():
    batch = _batch()
    _fly(batch, 500)
    st_ = batch.state
    assert batch.state_rows() == st_.packed.tolist()
    pos, vel = batch.local_ned_state()
    pe, ve = st_.pos_enu_m, st_.vel_enu_mps
    for i in range(3):
        o = STARTS[i]
        assert pos[i].tolist() == [pe[i, 1] - o[1], pe[i, 0] - o[0], o[2] - pe[i, 2]]
        assert vel[i].tolist() == [ve[i, 1], ve[i, 0], -ve[i, 2]]
    assert np.abs(vel).max() > 0.01  # flying: the check above compared moving numbers
    assert batch.local_ned_state()[0] is pos  # cached within the step
    old_row = pos[1].copy()
    batch.step(5)
    assert batch.local_ned_state()[0] is not pos and pos[1].tolist() == old_row.tolist()  # old rows kept
    batch.state_rows()
    st_.pos_enu_m[0] = (10.0, 20.0, 30.0)  # written in place: within the step, only a refresh sees it
    assert batch.state_rows()[0][:3] != [10.0, 20.0, 30.0]
    assert batch.state_rows(refresh=True)[0][:3] == [10.0, 20.0, 30.0]
    assert batch.local_ned_state(refresh=True)[0][0].tolist() == [20.0, 10.0, -30.0]


def _node(batch: VehicleBatch, index: int) -> VehicleNode:
    return VehicleNode(
        batch,
        index,
        make_personality("px4", index + 1),
        [],
        NodeConfig(sysid=index + 1, home=HOME, origin_delay_s=0.0, ready_delay_s=0.0),
    )


def test_node_snapshot_is_the_same_with_and_without_the_batch_arrays():
    batch = _batch()
    nodes = [_node(batch, i) for i in range(3)]
    assert all(nd._spawn_is_start for nd in nodes)
    _fly(batch, 500)
    for nd in nodes:
        fast = nd._snap()
        nd._spawn_is_start = False  # the per-node path
        nd._snapshot = None
        slow = nd._snap()
        assert fast.pos_ned.tolist() == slow.pos_ned.tolist() and fast.vel_ned.tolist() == slow.vel_ned.tolist()
        assert fast[2:6] == slow[2:6] and fast.true_yaw_ned == slow.true_yaw_ned
        assert fast.true_pos_ned.tolist() == slow.true_pos_ned.tolist() == slow.pos_ned.tolist()
        assert fast.true_vel_ned.tolist() == slow.true_vel_ned.tolist()
    assert abs(nodes[2]._snap().pos_ned[2]) > 0.5  # it climbed: the comparisons were not of zeros


def test_node_spawned_away_from_its_start_point_measures_from_its_spawn():
    batch = _batch()
    _fly(batch, 500)
    node = _node(batch, 1)  # spawned in the air, after the batch started
    assert not node._spawn_is_start
    np.testing.assert_array_equal(node.pos_ned(), np.zeros(3))
    spawn = batch.state.pos_enu_m[1].copy()
    batch.step(20)
    pe = batch.state.pos_enu_m[1]
    assert node.pos_ned().tolist() == [pe[1] - spawn[1], pe[0] - spawn[0], spawn[2] - pe[2]]


def _reference_validate(sp: LocalSetpointFields, per_axis: bool) -> str | None:
    """validate_used_fields as it was written before its fast path (the oracle)."""
    x, y, z, vx, vy, vz, ax, ay, az = (1 << k for k in range(9))
    tm = sp.type_mask
    groups = (
        ("position", sp.pos, (x, y, z), MAX_POSITION_M),
        ("velocity", sp.vel, (vx, vy, vz), MAX_SPEED_MPS),
        ("acceleration", sp.acc, (ax, ay, az), MAX_ACCEL_MPS2),
    )
    for label, vec, bits, limit in groups:
        all_ignored = all(tm & b for b in bits)
        for axis, bit in zip("xyz", bits):
            used = not (tm & bit) if per_axis else not all_ignored
            if not used:
                continue
            v = vec["xyz".index(axis)]
            if not math.isfinite(v):
                return f"{label} {axis} is not finite"
            if abs(v) > limit:
                return f"{label} {axis} {v:g} out of range"
    if not tm & 1024 and not (math.isfinite(sp.yaw) and abs(sp.yaw) <= 4 * math.pi):
        return "yaw not finite or out of range"
    if not tm & 2048 and not (math.isfinite(sp.yaw_rate) and abs(sp.yaw_rate) <= 20.0):
        return "yaw rate not finite or out of range"
    return None


_component = st.one_of(st.floats(-60.0, 60.0), st.sampled_from([math.nan, math.inf, -math.inf, 1e6, -2e5]))


@settings(max_examples=300, deadline=None)
@given(
    mask=st.one_of(st.just(0), st.just(2048), st.just(3072), st.integers(0, 0xFFF)),
    values=st.lists(_component, min_size=11, max_size=11),
    per_axis=st.booleans(),
)
def test_validate_used_fields_agrees_with_the_detailed_rules(mask, values, per_axis):
    sp = LocalSetpointFields(
        1, mask, np.array(values[0:3]), np.array(values[3:6]), np.array(values[6:9]), values[9], values[10]
    )
    assert validate_used_fields(sp, per_axis=per_axis) == _reference_validate(sp, per_axis)


def test_validate_used_fields_names_the_bad_component_of_a_full_setpoint():
    good = dict(
        frame=1, type_mask=0, pos=np.array([1.0, 2.0, -3.0]), vel=np.zeros(3), acc=np.zeros(3), yaw=0.0, yaw_rate=0.0
    )
    assert validate_used_fields(LocalSetpointFields(**good), per_axis=True) is None
    bad = {**good, "vel": np.array([0.0, math.nan, 0.0])}
    assert validate_used_fields(LocalSetpointFields(**bad), per_axis=True) == "velocity y is not finite"
    bad = {**good, "acc": np.array([0.0, 0.0, -51.0])}
    assert validate_used_fields(LocalSetpointFields(**bad), per_axis=False) == "acceleration z -51 out of range"


def _never() -> None:
    raise AssertionError("the view was built")


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_local_ned_setpoints_need_no_view_and_loss_checks_decide_on_time(profile):
    ap = make_personality(profile, 1)
    sp = LocalSetpointFields(
        int(MavFrame.LOCAL_NED), 2048, np.array([1.0, 2.0, -3.0]), np.array([0.1, 0.0, 0.0]), np.zeros(3), 0.5, 0.0
    )
    target = ap.interpret_local(sp, 12.5, _never)
    assert isinstance(target, SetpointTarget) and target.received_t_s == 12.5
    assert target.pos_ned_m.tolist() == [1.0, 2.0, -3.0]
    assert ap.setpoint_loss(target, 12.6).value == "none"
    assert ap.gcs_loss(0.1).value == "none"
    body = sp._replace(frame=int(MavFrame.BODY_OFFSET_NED))
    with pytest.raises(AssertionError, match="view was built"):
        ap.interpret_local(body, 12.5, _never)  # an offset frame is resolved against the state


def _target_fields(target: SetpointTarget) -> tuple:
    """A target's fields, arrays as lists (NaN compared by its text: NaN is not equal to itself)."""
    return tuple(
        repr(v.tolist()) if isinstance(v, np.ndarray) else repr(v)
        for v in (
            target.pos_ned_m,
            target.vel_ned_mps,
            target.acc_ned_mps2,
            target.yaw_ned_rad,
            target.yaw_rate_ned_radps,
            target.received_t_s,
            target.type_mask,
            target.frame,
        )
    )


def test_setpoint_target_of_is_the_constructor():
    """SetpointTarget.of builds the target the constructor builds, as frozen, its cached properties working."""
    pos, vel, acc = np.array([1.0, 2.0, -3.0]), np.zeros(3), np.full(3, math.nan)
    fast = SetpointTarget.of(pos, vel, acc, 0.5, math.nan, 2.5, 3072, 1)
    assert _target_fields(fast) == _target_fields(SetpointTarget(pos, vel, acc, 0.5, math.nan, 2.5, 3072, 1))
    assert fast.pos_ned_m is pos and fast.has_position and fast.has_velocity_or_acceleration
    with pytest.raises(AttributeError):
        fast.yaw_ned_rad = 1.0  # frozen as the constructor's


_edges = [50.0, -50.0, 50.000001, 1e5, -1e5, 4 * math.pi, -4 * math.pi, 20.0, -20.0, -0.0]
_bad_value = st.one_of(
    st.floats(-60.0, 60.0), st.sampled_from([math.nan, math.inf, -math.inf, 1e6, -2e5, 12.6, -13.0, *_edges])
)


@settings(max_examples=600, deadline=None)
@given(
    profile=st.sampled_from(["px4", "ardupilot"]),
    frame=st.sampled_from([1, 1, 1, 7, 8, 9, 0]),
    mask=st.one_of(st.sampled_from([0, 512, 1024, 2048, 3072, 0x1000, 2048 | 512]), st.integers(0, 0xFFFF)),
    values=st.lists(st.floats(-12.0, 12.0), min_size=11, max_size=11),
    bad=st.lists(st.tuples(st.integers(0, 10), _bad_value), max_size=2),
)
def test_plain_local_target_is_what_interpret_local_gives(profile, frame, mask, values, bad):
    """The shortcut the setpoint service takes first gives interpret_local's target, and is taken for
    every plain setpoint (local NED, every axis used, no force) that interpret_local accepts."""
    ap = make_personality(profile, 1)
    for i, v in bad:
        values[i] = v
    message = {"coordinate_frame": frame, "type_mask": mask}
    message.update(zip(("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"), values))
    fast = ap.plain_local_target((frame, mask, *values), 3.25)
    general = ap.interpret_local(LocalSetpointFields.from_message(message), 3.25, _some_view)
    if fast is not None:
        assert isinstance(general, SetpointTarget) and _target_fields(fast) == _target_fields(general)
    plain = frame == int(MavFrame.LOCAL_NED) and not mask & 0x3FF
    if plain and isinstance(general, SetpointTarget):
        assert fast is not None


_VIEW_NODE: list[VehicleNode] = []


def _some_view():
    """A vehicle's view, for the setpoints interpret_local resolves against the state."""
    if not _VIEW_NODE:
        _VIEW_NODE.append(_node(_batch(), 1))
    return _VIEW_NODE[0].view()


@pytest.mark.parametrize("with_estimator", [False, True])
def test_a_non_finite_reference_is_never_written_the_vehicle_holds_where_it_is(caplog, with_estimator):
    """A smoother output with a NaN (cannot come from validated inputs) is logged, and the batch gets the
    vehicle's own position at rest instead, alone (VehicleNode.finish_step) and batched (ReferenceWriter)."""
    from vehicle_sim.estimator import Estimator, EstimatorConfig
    from vehicle_sim.node import ReferenceWriter, SmootherBank

    batch = _batch()
    tick_s = batch.dt_s * max(1, int(round(batch.rates.physics_hz / batch.rates.position_hz)))
    est = Estimator.seeded(EstimatorConfig(), [2, 3, 4], tick_s) if with_estimator else None
    nodes = [
        VehicleNode(
            batch,
            i,
            make_personality("px4", i + 1),
            [],
            NodeConfig(sysid=i + 1, home=HOME, origin_delay_s=0.0, ready_delay_s=0.0),
            estimator=est,
        )
        for i in range(3)
    ]
    _fly(batch, 200)
    bank = SmootherBank(3, nodes[0]._dt_position_s)  # one bank, as the runner has them
    for row, node in enumerate(nodes):
        node.use_bank(bank, row)
    writer = ReferenceWriter(nodes, bank)
    for bad, write in ((0, nodes[0].finish_step), (2, writer.finish_steps)):
        for node in nodes:
            node.prepare_step()
        bank.smooth()
        bank.out[3, nodes[bad]._ref.row, 1] = np.nan  # the jerk, say
        caplog.clear()
        write()
        assert f"vehicle {bad + 1}: non-finite reference" in caplog.text
        ref = batch.reference
        for arr in (ref.pos_enu_m, ref.vel_enu_mps, ref.acc_enu_mps2, ref.jerk_enu_mps3, ref.snap_enu_mps4):
            assert np.isfinite(arr).all()
        assert np.isfinite(ref.yaw_enu_rad).all() and np.isfinite(ref.yaw_rate_enu_radps).all()
        assert np.allclose(ref.pos_enu_m[bad], batch.state.pos_enu_m[bad], atol=1.0)
        # At rest (with an estimator, shifted by minus its velocity error, a few cm/s, unless resting).
        assert np.allclose(ref.vel_enu_mps[bad], 0.0, atol=0.1)
        assert not ref.acc_enu_mps2[bad].any() and not ref.jerk_enu_mps3[bad].any()
