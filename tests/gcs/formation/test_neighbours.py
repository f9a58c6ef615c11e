"""The neighbour rules (SPEC §5, thesis §4.1), compiled in gcs.formation.neighbours: the nearest two
and the ring by bearing, against their NumPy forms in the oracle."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.formation.neighbours import angular_neighbours, grouped_nearest_neighbours, nearest_neighbours, two_smallest
from gcs.formation.params import uniform_circle_xy_m
from tests.gcs.formation import oracle
from tests.gcs.formation.oracle import KDTREE_MIN_N


@pytest.mark.parametrize("nearest", [nearest_neighbours, oracle.nearest_neighbours], ids=["core", "oracle"])
def test_nearest_neighbours_small_cases(nearest):
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [10.0, 0.0]])
    nb = nearest(pos, np.ones(4, bool))
    assert nb.tolist() == [[1, 2], [0, 2], [1, 0], [2, 1]]
    # Two active: one neighbour each; one active: none; inactive rows: none.
    active = np.array([True, False, False, True])
    nb = nearest(pos, active)
    assert nb.tolist() == [[3, -1], [-1, -1], [-1, -1], [0, -1]]
    nb = nearest(pos, np.array([False, True, False, False]))
    assert np.all(nb == -1)


@pytest.mark.parametrize("nearest", [nearest_neighbours, oracle.nearest_neighbours], ids=["core", "oracle"])
def test_kdtree_neighbours_match_brute_force(nearest):
    """Above KDTREE_MIN_N masses the oracle searches a k-d tree and the core a compiled brute force:
    both are the head of the sorted distances."""
    rng = np.random.default_rng(7)
    n = 4 * KDTREE_MIN_N
    pos = rng.uniform(-50.0, 50.0, (n, 2))
    active = rng.random(n) > 0.2
    nb_tree = nearest(pos, active)
    idx = np.flatnonzero(active)
    d = np.linalg.norm(pos[idx][:, None] - pos[idx][None], axis=2)
    np.fill_diagonal(d, np.inf)
    brute = idx[np.argsort(d, axis=1)[:, :2]]
    assert np.array_equal(nb_tree[idx], brute)
    assert np.all(nb_tree[~active] == -1)
    assert n > KDTREE_MIN_N


@pytest.mark.parametrize("angular", [angular_neighbours, oracle.angular_neighbours], ids=["core", "oracle"])
def test_angular_neighbours_form_a_ring(angular):
    ring = uniform_circle_xy_m(6, 3.0, phase_rad=0.1)
    perm = np.array([3, 0, 5, 1, 4, 2])
    nb = angular(ring[perm], np.ones(6, bool), (0.0, 0.0))
    inv = np.argsort(perm)  # position in perm of original index
    for row, orig in enumerate(perm):
        expected = {inv[(orig - 1) % 6], inv[(orig + 1) % 6]}
        assert set(nb[row].tolist()) == expected


def test_the_core_neighbour_rules_are_the_oracle_s_with_lost_vehicles():
    """Random formations with inactive masses and ties: the compiled rules give the oracle's indices."""
    rng = np.random.default_rng(11)
    for _ in range(300):
        n = int(rng.integers(1, 10))
        pos = np.round(rng.uniform(-3.0, 3.0, (n, 2)))  # integer grid: many distance and bearing ties
        active = rng.random(n) > 0.3
        target = (0.5, 0.25)
        assert np.array_equal(nearest_neighbours(pos, active), oracle.nearest_neighbours(pos, active)), pos
        assert np.array_equal(angular_neighbours(pos, active, target), oracle.angular_neighbours(pos, active, target))


def test_two_smallest_is_the_head_of_a_stable_argsort():
    rng = np.random.default_rng(0)
    for _ in range(3000):
        m = int(rng.integers(2, 9))
        d = rng.integers(0, 4, m).astype(float)  # many ties
        d[rng.random(m) < 0.2] = np.inf
        if rng.random() < 0.1:
            d[rng.integers(m)] = np.nan
        order = np.argsort(d, kind="stable")
        assert two_smallest(d) == (order[0], order[1]), d


def test_grouped_nearest_neighbours_are_each_formation_s():
    rng = np.random.default_rng(12)
    pos = rng.uniform(-5.0, 5.0, (4, 7, 2))
    active = rng.random((4, 7)) > 0.2
    grouped = grouped_nearest_neighbours(pos, active)
    assert grouped.shape == (4, 7, 2)
    for k in range(4):
        np.testing.assert_array_equal(grouped[k], oracle.nearest_neighbours(pos[k], active[k]))
    assert np.any(grouped[active] >= 0)
