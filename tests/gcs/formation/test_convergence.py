"""The convergence rule (gcs.formation.convergence): references and tracking, the continuous hold, and the
report's replay of the recorded checks giving the flight's own verdict."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.formation.convergence import (
    Tolerances,
    Verdict,
    check_figures,
    check_record,
    config_record,
    converged_now,
    formation_section,
    hold_step,
    replay,
)
from gcs.formation.metrics import formation_metrics
from gcs.formation.params import d_near_m

TOL = Tolerances(radius_m=0.02, spacing_m=0.02, tracking_m=0.1)


def _circle(n: int, radius: float = 2.0, alt: float = 5.0) -> np.ndarray:
    a = 2.0 * np.pi * np.arange(n) / n
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.full(n, alt)], axis=1)


def test_references_on_the_circle_with_vehicles_wandering_a_few_centimetres_are_converged():
    ref = _circle(5)
    rng = np.random.default_rng(1)
    meas = ref + rng.normal(0.0, 0.03, ref.shape)  # a real autopilot's hover wander
    fig = check_figures(30.0, 5.0, ref, np.zeros_like(ref), meas, np.zeros(2), 2.0, 5.0)
    assert fig.ref_radius_error_m < 1e-12 and fig.ref_spacing_error_m < 1e-12
    assert 0.03 < fig.tracking_error_m < TOL.tracking_m
    measured = formation_metrics(meas[:, :2], np.zeros(2), 2.0)
    assert measured.radius_error_m > TOL.radius_m  # the measured formation alone would never converge
    assert converged_now(
        fig.after_climb,
        fig.ref_radius_error_m,
        fig.ref_spacing_error_m,
        fig.ref_altitude_error_m,
        fig.ref_speed_mps,
        fig.tracking_error_m,
        TOL,
    )


@pytest.mark.parametrize(
    "change, why",
    [
        (lambda ref, meas, vel: (ref * [1.02, 1.02, 1.0], meas * [1.02, 1.02, 1.0], vel), "references off the circle"),
        (lambda ref, meas, vel: (ref, meas + [0.0, 0.0, 0.15], vel), "a vehicle 15 cm off its reference"),
        (lambda ref, meas, vel: (ref, meas, vel + [0.2, 0.0, 0.0]), "references still moving"),
        (
            lambda ref, meas, vel: (ref - [0.0, 0.0, 0.05], meas - [0.0, 0.0, 0.05], vel),
            "references below the altitude",
        ),
    ],
)
def test_each_part_of_the_rule_can_fail_it(change, why):
    ref, meas, vel = change(_circle(4), _circle(4), np.zeros((4, 3)))
    fig = check_figures(30.0, 5.0, ref, vel, meas, np.zeros(2), 2.0, 5.0)
    assert not converged_now(
        fig.after_climb,
        fig.ref_radius_error_m,
        fig.ref_spacing_error_m,
        fig.ref_altitude_error_m,
        fig.ref_speed_mps,
        fig.tracking_error_m,
        TOL,
    ), why


def test_during_the_climb_nothing_is_converged():
    ref = _circle(3)
    fig = check_figures(4.9, 5.0, ref, np.zeros_like(ref), ref, np.zeros(2), 2.0, 5.0)
    assert not fig.after_climb
    assert not converged_now(fig.after_climb, 0.0, 0.0, 0.0, 0.0, 0.0, TOL)


def test_the_hold_must_be_continuous_and_nan_is_never_met():
    held, done = math.nan, False
    for t, ok in [(0.0, True), (1.0, True), (2.0, False), (3.0, True), (7.9, True)]:
        held, done = hold_step(held, ok, t, 5.0)
        assert not done
    assert held == 3.0
    assert hold_step(held, True, 8.0, 5.0) == (3.0, True)
    assert not converged_now(True, math.nan, 0.0, 0.0, 0.0, 0.0, TOL)
    held, done = hold_step(np.array([math.nan, 1.0]), np.array([True, True]), 6.0, 5.0)  # many formations at once
    assert held.tolist() == [6.0, 1.0] and done.tolist() == [False, True]


def _records(n_checks: int, converge_at: int, wander_m: float = 0.03):
    """Checks of a 3-vehicle formation whose references reach the circle at check ``converge_at``."""
    rng = np.random.default_rng(7)
    checks = []
    for k in range(n_checks):
        ref = _circle(3) * ([1.0 + max(0, converge_at - k) * 0.01] * 2 + [1.0])
        meas = ref + rng.normal(0.0, wander_m, ref.shape)
        fig = check_figures(10.0 + 0.1 * k, 5.0, ref, np.zeros_like(ref), meas, np.zeros(2), 2.0, 5.0)
        measured = formation_metrics(meas[:, :2], np.zeros(2), 2.0)
        checks.append(
            check_record(
                10.0 + 0.1 * k,
                (1, 2, 3),
                fig,
                np.linalg.norm(meas - ref, axis=1),
                measured,
                float(np.max(np.abs(meas[:, 2] - 5.0))),
                2.5 + k * 1e-3,
            )
        )
    return checks


def test_the_report_replays_the_recorded_checks_to_the_flights_verdict():
    config = config_record(
        (1, 2, 3),
        TOL,
        hold_time_s=5.0,
        timeout_s=120.0,
        climb_time_s=5.0,
        d_targ_m=2.0,
        altitude_m=5.0,
        safety_distance_m=0.5,
    )
    checks = _records(200, converge_at=40)
    live = Verdict(TOL, 5.0)
    for c in checks:
        if live.add(c)[1]:
            break
    logged = replay(config, checks)
    assert live.converged and logged.converged
    assert logged.time_to_converge_s == live.time_to_converge_s == pytest.approx(10.0 + 0.1 * 40)
    assert logged.final is live.final
    outcome = {"vehicles": [{"sysid": s, "engaged": True, "lost": s == 3} for s in (1, 2, 3)]}
    section = formation_section(config, logged, outcome, 2.5)
    assert section == formation_section(config, live, outcome, 2.5)
    assert section["convergence"] == "converged with 2 of 3" and section["lost"] == [3]
    assert section["reference_radius_error_m"] < 0.02 and 0.0 < section["tracking_error_m"] < 0.1
    assert section["tracking_max_in_hold_m"] >= section["tracking_error_m"]
    assert section["d_near_m"] == pytest.approx(d_near_m(2.0, 3))
    assert section["tolerances"]["tracking_m"] == 0.1


def test_a_formation_that_never_settles_is_not_converged_and_gives_its_last_figures():
    config = config_record(
        (1, 2, 3),
        TOL,
        hold_time_s=5.0,
        timeout_s=120.0,
        climb_time_s=5.0,
        d_targ_m=2.0,
        altitude_m=5.0,
        safety_distance_m=0.5,
    )
    checks = _records(100, converge_at=400)
    verdict = replay(config, checks)
    assert not verdict.converged and verdict.final is checks[-1]
    section = formation_section(config, verdict, None, None)
    assert section["converged"] is False and section["time_to_converge_s"] is None
    assert section["reference_radius_error_m"] == pytest.approx(checks[-1]["ref_radius_error_m"])


def test_the_reported_accuracy_is_stated_and_bounds_what_the_report_can_promise():
    from gcs.flight import accuracy_statement, reported_accuracy_m
    from gcs.link import Message

    raw = Message("GPS_RAW_INT", 1, 1, {"h_acc": 900, "eph": 70})
    assert reported_accuracy_m(raw) == pytest.approx(0.9)
    assert reported_accuracy_m(Message("GPS_RAW_INT", 1, 1, {"h_acc": 0, "eph": 70})) is None  # 0: unknown
    text = accuracy_statement({1: 0.03, 2: 0.9, 3: None}, TOL)
    assert "within 0.9 m (GPS_RAW_INT h_acc, vehicle 2)" in text and "every vehicle within 0.1 m" in text
    assert "report no position accuracy" in accuracy_statement({1: None}, TOL)
    config = config_record(
        (1, 2),
        TOL,
        hold_time_s=5.0,
        timeout_s=120.0,
        climb_time_s=5.0,
        d_targ_m=2.0,
        altitude_m=5.0,
        safety_distance_m=0.5,
    )
    config["reported_accuracy_m"] = {"1": 0.03, "2": 0.9}
    section = formation_section(config, replay(config, []), None, None)
    assert section["geometry_uncertainty_m"] == 0.9 and section["reported_accuracy_m"]["1"] == 0.03
