"""Formation metrics (gcs.formation.metrics): one formation's and the grouped ones, against a NumPy
restatement of their definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.formation.metrics import formation_metrics, grouped_metrics, grouped_min_distance
from gcs.formation.params import d_near_m
from gcs.formation.safety import grouped_predicted_separation, predicted_min_separation


def _numpy_metrics(p, target, d_targ, v):
    """The definitions, over a (m, 2) formation: radius error, spacing error over each mass's two
    nearest (by sorting its distances), minimum pair distance, largest speed."""
    m = len(p)
    radius = np.max(np.abs(np.linalg.norm(p - np.asarray(target)[None], axis=1) - d_targ))
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.fill_diagonal(d, np.inf)
    near = np.sort(d, axis=1)[:, : min(2, m - 1)]
    spacing = np.max(np.abs(near - d_near_m(d_targ, m))) if m >= 2 else 0.0
    min_sep = d.min() if m >= 2 else math.inf
    speed = np.max(np.linalg.norm(v, axis=1))
    return radius, spacing, min_sep, speed


@pytest.mark.parametrize("n", [1, 2, 3, 5, 60])
def test_formation_metrics_are_their_definitions(n):
    """Radius, spacing (two nearest), separation and speed of the active vehicles, any size
    (60: more than the oracle's k-d tree threshold), lost vehicles left out."""
    rng = np.random.default_rng(n)
    pos = rng.uniform(-6.0, 6.0, (n + 2, 2))
    vel = rng.uniform(-1.0, 1.0, (n + 2, 2))
    active = np.ones(n + 2, bool)
    active[rng.choice(n + 2, 2, replace=False)] = False
    fm = formation_metrics(pos, (0.3, -0.2), 2.5, active=active, vel_xy_mps=vel)
    radius, spacing, min_sep, speed = _numpy_metrics(pos[active], (0.3, -0.2), 2.5, vel[active])
    assert fm.n_active == n and fm.d_near_m == d_near_m(2.5, n)
    assert fm.radius_error_m == pytest.approx(radius, abs=1e-12)
    assert fm.spacing_error_m == pytest.approx(spacing, abs=1e-12)
    assert fm.min_separation_m == pytest.approx(min_sep, abs=1e-12)
    assert fm.max_speed_mps == pytest.approx(speed, abs=1e-12)
    assert math.isnan(formation_metrics(pos, (0.3, -0.2), 2.5, active=active).max_speed_mps)
    none = formation_metrics(pos, (0.3, -0.2), 2.5, active=np.zeros(n + 2, bool))
    assert none.n_active == 0 and math.isinf(none.min_separation_m)


def test_grouped_metrics_and_separations_equal_gcs():
    rng = np.random.default_rng(5)
    pos = rng.uniform(-4, 4, (5, 4, 3))
    vel = rng.uniform(-1, 1, (5, 4, 3))
    radius, spacing, separation, speed = grouped_metrics(pos[..., :2], vel[..., :2], (0.2, 0.1), 2.0)
    sep = grouped_predicted_separation(pos, vel, 1.0)
    dmin = grouped_min_distance(pos)
    for k in range(5):
        fm = formation_metrics(pos[k, :, :2], (0.2, 0.1), 2.0, vel_xy_mps=vel[k, :, :2])
        assert radius[k] == pytest.approx(fm.radius_error_m, abs=1e-12)
        assert spacing[k] == pytest.approx(fm.spacing_error_m, abs=1e-12)
        assert speed[k] == pytest.approx(fm.max_speed_mps, abs=1e-12)
        assert separation[k] == pytest.approx(fm.min_separation_m, abs=1e-12)
        assert separation[k] == pytest.approx(
            np.linalg.norm(pos[k][:, None, :2] - pos[k][None, :, :2], axis=2)[np.triu_indices(4, 1)].min(), abs=1e-12
        )
        assert sep[k] == pytest.approx(predicted_min_separation(pos[k], vel[k], 1.0)[0], abs=1e-12)
        d = np.linalg.norm(pos[k][:, None] - pos[k][None], axis=2)
        assert dmin[k] == pytest.approx(d[np.triu_indices(4, 1)].min(), abs=1e-12)
