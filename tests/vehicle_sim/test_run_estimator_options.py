"""``vehicle-sim run --estimator / --gps-noise-m / --baro-noise-m``: the state estimate a run flies with."""

from __future__ import annotations

import pytest

from clikit.errors import UserError
from vehicle_sim.cli import build_parser
from vehicle_sim.commands.run import build, parse_options
from vehicle_sim.estimator import Estimator, EstimatorConfig


def _opts(*argv: str):
    return parse_options(build_parser().parse_args(["run", "--mavlink", "udpin:127.0.0.1:0", *argv]))


def _estimator_of(runner):
    ests = {id(node.estimator): node.estimator for node in runner.nodes}
    assert len(ests) == 1  # one estimator for the batch, shared by its nodes
    return next(iter(ests.values()))


def test_realistic_by_default_each_vehicle_seeded_as_if_it_flew_alone():
    opts = _opts("--count", "3", "--seed", "7", "--estimator-delay", "0")
    assert opts.estimator == "realistic"
    runner, _ = build(opts)
    try:
        est = _estimator_of(runner)
        assert est is not None and est.n == 3 and est.resting.all()  # on the ground at boot
        alone = Estimator.seeded(EstimatorConfig(), [9], est.tick_s)  # vehicle 2: seed 7 + 2
        state, ground = runner.batch.state.copy(), runner.batch.params.ground_z_m
        one = type(state)(state.packed[2:3].copy(), state.on_ground[2:3].copy())
        alone.settle(one, ground[2:3])
        assert est.rows()[2] == alone.rows()[0]
        state.packed[:, 2] += 10.0  # in the air: the errors run on
        state.on_ground[:] = False
        one.packed[:, 2] += 10.0
        one.on_ground[:] = False
        est.advance_to(300, state, ground)
        alone.advance_to(300, one, ground[2:3])
        assert est.rows()[2] == alone.rows()[0] and est.rows()[2] != est.rows()[1]
        assert 0.02 <= est.stats.pos_horizontal_drms_m <= 0.03
    finally:
        runner.close()


def test_noise_options_set_the_reported_accuracy_and_perfect_has_none():
    runner, _ = build(_opts("--gps-noise-m", "0.05", "--baro-noise-m", "0.1"))
    try:
        st = _estimator_of(runner).stats
        assert st.pos_horizontal_drms_m == pytest.approx(0.05) and st.pos_sigma_ned_m[2] == pytest.approx(0.1)
    finally:
        runner.close()
    runner, _ = build(_opts("--estimator", "perfect"))
    try:
        assert _estimator_of(runner) is None
    finally:
        runner.close()


@pytest.mark.parametrize(
    "argv, message",
    [
        (("--estimator", "perfect", "--gps-noise-m", "0.1"), "--gps-noise-m needs --estimator realistic"),
        (("--baro-noise-m", "-1"), "--baro-noise-m -1.0: must be in [0, 100] m"),
        (("--gps-noise-m", "nan"), "--gps-noise-m nan: must be in [0, 100] m"),
    ],
)
def test_bad_estimator_options_are_rejected_with_the_reason(argv, message):
    with pytest.raises(UserError, match=message.replace("[", r"\[").replace("]", r"\]")):
        _opts(*argv)
