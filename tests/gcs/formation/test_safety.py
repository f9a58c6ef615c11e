"""Separation guard: prediction (closed form vs sampling) and the FLY/HOLD/LAND rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.formation.safety import (
    GuardAction,
    GuardConfig,
    SeparationGuard,
    grouped_path_separation,
    predicted_min_separation,
    predicted_min_separation_planned,
)


def test_head_on_pair_meets_within_the_horizon_but_not_now():
    pos = np.array([[0.0, 0.0, 5.0], [4.0, 0.0, 5.0]])
    vel = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    assert predicted_min_separation(pos, vel, 0.0)[0] == pytest.approx(4.0)
    assert predicted_min_separation(pos, vel, 1.0)[0] == pytest.approx(2.0)
    sep, i, j = predicted_min_separation(pos, vel, 5.0)
    assert sep == pytest.approx(0.0, abs=1e-12) and (i, j) == (0, 1)


def test_diverging_pair_is_judged_by_its_current_distance_and_altitude_is_ignored():
    pos = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 30.0]])
    vel = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, -5.0]])
    assert predicted_min_separation(pos, vel, 10.0)[0] == pytest.approx(1.0)


def test_closed_form_matches_dense_sampling_for_random_fleets():
    rng = np.random.default_rng(5)
    for _ in range(50):
        n = int(rng.integers(2, 7))
        pos = rng.uniform(-5, 5, (n, 3))
        vel = rng.uniform(-2, 2, (n, 3))
        h = float(rng.uniform(0, 3))
        sep, i, j = predicted_min_separation(pos, vel, h)
        ts = np.linspace(0, h, 2001)
        sampled = min(
            np.linalg.norm(
                (pos[a, :2] - pos[b, :2])[None] + (vel[a, :2] - vel[b, :2])[None] * ts[:, None], axis=1
            ).min()
            for a in range(n)
            for b in range(a + 1, n)
        )
        assert sep <= sampled + 1e-12 and sep == pytest.approx(sampled, abs=1e-3)
        assert 0 <= i < j < n


def test_fewer_than_two_vehicles_and_nan_estimates():
    assert predicted_min_separation(np.zeros((1, 3)), np.zeros((1, 3)), 1.0) == (math.inf, -1, -1)
    pos = np.array([[0.0, 0, 0], [np.nan, 0, 0], [3.0, 0, 0]])
    sep, i, j = predicted_min_separation(pos, np.zeros((3, 3)), 1.0)
    assert sep == pytest.approx(3.0) and (i, j) == (0, 2)


def _near(distance_m: float):
    return np.array([[0.0, 0.0], [distance_m, 0.0]]), np.zeros((2, 2))


def test_guard_holds_below_the_safety_distance_then_resumes_after_a_clear_second():
    g = SeparationGuard(GuardConfig(safety_distance_m=0.5, horizon_s=1.0, resume_after_s=1.0, max_holds=3))
    d = g.update(0.0, *_near(2.0), labels=[1, 2])
    assert d.action is GuardAction.FLY and not d.changed
    d = g.update(0.1, *_near(0.4), labels=[7, 9])
    assert d.action is GuardAction.HOLD and d.changed and d.pair == (7, 9)
    assert "7 and 9" in d.reason and "0.40 m" in d.reason and "holding" in d.reason
    assert g.update(0.2, *_near(0.52), labels=[7, 9]).action is GuardAction.HOLD  # inside the 10 % margin
    assert g.update(0.3, *_near(0.6)).action is GuardAction.HOLD  # clear, but not for a second yet
    assert g.update(0.8, *_near(0.6)).action is GuardAction.HOLD
    assert g.update(1.0, *_near(0.45)).action is GuardAction.HOLD  # not clear: the second starts again
    assert g.update(1.5, *_near(0.6)).action is GuardAction.HOLD
    d = g.update(2.5, *_near(0.6))
    assert d.action is GuardAction.FLY and d.changed and "resuming" in d.reason


def test_guard_lands_on_the_last_allowed_hold_and_stays_landed():
    g = SeparationGuard(GuardConfig(safety_distance_m=1.0, horizon_s=0.5, resume_after_s=0.0, max_holds=2))
    assert g.update(0.0, *_near(0.5)).action is GuardAction.HOLD
    assert g.update(0.1, *_near(2.0)).action is GuardAction.FLY
    d = g.update(0.2, *_near(0.5))
    assert d.action is GuardAction.LAND and d.changed and "landing" in d.reason
    assert g.update(0.3, *_near(5.0)).action is GuardAction.LAND


def test_guard_sees_a_near_miss_coming_from_the_velocities():
    g = SeparationGuard(GuardConfig(safety_distance_m=0.5, horizon_s=1.0))
    pos = np.array([[0.0, 0.0], [2.0, 0.0]])
    assert g.update(0.0, pos, np.array([[0.5, 0.0], [-0.5, 0.0]])).action is GuardAction.FLY  # 1 m in 1 s
    assert g.update(0.1, pos, np.array([[1.0, 0.0], [-1.0, 0.0]])).action is GuardAction.HOLD  # 0 m in 1 s


def test_planned_prediction_follows_the_references_not_straight_lines():
    # Two vehicles head-on at 2 m/s, 3 m apart: a straight line meets within 1 s ...
    pos = np.array([[-1.5, 0.0], [1.5, 0.0]])
    vel = np.array([[2.0, 0.0], [-2.0, 0.0]])
    assert predicted_min_separation(pos, vel, 1.0)[0] < 0.01
    # ... but the plan steers them apart sideways: closest at the t = 0.8 s sample, 0.6 m and 1.28 m apart.
    t = np.linspace(0.0, 1.0, 11)[:, None]
    path = np.stack(
        [
            np.column_stack([-1.5 + 1.5 * t[:, 0], 0.8 * t[:, 0]]),
            np.column_stack([1.5 - 1.5 * t[:, 0], -0.8 * t[:, 0]]),
        ],
        axis=1,
    )
    sep, i, j = predicted_min_separation_planned(path, np.zeros(2))
    assert sep == pytest.approx(math.hypot(0.6, 1.28)) and (i, j) == (0, 1)
    # Each vehicle may stray from its reference by its margin: the separation shrinks by both.
    assert predicted_min_separation_planned(path, np.array([0.2, 0.3]))[0] == pytest.approx(math.hypot(0.6, 1.28) - 0.5)


def test_planned_prediction_counts_obstacles_and_fewer_than_two():
    path = np.zeros((3, 1, 2)) + [[[0.0, 0.0]], [[0.5, 0.0]], [[1.0, 0.0]]]
    sep, i, j = predicted_min_separation_planned(path, np.array([0.1]), obstacles_xy_m=np.array([[1.4, 0.0, 5.0]]))
    assert sep == pytest.approx(0.3) and (i, j) == (0, 1)
    assert predicted_min_separation_planned(path, np.array([0.1]))[0] == math.inf


def test_guard_uses_a_planned_prediction_when_given():
    guard = SeparationGuard(GuardConfig(safety_distance_m=0.5))
    pos = np.array([[-1.5, 0.0], [1.5, 0.0]])
    vel = np.array([[2.0, 0.0], [-2.0, 0.0]])
    # The straight line says collision, the plan says 1.6 m: fly on (both must agree).
    assert guard.update(0.0, pos, vel, planned=(1.6, 0, 1)).action is GuardAction.FLY
    # The plan says 0.3 m but the vehicles are moving apart (straight line: clear): fly on.
    assert guard.update(0.05, pos, -vel, planned=(0.3, 0, 1)).action is GuardAction.FLY
    d = guard.update(0.1, pos, vel, planned=(0.4, 0, 1))  # both come too close: hold
    assert d.action is GuardAction.HOLD and d.changed and "0.40 m" in d.reason


def test_a_lazy_planned_prediction_is_computed_only_when_the_decision_needs_it():
    guard = SeparationGuard(GuardConfig(safety_distance_m=0.5))
    pos = np.array([[-1.5, 0.0], [1.5, 0.0]])
    vel = np.array([[2.0, 0.0], [-2.0, 0.0]])
    calls = []

    def plan(value):
        return lambda: calls.append(value) or (value, 0, 1)

    assert guard.update(0.0, pos, -vel, planned=plan(0.3)).action is GuardAction.FLY  # moving apart: not needed
    assert calls == []
    assert guard.update(0.05, pos, vel, planned=plan(1.6)).action is GuardAction.FLY  # closing: the plan decides
    assert calls == [1.6]
    d = guard.update(0.1, pos, vel, planned=plan(0.4))
    assert d.action is GuardAction.HOLD and calls == [1.6, 0.4]
    guard.update(0.15, pos, vel, planned=plan(9.0))  # holding: the plan is not consulted
    assert calls == [1.6, 0.4]


def test_path_separation_equals_the_numpy_argmin_form():
    def numpy_form(path, margin):  # the same closest approach in NumPy (argmin over the plan)
        S, m = path.shape[1], path.shape[2]
        diff = path[:, :, :, None, :] - path[:, :, None, :, :]
        d = np.min(np.hypot(diff[..., 0], diff[..., 1]), axis=0) - margin[:, :, None] - margin[:, None, :]
        d[:, np.arange(m), np.arange(m)] = np.inf
        flat = d.reshape(S, -1).argmin(axis=1)
        i, j = np.divmod(flat, m)
        return d.reshape(S, -1)[np.arange(S), flat], np.minimum(i, j), np.maximum(i, j)

    rng = np.random.default_rng(1)
    for _ in range(800):
        k, S, m = (int(x) for x in (rng.integers(1, 12), rng.integers(1, 6), rng.integers(2, 7)))
        path = rng.normal(0.0, 3.0, (k, S, m, 2))
        margin = np.abs(rng.normal(0.0, 0.3, (S, m)))
        if rng.random() < 0.3:  # ties
            path, margin = np.round(path), np.round(margin, 1)
        if rng.random() < 0.05:
            path[rng.integers(k), rng.integers(S), rng.integers(m), 0] = np.nan
        for got, want in zip(grouped_path_separation(path, margin), numpy_form(path, margin)):
            np.testing.assert_array_equal(got, want)


def test_planned_separation_of_one_formation_is_the_numpy_argmin_form():
    """The planned separation of one formation (the grouped kernel with one formation) is the NumPy
    argmin form over the path with the obstacles appended, a non-finite figure not judged."""

    def numpy_form(path, margin, obstacles):
        if obstacles is not None and len(obstacles):
            path = np.concatenate([path, np.broadcast_to(obstacles, (path.shape[0], *obstacles.shape))], axis=1)
            margin = np.concatenate([margin, np.zeros(len(obstacles))])
        n = path.shape[1]
        if n < 2:
            return math.inf, -1, -1
        diff = path[:, :, None, :] - path[:, None, :, :]
        d = np.min(np.hypot(diff[..., 0], diff[..., 1]), axis=0) - margin[:, None] - margin[None, :]
        d[np.diag_indices(n)] = np.inf
        d = np.where(np.isfinite(d), d, np.inf)
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        return float(d[i, j]), int(min(i, j)), int(max(i, j))

    rng = np.random.default_rng(2)
    nan_cases = 0
    for _ in range(600):
        k, n, o = (int(x) for x in (rng.integers(1, 12), rng.integers(0, 6), rng.integers(0, 3)))
        path = rng.normal(0.0, 3.0, (k, n, 2))
        margin = np.abs(rng.normal(0.0, 0.3, n))
        obstacles = rng.normal(0.0, 3.0, (o, 2)) if o else None
        if rng.random() < 0.3:  # ties
            path, margin = np.round(path), np.round(margin, 1)
        if n and rng.random() < 0.1:
            path[rng.integers(k), rng.integers(n), 0] = np.nan
            nan_cases += 1
        assert predicted_min_separation_planned(path, margin, obstacles) == numpy_form(path, margin, obstacles)
    assert nan_cases > 10
