"""The compiled law (batch over formations) equals the NumPy step on every formation alone."""

from pathlib import Path

import numpy as np
import pytest

from gcs.formation.coordinator import CoordinatorState
from gcs.formation.law import GroupedState, grouped_step
from gcs.formation.params import CoordinatorParams, NeighbourRule, TargetDamper
from gcs.mission import load_mission
from tests.gcs.formation.oracle import coordinator_step

PARAMS = [
    CoordinatorParams(),
    CoordinatorParams(neighbour_rule=NeighbourRule.ANGULAR, damper=TargetDamper.RADIAL, v_max_mps=1.5),
    CoordinatorParams(k_far=4.0, d_coord=1.5, accel_time_constant_s=0.1),
]


def _random_states(rng, s, m):
    pos = rng.uniform(-6.0, 6.0, (s, m, 2))
    vel = rng.uniform(-1.0, 1.0, (s, m, 2))
    acc = rng.uniform(-1.0, 1.0, (s, m, 2))
    return pos, vel, acc


@pytest.mark.parametrize("params", PARAMS)
@pytest.mark.parametrize("m", [2, 3, 5, 8])
def test_grouped_step_equals_gcs_step_per_formation(params, m):
    rng = np.random.default_rng(m)
    pos, vel, acc = _random_states(rng, 6, m)
    vel *= 2.0  # some masses at and beyond v_max: the speed safety filter's bisection runs
    target = (0.4, -0.3)
    r = grouped_step(GroupedState(pos, vel, acc), params, 0.02, target)
    new, nbrs = r.state, r.neighbours
    for k in range(6):
        r = coordinator_step(CoordinatorState(pos[k], vel[k], acc[k], np.ones(m, bool)), params, 0.02, target)
        np.testing.assert_allclose(new.pos_xy_m[k], r.state.pos_xy_m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(new.vel_xy_mps[k], r.state.vel_xy_mps, rtol=0, atol=1e-12)
        np.testing.assert_allclose(new.acc_xy_mps2[k], r.state.acc_xy_mps2, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(nbrs[k], r.info.neighbours)


def test_grouped_trajectory_follows_gcs_for_many_steps():
    params = CoordinatorParams()
    start = np.array([[5.0, 0.0], [5.0, -5.0], [-5.0, -5.0]])
    grouped = GroupedState.at_rest(np.stack([start, start + 0.5]))
    singles = [CoordinatorState.at_rest(start), CoordinatorState.at_rest(start + 0.5)]
    for _ in range(300):
        grouped = grouped_step(grouped, params, 0.02, (0.0, 0.0)).state
        singles = [coordinator_step(s, params, 0.02, (0.0, 0.0)).state for s in singles]
    for k in range(2):
        np.testing.assert_allclose(grouped.pos_xy_m[k], singles[k].pos_xy_m, atol=1e-9)
    assert not np.allclose(grouped.pos_xy_m[0], start)  # it moved


def test_frozen_formations_keep_their_state():
    rng = np.random.default_rng(3)
    pos, vel, acc = _random_states(rng, 3, 4)
    new = grouped_step(
        GroupedState(pos, vel, acc), CoordinatorParams(), 0.02, (0, 0), frozen=np.array([False, True, False])
    ).state
    np.testing.assert_array_equal(new.pos_xy_m[1], pos[1])
    np.testing.assert_array_equal(new.vel_xy_mps[1], vel[1])
    assert not np.array_equal(new.pos_xy_m[0], pos[0])


@pytest.mark.parametrize(
    "params",
    [
        CoordinatorParams(d_repel_m=1.0),
        CoordinatorParams(d_repel_m=1.0, neighbour_rule=NeighbourRule.ANGULAR, k_repel=40.0, c_repel=20.0),
        CoordinatorParams(d_repel_m=1.5, k_repel=0.0),
    ],
)
def test_repulsion_and_its_brake_equal_gcs_exactly(params):
    rng = np.random.default_rng(4)
    pos, vel, acc = _random_states(rng, 8, 6)
    pos *= 0.4  # crowded: many pairs inside the zone and the watch radius
    vel *= 2.0
    new = grouped_step(GroupedState(pos, vel, acc), params, 0.02, (0, 0)).state
    moved_by_repulsion = 0
    for k in range(8):
        r = coordinator_step(CoordinatorState(pos[k], vel[k], acc[k], np.ones(6, bool)), params, 0.02, (0, 0))
        np.testing.assert_array_equal(new.pos_xy_m[k], r.state.pos_xy_m)
        np.testing.assert_array_equal(new.acc_xy_mps2[k], r.state.acc_xy_mps2)
        moved_by_repulsion += bool(np.any(r.info.acc_repel_xy_mps2 != 0.0))
    assert moved_by_repulsion >= 4


def test_scatter_mission_trajectory_follows_gcs():
    mission = load_mission(Path(__file__).resolve().parents[3] / "missions" / "scatter_8quad.toml")
    start = mission.start_pos_enu_m()[:, :2]
    grouped = GroupedState.at_rest(start[None])
    single = CoordinatorState.at_rest(start)
    for _ in range(400):
        grouped = grouped_step(grouped, mission.coordinator, 0.02, mission.target_enu_m()[:2]).state
        single = coordinator_step(single, mission.coordinator, 0.02, mission.target_enu_m()[:2]).state
    np.testing.assert_allclose(grouped.pos_xy_m[0], single.pos_xy_m, atol=1e-9)
    assert np.abs(grouped.pos_xy_m[0] - start).max() > 0.5


@pytest.mark.parametrize("params", PARAMS)
def test_rollout_equals_successive_grouped_steps(params):
    from gcs.formation.law import grouped_rollout

    rng = np.random.default_rng(5)
    pos, vel, acc = _random_states(rng, 4, 5)
    state = GroupedState(pos, vel * 2.0, acc)
    frozen = np.array([False, True, False, False])
    path = grouped_rollout(state, params, 0.1, (0.4, -0.3), 10, frozen=frozen)
    assert path.shape == (11, 4, 5, 2)
    np.testing.assert_array_equal(path[0], pos)
    np.testing.assert_array_equal(state.pos_xy_m, pos)  # the input is not modified
    g = state
    for k in range(1, 11):
        g = grouped_step(g, params, 0.1, (0.4, -0.3), frozen=frozen).state
        np.testing.assert_array_equal(path[k], g.pos_xy_m)
    np.testing.assert_array_equal(path[-1, 1], pos[1])  # frozen: stayed
    assert not np.allclose(path[-1, 0], pos[0])  # the others moved


REPEL = CoordinatorParams(d_repel_m=1.0, neighbour_rule=NeighbourRule.ANGULAR, k_repel=40.0, c_repel=20.0)


@pytest.mark.parametrize("params", PARAMS + [REPEL])
@pytest.mark.parametrize("m", [2, 3, 5, 8])
def test_inactive_masses_and_a_moving_target_step_as_the_oracle_does(params, m):
    """Lost vehicles (inactive masses) and a moving target: every formation's new state, jerk,
    neighbours and stage info are the oracle's on it alone; the inactive masses keep their state."""
    rng = np.random.default_rng(10 + m)
    S = 6
    pos, vel, acc = _random_states(rng, S, m)
    pos *= 0.5 if params.d_repel_m > 0 else 1.0
    vel *= 2.0
    active = rng.random((S, m)) > 0.35
    active[0] = True  # one formation with every mass, one with none, one with a single mass
    active[1] = False
    active[2] = np.arange(m) == 1
    vel[~active] = 0.0
    acc[~active] = 0.0
    target, target_vel = (0.4, -0.3), (0.3, -0.2)
    r = grouped_step(GroupedState(pos, vel, acc, active), params, 0.02, target, target_vel)
    for k in range(S):
        o = coordinator_step(CoordinatorState(pos[k], vel[k], acc[k], active[k]), params, 0.02, target, target_vel)
        np.testing.assert_allclose(r.state.pos_xy_m[k], o.state.pos_xy_m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.state.vel_xy_mps[k], o.state.vel_xy_mps, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.state.acc_xy_mps2[k], o.state.acc_xy_mps2, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.jerk_xy_mps3[k], o.jerk_xy_mps3, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(r.neighbours[k], o.info.neighbours)
        info = r.stage_info(k)
        for name in ("s", "k_coord", "d_c_m", "d_target_m", "acc_repel_xy_mps2"):
            np.testing.assert_allclose(getattr(info, name), getattr(o.info, name), rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(info.stage, o.info.stage)
        assert info.d_near_m == o.info.d_near_m
        np.testing.assert_array_equal(r.state.pos_xy_m[k][~active[k]], pos[k][~active[k]])
    assert not np.allclose(r.state.pos_xy_m[0], pos[0])  # the full formation moved


def test_the_moving_target_changes_the_step():
    """The target's velocity enters the target damper (it is not ignored)."""
    rng = np.random.default_rng(2)
    pos, vel, acc = _random_states(rng, 2, 4)
    state = GroupedState(pos, vel, acc)
    still = grouped_step(state, CoordinatorParams(), 0.02, (0.0, 0.0)).jerk_xy_mps3
    moving = grouped_step(state, CoordinatorParams(), 0.02, (0.0, 0.0), (1.0, 0.0)).jerk_xy_mps3
    assert not np.allclose(still, moving)


def test_a_large_formation_steps_as_the_oracle_with_its_k_d_tree():
    """Above KDTREE_MIN_N masses the oracle finds neighbours with a k-d tree, the kernel by brute
    force: the same neighbours and the same step (no exact distance ties in random starts)."""
    from tests.gcs.formation.oracle import KDTREE_MIN_N

    rng = np.random.default_rng(60)
    m = KDTREE_MIN_N + 12
    pos = rng.uniform(-30.0, 30.0, (2, m, 2))
    vel = rng.uniform(-1.0, 1.0, (2, m, 2))
    acc = np.zeros((2, m, 2))
    active = rng.random((2, m)) > 0.1
    params = CoordinatorParams(d_repel_m=1.0, d_targ=10.0)
    r = grouped_step(GroupedState(pos, vel, acc, active), params, 0.02, (1.0, 2.0))
    for k in range(2):
        o = coordinator_step(CoordinatorState(pos[k], vel[k], acc[k], active[k]), params, 0.02, (1.0, 2.0))
        np.testing.assert_array_equal(r.neighbours[k], o.info.neighbours)
        np.testing.assert_allclose(r.state.pos_xy_m[k], o.state.pos_xy_m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.state.acc_xy_mps2[k], o.state.acc_xy_mps2, rtol=0, atol=1e-9)


def test_grouped_law_is_the_step_without_advancing():
    """:func:`grouped_law` gives the neighbours, jerk and stage quantities the step uses and leaves
    the state where it is."""
    from gcs.formation.law import grouped_law

    rng = np.random.default_rng(8)
    pos, vel, acc = _random_states(rng, 3, 5)
    state = GroupedState(pos, vel, acc)
    law = grouped_law(state, CoordinatorParams(), 0.02, (0.1, 0.2))
    step = grouped_step(state, CoordinatorParams(), 0.02, (0.1, 0.2))
    assert law.state is state
    np.testing.assert_array_equal(state.pos_xy_m, pos)
    np.testing.assert_array_equal(law.neighbours, step.neighbours)
    np.testing.assert_array_equal(law.jerk_xy_mps3, step.jerk_xy_mps3)
    np.testing.assert_array_equal(law.law, step.law)
    assert not np.array_equal(step.state.pos_xy_m, pos)


@pytest.mark.parametrize("bad", [0.0, -0.01, float("nan"), float("inf")])
def test_the_kernel_rejects_a_bad_step(bad):
    state = GroupedState.at_rest(np.array([[[5.0, 0.0], [0.0, 5.0]]]))
    with pytest.raises(ValueError, match="dt_s"):
        grouped_step(state, CoordinatorParams(), bad, (0.0, 0.0))
    from gcs.formation.law import grouped_rollout

    with pytest.raises(ValueError, match="dt_s"):
        grouped_rollout(state, CoordinatorParams(), bad, (0.0, 0.0), 3)
