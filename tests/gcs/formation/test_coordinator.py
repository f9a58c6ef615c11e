"""Tests of the virtual-structure coordinator (SPEC §5, thesis §4).

All runs are seeded and deterministic; dt is 0.02 s (50 Hz) unless stated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from gcs.formation.convergence import is_converged
from gcs.formation.coordinator import Coordinator, CoordinatorState, formation_reference
from gcs.formation.law import Stage
from gcs.formation.metrics import formation_metrics
from gcs.formation.params import (
    REPEL_BRAKE_DECEL_FRACTION,
    REPEL_STOP_FRACTION,
    CoordinatorParams,
    NeighbourRule,
    TargetDamper,
    d_near_m,
    uniform_circle_xy_m,
)
from gcs.formation.profile import quintic_profile
from tests.gcs.formation.oracle import close_pairs, coordinator_step, repulsion_force, spring_law

DT_S = 0.02
METRICS_EVERY = 5  # convergence checked every 0.1 s
TARGET = (0.0, 0.0)
THESIS_3 = [(5.0, 0.0), (5.0, -5.0), (-5.0, -5.0)]
THESIS_5 = [(5.0, 0.0), (5.0, 5.0), (0.0, 5.0), (-5.0, 0.0), (0.0, -5.0)]

#: Minimum separation of virtual masses the tests hold the default law to, m,
#: from random starts spaced >= 2 m apart (measured minimum over the seeded
#: starts below: 0.38 m; the law itself has no separation guarantee).
SAFETY_DISTANCE_RANDOM_M = 0.3
#: ... and from the random starts of n = 3, 4 (measured minimum 0.97 m).
SAFETY_DISTANCE_SMALL_N_M = 0.5

#: The coordinator configuration for arbitrary starts (not the thesis's literal
#: law): neighbours by bearing around T and a 1 m repulsion zone. See
#: docs/coordinator.md for why and for the sweep behind the safety distance.
ROBUST = CoordinatorParams(neighbour_rule=NeighbourRule.ANGULAR, d_repel_m=1.0, k_repel=40.0, c_repel=20.0)
#: The safety distance ROBUST is held to from random starts >= 2 m apart,
#: n = 3..12 (measured minimum over bench/coordinator.py's sweep: see docs/coordinator.md).
SAFETY_DISTANCE_ROBUST_M = 0.5


@dataclass
class RunLog:
    pos: np.ndarray  # (steps + 1, n, 2)
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray  # (steps, n, 2)
    min_separation_m: float
    converged_at_s: float | None  # start of the final converged stretch
    final: object  # FormationMetrics
    coordinator: Coordinator


def simulate(
    start,
    params=CoordinatorParams(),
    duration_s=60.0,
    dt_s=DT_S,
    target=TARGET,
    coordinator=None,
    stop_after_converged_s=None,
):
    """Step the coordinator for ``duration_s`` (or until it has stayed converged
    for ``stop_after_converged_s``); the arrays then end at the last step taken."""
    c = coordinator if coordinator is not None else Coordinator(params, np.asarray(start, float))
    steps = int(round(duration_s / dt_s))
    n = c.n
    pos = np.empty((steps + 1, n, 2))
    vel = np.empty_like(pos)
    acc = np.empty_like(pos)
    jerk = np.empty((steps, n, 2))
    pos[0], vel[0], acc[0] = c.state.pos_xy_m, c.state.vel_xy_mps, c.state.acc_xy_mps2
    conv_at = None
    m = None
    for k in range(steps):
        st = c.step(dt_s, target)
        pos[k + 1], vel[k + 1], acc[k + 1] = st.pos_xy_m, st.vel_xy_mps, st.acc_xy_mps2
        jerk[k] = c.last_jerk_xy_mps3
        if (k + 1) % METRICS_EVERY == 0 or k + 1 == steps:
            m = formation_metrics(st.pos_xy_m, target, c.params.d_targ, active=st.active, vel_xy_mps=st.vel_xy_mps)
            if is_converged(m):
                if conv_at is None:
                    conv_at = (k + 1) * dt_s
            else:
                conv_at = None
            if (
                stop_after_converged_s is not None
                and conv_at is not None
                and (k + 1) * dt_s - conv_at >= stop_after_converged_s
            ):
                pos, vel, acc, jerk = pos[: k + 2], vel[: k + 2], acc[: k + 2], jerk[: k + 1]
                break
    act = c.state.active
    if act.sum() >= 2:
        p_act = pos[:, act]
        iu = np.triu_indices(int(act.sum()), 1)
        min_sep = float(np.linalg.norm(p_act[:, iu[0]] - p_act[:, iu[1]], axis=2).min())
    else:
        min_sep = math.inf
    return RunLog(pos, vel, acc, jerk, min_sep, conv_at, m, c)


def random_start(rng: np.random.Generator, n: int, spacing_m: float = 2.0, half_width_m: float = 10.0):
    """n points uniform in a square around T, pairwise >= spacing_m apart (bounded tries)."""
    pts: list[np.ndarray] = []
    for _ in range(10_000):
        if len(pts) == n:
            break
        q = rng.uniform(-half_width_m, half_width_m, 2)
        if all(np.linalg.norm(q - r) >= spacing_m for r in pts):
            pts.append(q)
    assert len(pts) == n
    return np.array(pts)


def norms(a: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a, axis=-1)


# ---------------------------------------------------------------------------
# Parameters


def test_params_defaults_are_table_5_1():
    p = CoordinatorParams()
    assert (p.m_v, p.c_coord, p.d_coord, p.k_targ, p.c_targ, p.d_targ) == (1.0, 5.0, 1.0, 10.0, 3.5, 2.0)
    assert (p.k_far, p.k_near, p.alpha, p.gamma) == (10.0, 2.0, 10.0, 0.5)
    assert p.d_break is None and p.d_break_m == pytest.approx(3.0)
    assert p.with_changes(d_targ=4.0).d_break_m == pytest.approx(6.0)
    assert p.with_changes(d_break=2.5).d_break_m == 2.5
    assert (p.v_max_mps, p.a_max_mps2) == (2.0, 3.0)
    assert p.damper is TargetDamper.FULL and p.neighbour_rule is NeighbourRule.NEAREST


@pytest.mark.parametrize(
    "field, value",
    [
        ("m_v", 0.0),
        ("c_coord", -1.0),
        ("d_coord", 0.0),
        ("k_targ", -2.0),
        ("c_targ", float("nan")),
        ("d_targ", 0.0),
        ("k_far", -0.1),
        ("k_near", float("inf")),
        ("alpha", 0.0),
        ("gamma", -0.5),
        ("d_break", 0.0),
        ("v_max_mps", 0.0),
        ("a_max_mps2", -3.0),
        ("j_max_mps3", 0.0),
        ("accel_time_constant_s", -0.1),
        ("damper", "full"),
        ("neighbour_rule", "nearest"),
        ("k_targ", "10"),
    ],
)
def test_params_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CoordinatorParams(**{field: value})


def test_d_near_is_the_chord_of_eq_4_4():
    assert d_near_m(2.0, 1) == 0.0
    assert d_near_m(2.0, 2) == pytest.approx(4.0)
    assert d_near_m(2.0, 3) == pytest.approx(2.0 * math.sqrt(3.0))  # 3.46
    assert d_near_m(2.0, 4) == pytest.approx(2.0 * math.sqrt(2.0))
    assert d_near_m(2.0, 6) == pytest.approx(2.0)
    for n in range(2, 13):
        ring = uniform_circle_xy_m(n, 2.0)
        assert np.linalg.norm(ring[1] - ring[0]) == pytest.approx(d_near_m(2.0, n))


# ---------------------------------------------------------------------------
# Neighbours


# ---------------------------------------------------------------------------
# Equilibria and convergence


@pytest.mark.parametrize("n", range(1, 13))
def test_uniform_circle_is_an_equilibrium(n):
    p = CoordinatorParams()
    start = uniform_circle_xy_m(n, p.d_targ, TARGET, phase_rad=0.3)
    acc_c, acc_t, info = spring_law(start, np.zeros((n, 2)), np.ones(n, bool), p, TARGET)
    # Residual from the sigmoid's tail (s ~ 3e-7 at d_iT = d_targ), not zero exactly.
    assert np.max(norms(acc_c + acc_t)) < 1e-4
    assert np.all(info.stage == int(Stage.NEAR))
    run = simulate(start, p, duration_s=10.0)
    assert np.max(norms(run.pos - start[None])) < 1e-4
    assert np.max(norms(run.vel)) < 1e-4
    assert run.final.radius_error_m < 1e-4 and run.final.spacing_error_m < 1e-4


@pytest.mark.parametrize("n", range(1, 13))
def test_perturbed_circle_returns_to_uniform(n):
    rng = np.random.default_rng(100 + n)
    p = CoordinatorParams()
    start = uniform_circle_xy_m(n, p.d_targ) + rng.uniform(-0.3, 0.3, (n, 2))
    # n = 2 is degenerate (d_near is the diameter: the restoring force of the
    # bearing difference is cubic), so it converges slowly.
    run = simulate(start, p, duration_s=120.0 if n == 2 else 30.0)
    assert run.converged_at_s is not None, run.final
    assert run.final.radius_error_m < 0.01 and run.final.spacing_error_m < 0.01


def test_thesis_three_vehicles_converge_with_full_damper():
    run = simulate(THESIS_3, CoordinatorParams(), duration_s=60.0)
    radii = norms(run.pos[-1])
    spacing = norms(run.pos[-1][:, None] - run.pos[-1][None])[np.triu_indices(3, 1)]
    assert np.allclose(radii, 2.00, atol=0.01)
    assert np.allclose(spacing, 3.46, atol=0.01)
    assert run.converged_at_s is not None and run.converged_at_s < 45.0
    assert run.min_separation_m > 1.3


def test_thesis_three_vehicles_do_not_settle_with_radial_damper():
    """SPEC §5: the radial target damper leaves rigid rotation about T undamped."""
    run = simulate(THESIS_3, CoordinatorParams(damper=TargetDamper.RADIAL), duration_s=60.0)
    x, v = run.pos, run.vel
    ang_mom = x[..., 0] * v[..., 1] - x[..., 1] * v[..., 0]  # (steps, n) about T
    last_20_s = slice(-int(20.0 / DT_S), None)
    assert run.converged_at_s is None
    assert np.min(norms(v[last_20_s])) > 0.5  # still moving fast at the end
    assert np.min(np.abs(ang_mom[last_20_s].sum(axis=1))) > 3.0  # spinning, not decaying
    assert run.final.spacing_error_m > 0.05  # wrong spacing (spun out)
    # (test_thesis_three_vehicles_converge_with_full_damper: at rest by then.)


def test_thesis_five_vehicles_converge_in_about_20_s():
    run = simulate(THESIS_5, CoordinatorParams(), duration_s=60.0)
    assert run.converged_at_s is not None and 15.0 < run.converged_at_s < 35.0
    assert run.final.radius_error_m < 0.01 and run.final.spacing_error_m < 0.01
    assert run.final.d_near_m == pytest.approx(2.351, abs=1e-3)
    assert run.min_separation_m > 1.3


@pytest.mark.slow
@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("seed", range(4))
def test_random_starts_converge_small_n(n, seed):
    start = random_start(np.random.default_rng(seed * 100 + n), n)
    run = simulate(start, CoordinatorParams(), duration_s=45.0, stop_after_converged_s=2.0)
    assert run.converged_at_s is not None, run.final
    assert run.final.radius_error_m < 0.01 and run.final.spacing_error_m < 0.01
    assert run.min_separation_m > SAFETY_DISTANCE_SMALL_N_M


@pytest.mark.slow
@pytest.mark.parametrize("n", range(3, 9))
def test_random_starts_keep_separation(n):
    """The literal SPEC §5 law (no repulsion) has no separation guarantee; this is
    what it measured. The robust configuration's stronger claim is tested above."""
    for seed in range(2):
        start = random_start(np.random.default_rng(seed * 100 + n), n)
        run = simulate(start, CoordinatorParams(), duration_s=25.0)
        assert run.min_separation_m > SAFETY_DISTANCE_RANDOM_M, (n, seed)


@pytest.mark.slow
@pytest.mark.parametrize("n", range(3, 13))
def test_random_starts_converge_and_keep_the_safety_distance_with_the_robust_rule(n):
    """From random starts (>= 2 m apart, in a 20 m square around T) the
    masses converge to the uniform circle (radius and spacing errors < 1 cm, at
    rest) and no two ever come closer than SAFETY_DISTANCE_ROBUST_M."""
    seeds = range(3) if n <= 8 else range(1)  # bench/coordinator_random_starts.py sweeps 20 per n
    for seed in seeds:
        start = random_start(np.random.default_rng(seed * 100 + n), n)
        run = simulate(start, ROBUST, duration_s=80.0, stop_after_converged_s=2.0)
        assert run.converged_at_s is not None, (n, seed, run.final)
        assert run.final.radius_error_m < 0.01 and run.final.spacing_error_m < 0.01, (n, seed)
        assert run.min_separation_m > SAFETY_DISTANCE_ROBUST_M, (n, seed, run.min_separation_m)


def test_robust_rule_escapes_the_arc_that_traps_the_nearest_rule():
    start = random_start(np.random.default_rng(0 * 100 + 5), 5)  # the arc-trap start below
    run = simulate(start, ROBUST, duration_s=60.0, stop_after_converged_s=2.0)
    assert run.converged_at_s is not None and run.final.spacing_error_m < 0.01
    bearings = np.sort(np.degrees(np.arctan2(run.pos[-1][:, 1], run.pos[-1][:, 0])))
    gaps = np.diff(np.r_[bearings, bearings[0] + 360.0])
    assert np.max(np.abs(gaps - 72.0)) < 1.0


def test_stacked_masses_at_one_bearing_separate_with_repulsion():
    """Two masses on one bearing at different radii are ambiguous for the ANGULAR
    rule (their order flips every step); without repulsion this start stalls, the
    repulsion zone lets them pass."""
    start = random_start(np.random.default_rng(0 * 100 + 4), 4)
    angular_only = ROBUST.with_changes(d_repel_m=0.0)
    stalled = simulate(start, angular_only, duration_s=40.0)
    assert stalled.converged_at_s is None and stalled.min_separation_m < SAFETY_DISTANCE_ROBUST_M
    run = simulate(start, ROBUST, duration_s=60.0, stop_after_converged_s=2.0)
    assert run.converged_at_s is not None and run.min_separation_m > SAFETY_DISTANCE_ROBUST_M


def test_repulsion_pushes_only_inside_its_zone_and_conserves_momentum():
    p = CoordinatorParams(d_repel_m=1.0, k_repel=40.0, c_repel=10.0)
    pos = np.array([[0.0, 0.0], [0.6, 0.0], [5.0, 5.0]])
    still = repulsion_force(pos, np.zeros((3, 2)), np.ones(3, bool), p)
    assert still[0] == pytest.approx([-40.0 * 0.4, 0.0]) and still[1] == pytest.approx([40.0 * 0.4, 0.0])
    assert np.all(still[2] == 0.0)  # outside every zone
    assert np.allclose(still.sum(axis=0), 0.0)  # equal and opposite
    closing = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]])  # closing speed 2 m/s
    f_c = repulsion_force(pos, closing, np.ones(3, bool), p)
    # The brake acts on the closing speed above the braking curve (a_b = a_max / 3,
    # stopping at 0.75 d_repel): v_allow = sqrt(2 a_b (0.6 - 0.75 d_repel)) = 0 here.
    v_allow = math.sqrt(
        2.0 * REPEL_BRAKE_DECEL_FRACTION * p.a_max_mps2 * max(0.6 - REPEL_STOP_FRACTION * p.d_repel_m, 0.0)
    )
    assert f_c[0, 0] == pytest.approx(-40.0 * 0.4 - 10.0 * (2.0 - v_allow))
    near = np.array([[0.0, 0.0], [0.95, 0.0], [50.0, 50.0]])
    slow = repulsion_force(near, 0.1 * closing, np.ones(3, bool), p)  # 0.2 m/s: below the curve
    assert slow[0, 0] == pytest.approx(-40.0 * 0.05)
    far = np.array([[0.0, 0.0], [1.5, 0.0], [50.0, 50.0]])
    rushing = repulsion_force(far, closing, np.ones(3, bool), p)  # outside the zone, 2 m/s > 1.22: brakes
    assert rushing[0, 0] < 0.0 and rushing[1, 0] == pytest.approx(-rushing[0, 0])
    assert np.all(repulsion_force(far, 0.5 * closing, np.ones(3, bool), p) == 0.0)  # 1 m/s: allowed
    f_s = repulsion_force(pos, -closing, np.ones(3, bool), p)  # separating: spring only
    assert f_s[0, 0] == pytest.approx(-40.0 * 0.4)
    inactive = repulsion_force(pos, np.zeros((3, 2)), np.array([True, False, True]), p)
    assert np.all(inactive == 0.0)
    assert np.all(repulsion_force(pos, np.zeros((3, 2)), np.ones(3, bool), CoordinatorParams()) == 0.0)


@pytest.mark.parametrize("n", [4, 12, 60])
def test_repulsion_is_zero_on_the_uniform_circle_and_close_pairs_match_brute_force(n):
    p = CoordinatorParams(d_repel_m=0.99 * d_near_m(2.0, n))
    ring = uniform_circle_xy_m(n, 2.0, TARGET, phase_rad=0.1)
    assert np.all(repulsion_force(ring, np.zeros((n, 2)), np.ones(n, bool), p) == 0.0)
    rng = np.random.default_rng(n)
    pts = rng.uniform(-3.0, 3.0, (n, 2))
    active = rng.random(n) > 0.1
    got = {tuple(r) for r in close_pairs(pts, active, 2.5).tolist()}
    want = {
        (i, j)
        for i in range(n)
        for j in range(i + 1, n)
        if active[i] and active[j] and np.linalg.norm(pts[i] - pts[j]) < 2.5
    }
    assert got == want and len(want) > 0


def test_nearest_rule_can_settle_in_an_arc_and_angular_rule_does_not():
    """Known property of the two-nearest-neighbour law (not a bug of this code):
    for n >= 5 it has stable non-uniform equilibria, an arc with a gap whose end
    masses bond to the same side. The ANGULAR rule (a ring about T) avoids it."""
    start = random_start(np.random.default_rng(0 * 100 + 5), 5)
    nearest = simulate(start, CoordinatorParams(), duration_s=60.0)
    assert nearest.final.max_speed_mps < 1e-3  # at rest ...
    assert nearest.final.spacing_error_m > 0.3  # ... but not uniform
    bearings = np.sort(np.degrees(np.arctan2(nearest.pos[-1][:, 1], nearest.pos[-1][:, 0])))
    gaps = np.diff(np.r_[bearings, bearings[0] + 360.0])
    assert gaps.max() > 120.0  # the arc's gap (uniform would be 72 deg)
    angular = simulate(start, CoordinatorParams(neighbour_rule=NeighbourRule.ANGULAR), duration_s=60.0)
    assert angular.converged_at_s is not None
    assert angular.final.spacing_error_m < 0.01


def test_dropping_a_vehicle_respaces_the_rest_and_readding_restores():
    p = CoordinatorParams()
    c = Coordinator(p, uniform_circle_xy_m(6, p.d_targ))
    assert c.d_near_m == pytest.approx(2.0)
    c.drop(2)
    assert c.n_active == 5 and c.d_near_m == pytest.approx(d_near_m(2.0, 5))
    frozen = c.state.pos_xy_m[2].copy()
    run = simulate(None, coordinator=c, duration_s=40.0)
    assert run.final.n_active == 5
    assert run.final.d_near_m == pytest.approx(2.351, abs=1e-3)
    assert run.final.radius_error_m < 0.01 and run.final.spacing_error_m < 0.01
    assert np.array_equal(c.state.pos_xy_m[2], frozen)  # the lost mass stays put
    assert np.isnan(c.info.s[2]) and c.info.stage[2] == 0
    assert 2 not in c.info.neighbours[c.state.active]
    # Re-add it outside the circle: six again, uniform again.
    c.add(2, (6.0, -3.0, 4.0))
    assert c.n_active == 6
    run = simulate(None, coordinator=c, duration_s=60.0)
    assert run.final.n_active == 6 and run.final.spacing_error_m < 0.01 and run.final.radius_error_m < 0.01


def test_single_vehicle_goes_to_the_circle_and_follows_a_moving_target():
    p = CoordinatorParams()
    c = Coordinator(p, [(8.0, 3.0, 0.0)])
    run = simulate(None, coordinator=c, duration_s=30.0)
    assert run.final.radius_error_m < 0.01
    assert np.isinf(run.final.min_separation_m)
    # Target moving east at 0.5 m/s: the full damper makes the mass match its velocity.
    target = np.array([0.0, 0.0])
    for _ in range(int(40.0 / DT_S)):
        target = target + np.array([0.5, 0.0]) * DT_S
        c.step(DT_S, target, (0.5, 0.0))
    assert np.allclose(c.state.vel_xy_mps[0], [0.5, 0.0], atol=0.01)
    assert abs(np.linalg.norm(c.state.pos_xy_m[0] - target) - p.d_targ) < 0.05


# ---------------------------------------------------------------------------
# Flyable references


@pytest.mark.parametrize("case", ["thesis5", "random8", "thesis3_radial"])
def test_limits_hold_and_references_are_self_consistent(case):
    p = CoordinatorParams()
    if case == "thesis5":
        start = THESIS_5
    elif case == "random8":
        start = random_start(np.random.default_rng(801), 8)
    else:
        start, p = THESIS_3, p.with_changes(damper=TargetDamper.RADIAL)
    run = simulate(start, p, duration_s=40.0)
    tol = 1e-9
    assert np.max(norms(run.vel)) <= p.v_max_mps + tol
    assert np.max(norms(run.acc)) <= p.a_max_mps2 + tol
    assert np.max(norms(run.jerk)) <= p.j_max_mps3 + tol
    # The limits are actually reached in these scenarios (they do something).
    assert np.max(norms(run.vel)) > 0.8 * p.v_max_mps
    assert np.max(norms(run.acc)) > 0.9 * p.a_max_mps2
    # Acceleration is the derivative of velocity, velocity of position.
    dt = DT_S
    a_fd = np.diff(run.acc, axis=0) / dt
    assert np.max(norms(a_fd)) <= p.j_max_mps3 + 1e-6
    assert np.allclose(a_fd, run.jerk, atol=1e-9)
    v_cd = (run.pos[2:] - run.pos[:-2]) / (2 * dt)
    assert np.max(norms(v_cd - run.vel[1:-1])) <= p.j_max_mps3 * dt**2 / 6 + 1e-9
    acc_cd = (run.vel[2:] - run.vel[:-2]) / (2 * dt)
    assert np.max(norms(acc_cd - run.acc[1:-1])) <= p.j_max_mps3 * dt / 2 + 1e-9


def test_law_is_far_beyond_the_limits_at_the_thesis_start():
    """Why the limits exist (SPEC §5): the raw law asks for >100 m/s^2 at t = 0."""
    p = CoordinatorParams()
    x = np.array(THESIS_3)
    acc_c, acc_t, _ = spring_law(x, np.zeros_like(x), np.ones(3, bool), p, TARGET)
    assert np.max(norms(acc_c + acc_t)) > 100.0
    r = coordinator_step(CoordinatorState.at_rest(x), p, DT_S, TARGET)
    assert np.max(norms(r.state.acc_xy_mps2)) <= p.j_max_mps3 * DT_S + 1e-12  # jerk-limited first step


def test_speed_limit_holds_for_a_fast_readded_vehicle_and_odd_dt():
    p = CoordinatorParams(v_max_mps=1.0, a_max_mps2=2.0, j_max_mps3=4.0)
    c = Coordinator(p, uniform_circle_xy_m(4, 2.0))
    c.add(1, (20.0, 20.0), vel_enu_mps=(5.0, 0.0))  # clipped to v_max
    assert np.linalg.norm(c.state.vel_xy_mps[1]) == pytest.approx(1.0)
    speeds = []
    for dt in [0.013, 0.05, 0.1] * 200:
        c.step(dt, TARGET)
        speeds.append(np.max(norms(c.state.vel_xy_mps)))
        assert np.max(norms(c.state.acc_xy_mps2)) <= p.a_max_mps2 + 1e-9
    assert max(speeds) <= p.v_max_mps + 1e-9


def test_step_rejects_bad_dt_and_does_not_mutate_state():
    st = CoordinatorState.at_rest(THESIS_3)
    before = st.copy()
    for bad in (0.0, -0.01, float("nan")):
        with pytest.raises(ValueError, match="dt_s"):
            coordinator_step(st, CoordinatorParams(), bad, TARGET)
    r = coordinator_step(st, CoordinatorParams(), DT_S, TARGET)
    assert np.array_equal(st.pos_xy_m, before.pos_xy_m) and np.array_equal(st.acc_xy_mps2, before.acc_xy_mps2)
    assert not np.array_equal(r.state.acc_xy_mps2, before.acc_xy_mps2)
    # The Coordinator (the compiled law) likewise.
    c = Coordinator(CoordinatorParams(), THESIS_3)
    for bad in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="dt_s"):
            c.step(bad, TARGET)
    assert np.array_equal(c.state.pos_xy_m, before.pos_xy_m) and np.array_equal(c.state.acc_xy_mps2, before.acc_xy_mps2)
    c.step(DT_S, TARGET)
    np.testing.assert_allclose(c.state.acc_xy_mps2, r.state.acc_xy_mps2, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------
# Altitude and the full reference


def test_quintic_profile_after_the_climb_is_the_polynomial_at_one_to_the_bit():
    # The float path's shortcut once u = 1 must give what the polynomials give there (the
    # array path evaluates them), signs of the zeros included: the setpoints are recorded.
    z0 = np.array([0.0, 1.0, 7.0, -0.25])
    for t_s in (8.0, 8.5, 1e6):
        fast = quintic_profile(t_s, z0, 5.0, 8.0)
        full = quintic_profile(np.array(t_s), z0, 5.0, 8.0)
        for a, b in zip(fast, full):
            assert np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))


def test_quintic_profile_endpoints_and_derivatives():
    z0 = np.array([0.0, 1.0, 7.0])
    z1 = 5.0
    T = 8.0
    z, zd, zdd = quintic_profile(0.0, z0, z1, T)
    assert np.allclose(z, z0) and np.allclose(zd, 0.0) and np.allclose(zdd, 0.0)
    z, zd, zdd = quintic_profile(T, z0, z1, T)
    assert np.allclose(z, 5.0) and np.allclose(zd, 0.0) and np.allclose(zdd, 0.0)
    z, zd, zdd = quintic_profile(T / 2, z0, z1, T)
    assert np.allclose(z, (z0 + z1) / 2)  # symmetric profile
    assert np.allclose(zd, 1.875 * (z1 - z0) / T)  # peak velocity 15/8 dz/T
    assert np.allclose(zdd, 0.0, atol=1e-12)
    # Held outside [0, T].
    z, zd, zdd = quintic_profile(-1.0, z0, z1, T)
    assert np.allclose(z, z0) and np.allclose(zd, 0.0)
    z, zd, zdd = quintic_profile(T + 3.0, z0, z1, T)
    assert np.allclose(z, 5.0) and np.allclose(zd, 0.0) and np.allclose(zdd, 0.0)
    # Derivatives match finite differences; monotone between ends.
    t = np.linspace(0.0, T, 4001)
    h = t[1] - t[0]
    z, zd, zdd = quintic_profile(t, 0.0, 5.0, T)
    assert np.allclose(np.gradient(z, h)[1:-1], zd[1:-1], atol=1e-5)
    assert np.allclose(np.gradient(zd, h)[1:-1], zdd[1:-1], atol=1e-4)
    assert np.all(np.diff(z) >= 0)
    with pytest.raises(ValueError, match="duration_s"):
        quintic_profile(1.0, 0.0, 5.0, 0.0)


def test_quintic_profile_of_one_float_is_the_array_result_bit_for_bit():
    """The setpoint loop's scalar path (Python floats) gives exactly what the array path gives."""
    z0 = np.array([0.0, 1.0, 7.0])
    for t in (-1.0, 0.0, 0.37, 2.5, 7.999, 8.0, 11.0):
        fast = quintic_profile(t, z0, 5.0, 8.0)
        slow = quintic_profile(np.array(t), z0, 5.0, 8.0)
        for a, b in zip(fast, slow):
            assert np.array_equal(a, b)


def test_formation_reference_combines_horizontal_state_altitude_and_yaw():
    p = CoordinatorParams()
    c = Coordinator(p, np.array([(5.0, 0.0, 0.1), (5.0, -5.0, 0.2), (-5.0, -5.0, 0.0)]))
    for _ in range(50):
        c.step(DT_S, TARGET)
    start_alt = np.array([0.1, 0.2, 0.0])
    ref = c.reference(quintic_profile(1.0, start_alt, 5.0, 10.0), yaw_enu_rad=0.7)
    z, zd, zdd = quintic_profile(1.0, start_alt, 5.0, 10.0)
    assert ref.pos_enu_m.shape == (3, 3) and ref.vel_enu_mps.shape == (3, 3) and ref.acc_enu_mps2.shape == (3, 3)
    assert np.array_equal(ref.pos_enu_m[:, :2], c.state.pos_xy_m)
    assert np.array_equal(ref.vel_enu_mps[:, :2], c.state.vel_xy_mps)
    assert np.array_equal(ref.acc_enu_mps2[:, :2], c.state.acc_xy_mps2)
    assert np.allclose(ref.pos_enu_m[:, 2], z) and np.allclose(ref.vel_enu_mps[:, 2], zd)
    assert np.allclose(ref.acc_enu_mps2[:, 2], zdd)
    assert np.allclose(ref.yaw_enu_rad, 0.7) and np.all(ref.yaw_rate_enu_radps == 0)
    # Stage info: at 1 s in, everyone is still far from T (stage i).
    assert np.all(ref.stage == int(Stage.FAR)) and np.all(ref.s > 0.99)
    assert np.allclose(ref.k_coord, p.k_far, atol=0.1) and np.allclose(ref.d_c_m, p.d_coord, atol=0.05)
    assert ref.neighbours.shape == (3, 2)
    # Holding the horizontal state (climb first) is just not stepping it.
    held = formation_reference(c.state, c.info, (5.0, 0.0, 0.0), np.array([0.0, 0.1, 0.2]))
    assert np.allclose(held.pos_enu_m[:, 2], 5.0) and np.allclose(held.yaw_enu_rad, [0.0, 0.1, 0.2])


def test_stage_switches_by_sigmoid_at_d_break_plus_gamma():
    p = CoordinatorParams()
    d = np.array([1.0, 3.0, 3.5, 4.0, 8.0])
    pos = np.column_stack([d * np.cos(np.arange(5)), d * np.sin(np.arange(5))])
    _, _, info = spring_law(pos, np.zeros((5, 2)), np.ones(5, bool), p, TARGET)
    s_expected = 1.0 / (1.0 + np.exp(p.alpha * (p.d_break_m - d + p.gamma)))
    assert np.allclose(info.s, s_expected)
    assert info.s[2] == pytest.approx(0.5)  # centre of the switch at d_break + gamma = 3.5 m
    dn = d_near_m(p.d_targ, 5)
    assert np.allclose(info.k_coord, p.k_near + (p.k_far - p.k_near) * s_expected)
    assert np.allclose(info.d_c_m, dn + (p.d_coord - dn) * s_expected)
    assert info.stage.tolist() == [Stage.NEAR, Stage.NEAR, Stage.FAR, Stage.FAR, Stage.FAR]


def test_coincident_masses_separate():
    p = CoordinatorParams()
    start = np.array([[4.0, 1.0], [4.0, 1.0], [-3.0, -3.0]])
    acc_c, _, info = spring_law(start, np.zeros((3, 2)), np.ones(3, bool), p, TARGET)
    assert np.all(np.isfinite(acc_c))
    # Both feel the same pull towards mass 2; their mutual spring (compressed to 0)
    # pushes 0 towards -x and 1 towards +x by k_coord d_c each.
    assert acc_c[1, 0] - acc_c[0, 0] == pytest.approx(2 * info.k_coord[0] * info.d_c_m[0])
    run = simulate(start, p, duration_s=45.0)
    assert run.converged_at_s is not None and run.final.spacing_error_m < 0.01


def test_dampers_oppose_relative_velocity():
    p = CoordinatorParams(k_targ=0.0 + 1e-9, k_far=0.0, k_near=0.0)
    pos = np.array([[3.0, 0.0], [3.0, 2.0]])
    vel = np.array([[0.0, 1.0], [0.0, 0.0]])  # mass 0 moving towards mass 1, tangentially to T
    acc_c, acc_t, _ = spring_law(pos, vel, np.ones(2, bool), p, TARGET)
    assert acc_c[0, 1] < 0 and acc_c[1, 1] > 0  # coordination damper resists the closing
    assert np.allclose(acc_t[0], [-p.c_targ * 0.0, -p.c_targ * 1.0], atol=1e-6)  # FULL: opposes all of it
    radial = p.with_changes(damper=TargetDamper.RADIAL)
    _, acc_t_r, _ = spring_law(pos, vel, np.ones(2, bool), radial, TARGET)
    assert np.allclose(acc_t_r[0], 0.0, atol=1e-6)  # tangential motion: radial damper blind to it
    vel_in = np.array([[-1.0, 0.0], [0.0, 0.0]])  # mass 0 moving towards T
    _, acc_t_r, _ = spring_law(pos, vel_in, np.ones(2, bool), radial, TARGET)
    assert acc_t_r[0, 0] > 0  # pushes back out: sign fixed w.r.t. thesis eq. 4.2


# ---------------------------------------------------------------------------
# Metrics


def test_formation_metrics_and_converged_predicate():
    ring = uniform_circle_xy_m(4, 2.0, (1.0, -1.0))
    m = formation_metrics(ring, (1.0, -1.0), 2.0, vel_xy_mps=np.zeros((4, 2)))
    assert m.radius_error_m < 1e-12 and m.spacing_error_m < 1e-12
    assert m.min_separation_m == pytest.approx(2.0 * math.sqrt(2.0))
    assert is_converged(m)
    moved = ring.copy()
    moved[0] += (0.05, 0.0)  # radially outwards by 5 cm (ring[0] is at bearing 0)
    m2 = formation_metrics(moved, (1.0, -1.0), 2.0, vel_xy_mps=np.zeros((4, 2)))
    assert m2.radius_error_m == pytest.approx(0.05)
    assert m2.spacing_error_m > 0.03
    assert not is_converged(m2) and is_converged(m2, radius_tol_m=0.06, spacing_tol_m=0.06)
    fast = formation_metrics(ring, (1.0, -1.0), 2.0, vel_xy_mps=np.full((4, 2), 0.1))
    assert not is_converged(fast) and is_converged(fast, speed_tol_mps=None)
    # Inactive vehicles are ignored and d_near follows the active count.
    active = np.array([True, True, True, True, False])
    five = np.vstack([ring, [[40.0, 40.0]]])
    m3 = formation_metrics(five, (1.0, -1.0), 2.0, active=active)
    assert m3.n_active == 4 and m3.radius_error_m < 1e-12 and math.isnan(m3.max_speed_mps)


@pytest.mark.parametrize("rule", [NeighbourRule.NEAREST, NeighbourRule.ANGULAR])
@pytest.mark.parametrize("repel", [False, True])
def test_stage_info_after_a_compiled_step_is_the_laws(rule, repel):
    """After a step, :attr:`Coordinator.info` comes from the kernel's stage quantities: the same
    numbers as the oracle's (the NumPy law), every step of a formation from far to near."""
    extra = {"d_repel_m": 1.0, "k_repel": 20.0, "c_repel": 4.0} if repel else {}
    params = CoordinatorParams(d_targ=2.0, neighbour_rule=rule, **extra)
    start = np.array(THESIS_5) * 1.6 + np.array([[0.0, 0.0], [0.3, -0.2], [0.0, 0.0], [0.1, 0.4], [0.0, 0.0]])
    fast = Coordinator(params, start)
    slow = CoordinatorState.at_rest(start)
    # Before the first step: the law at the start state.
    np.testing.assert_allclose(
        fast.info.s, spring_law(start, np.zeros((5, 2)), np.ones(5, bool), params, TARGET)[2].s, rtol=1e-12, atol=1e-12
    )
    stages = set()
    for _ in range(400):
        fast.step(DT_S, (1.0, -0.5))
        r = coordinator_step(slow, params, DT_S, (1.0, -0.5))
        slow = r.state
        a, b = fast.info, r.info
        np.testing.assert_allclose(fast.state.pos_xy_m, slow.pos_xy_m, rtol=0, atol=1e-9)
        for name in ("s", "k_coord", "d_c_m", "d_target_m", "acc_repel_xy_mps2"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(a.stage, b.stage)
        np.testing.assert_array_equal(a.neighbours, b.neighbours)
        assert a.d_near_m == b.d_near_m
        stages.update(int(v) for v in a.stage)
    assert stages == {int(Stage.FAR), int(Stage.NEAR)}  # both stages were compared


def test_rollout_is_the_step_by_step_plan_and_leaves_the_state_alone():
    """:meth:`Coordinator.rollout` (the separation guard's plan): one compiled call, the same
    positions as stepping (the oracle's steps), the state untouched, lost masses held where they are."""
    params = CoordinatorParams(d_targ=2.0)
    start = np.array(THESIS_5) * 1.6
    c = Coordinator(params, start)
    for _ in range(30):
        c.step(DT_S, TARGET)
    before = c.state.copy()
    fast = c.rollout(0.1, TARGET, 10)

    def oracle_path(state, steps):
        path = [state.pos_xy_m.copy()]
        for _ in range(steps):
            state = coordinator_step(state, params, 0.1, TARGET).state
            path.append(state.pos_xy_m)
        return np.array(path)

    assert fast.shape == (11, 5, 2)
    np.testing.assert_allclose(fast, oracle_path(before.copy(), 10), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(c.state.pos_xy_m, before.pos_xy_m)
    np.testing.assert_array_equal(c.state.vel_xy_mps, before.vel_xy_mps)
    # A lost (inactive) mass is held where it is; the others follow the oracle's plan.
    c.drop(2)
    partial = c.rollout(0.1, TARGET, 4)
    np.testing.assert_array_equal(partial[:, 2], np.repeat(c.state.pos_xy_m[2][None], 5, axis=0))
    assert not np.allclose(partial[-1, 0], partial[0, 0])
    np.testing.assert_allclose(partial, oracle_path(c.state.copy(), 4), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("rule", [NeighbourRule.NEAREST, NeighbourRule.ANGULAR])
def test_compiled_coordinator_step_matches_the_numpy_one(rule):
    """The Coordinator's steps (the compiled law) follow the oracle's for 400 steps; the stage info
    and jerk of a step are the oracle's."""
    params = CoordinatorParams(neighbour_rule=rule, v_max_mps=2.0, a_max_mps2=3.0)
    rng = np.random.default_rng(3)
    start = rng.uniform(-8.0, 8.0, (6, 2))
    fast = Coordinator(params, start)
    slow = CoordinatorState.at_rest(start)
    for k in range(400):
        a = fast.step(0.02, (1.0, -2.0))
        r = coordinator_step(slow, params, 0.02, (1.0, -2.0))
        b = slow = r.state
        np.testing.assert_allclose(a.pos_xy_m, b.pos_xy_m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.vel_xy_mps, b.vel_xy_mps, rtol=0, atol=1e-12)
        if k % 97 == 0:  # the stage info and jerk of a step are worked out when asked for
            np.testing.assert_array_equal(fast.info.neighbours, r.info.neighbours)
            np.testing.assert_allclose(fast.info.s, r.info.s, rtol=0, atol=1e-12)
            np.testing.assert_allclose(fast.last_jerk_xy_mps3, r.jerk_xy_mps3, rtol=0, atol=1e-9)
    assert np.linalg.norm(fast.state.pos_xy_m - start) > 1.0  # it did move


def test_a_lost_vehicle_and_a_moving_target_step_as_the_oracle():
    """The compiled law steps a formation with a lost (inactive) vehicle and one chasing a moving
    target as the oracle does; the setpoints leave out the stage info, the reference has it."""
    params = CoordinatorParams()
    c = Coordinator(params, np.array([[5.0, 0.0], [0.0, 5.0], [-5.0, 0.0]]))
    c.drop(1)
    before = c.state.copy()
    c.step(0.02, (0.0, 0.0))
    o = coordinator_step(before, params, 0.02, (0.0, 0.0))
    np.testing.assert_allclose(c.state.pos_xy_m, o.state.pos_xy_m, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(c.state.pos_xy_m[1], before.pos_xy_m[1])  # the lost mass stays put
    assert c.info.stage[1] == 0 and np.isnan(c.info.s[1])
    c.add(1, [0.0, 5.0])
    before = c.state.copy()
    c.step(0.02, (0.0, 0.0), (0.5, 0.0))
    o = coordinator_step(before, params, 0.02, (0.0, 0.0), (0.5, 0.0))
    np.testing.assert_allclose(c.state.pos_xy_m, o.state.pos_xy_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.state.acc_xy_mps2, o.state.acc_xy_mps2, rtol=0, atol=1e-12)
    c.step(0.02, (0.0, 0.0))
    ref = c.setpoints((5.0, 0.0, 0.0), 0.0)
    assert ref.stage is None and ref.pos_enu_m.shape == (3, 3)
    full = c.reference((5.0, 0.0, 0.0), 0.0)
    assert full.stage is not None and np.array_equal(full.pos_enu_m, ref.pos_enu_m)
