"""The estimation-error model (SPEC §7.1): its statistics, its determinism, its smoothness."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vehicle_sim.estimator import Estimator, EstimatorConfig, stationary_stats

TICK_S = 0.01  # the position controller's tick (100 Hz)


def _run(est: Estimator, ticks: int, every: int) -> np.ndarray:
    """(samples, n, 7) of [pos err (3), vel err (3), yaw err] every ``every`` ticks."""
    out = []
    for k in range(1, ticks + 1):
        est.advance_to(est.tick + 1)
        if k % every == 0:
            out.append(np.array(est.rows()))
    return np.array(out)


def test_defaults_give_the_few_centimetres_real_autopilots_hover_with():
    st = stationary_stats(EstimatorConfig(), TICK_S)
    assert 0.02 <= st.pos_horizontal_drms_m <= 0.03  # SPEC §7.1: 2-3 cm horizontal 1-sigma
    assert 0.02 <= st.pos_sigma_ned_m[2] <= 0.05  # a few cm vertical
    assert math.degrees(st.yaw_sigma_rad) < 0.5
    assert st.vel_horizontal_drms_mps < 0.03
    # The raw fix is noisier than the smoothed estimate, but of the same size (GPS_RAW_INT's h_acc).
    assert st.pos_horizontal_drms_m < st.gps_horizontal_drms_m < 1.5 * st.pos_horizontal_drms_m


def test_errors_spread_as_the_model_predicts_from_the_first_tick():
    cfg = EstimatorConfig()
    st = stationary_stats(cfg, TICK_S)
    est = Estimator.seeded(cfg, range(1500), TICK_S)
    first = np.array(est.rows())  # at boot: already the stationary spread
    samples = _run(est, 2163, 103)  # 21 s; 1.03 s apart: every phase of the 0.2 s GPS period alike
    pos = samples[:, :, 0:3].reshape(-1, 3)
    vel = samples[:, :, 3:6].reshape(-1, 3)
    yaw = samples[:, :, 6].ravel()
    assert pos.std(axis=0) == pytest.approx(st.pos_sigma_ned_m, rel=0.06)
    assert vel.std(axis=0) == pytest.approx(st.vel_sigma_ned_mps, rel=0.06)
    assert yaw.std() == pytest.approx(st.yaw_sigma_rad, rel=0.06)
    assert np.abs(pos.mean(axis=0)).max() < 0.1 * min(st.pos_sigma_ned_m)  # unbiased over the fleet
    assert first[:, 0:3].std(axis=0) == pytest.approx(st.pos_sigma_ned_m, rel=0.1)
    assert est.gps_err_ned_m.std(axis=0) == pytest.approx(st.gps_sigma_ned_m, rel=0.1)


def test_the_bias_wanders_slowly_and_stays_within_its_sigma():
    """Horizontal error: correlated over seconds, decorrelated over minutes (Gauss-Markov, tau 30 s)."""
    cfg = EstimatorConfig()
    st = stationary_stats(cfg, TICK_S)
    tau_b = cfg.horizontal.bias_tau_s
    share = cfg.horizontal.bias_sigma**2 / st.pos_sigma_ned_m[0] ** 2  # of the variance the bias carries
    est = Estimator.seeded(cfg, range(1000), TICK_S)
    samples = _run(est, 9000, 100)[:, :, 0]  # north error, each second for 90 s
    e0 = samples[0]

    def corr(lag_s: int) -> float:
        return float(np.corrcoef(e0, samples[lag_s])[0, 1])

    assert corr(1) > 0.9
    assert corr(30) == pytest.approx(share * math.exp(-30.0 / tau_b), abs=0.08)
    assert abs(corr(89)) < share * math.exp(-89.0 / tau_b) + 0.08
    # Bounded: no vehicle strays beyond 5.5 sigma in 90 s (a random walk without the pull back would).
    assert np.abs(samples).max() < 5.5 * st.pos_sigma_ned_m[0]


def test_same_seed_same_errors_whatever_the_batch_and_the_stepping():
    cfg = EstimatorConfig()
    alone = Estimator.seeded(cfg, [4], TICK_S)
    batch = Estimator.seeded(cfg, [3, 4, 5], TICK_S)
    jumpy = Estimator.seeded(cfg, [4], TICK_S)
    rows_alone, rows_batch = [], []
    for k in range(1, 1501):
        alone.advance_to(k)
        batch.advance_to(k)
        rows_alone.append(alone.rows()[0])
        rows_batch.append(batch.rows()[1])
        if k % 37 == 0:  # advanced in uneven jumps, read only now and then
            jumpy.advance_to(k)
            assert jumpy.rows()[0] == alone.rows()[0]
    assert rows_alone == rows_batch  # bit for bit
    other = Estimator.seeded(cfg, [5], TICK_S)
    other.advance_to(1500)
    assert other.rows()[0] != rows_alone[-1]
    assert batch.rows()[2] == other.rows()[0]


def test_the_estimate_is_smooth_and_its_velocity_is_its_derivative():
    cfg = dataclasses.replace(EstimatorConfig(), velocity_noise_sigma_mps=0.0)
    est = Estimator.seeded(cfg, range(20), TICK_S)
    prev_e = est.pos_err_ned_m.copy()
    prev_g = est.gps_err_ned_m.copy()
    steps_e, steps_g = [], []
    for k in range(1, 2001):
        est.advance_to(k)
        e = est.pos_err_ned_m
        # Without velocity noise the reported velocity error is exactly the position error's derivative.
        np.testing.assert_allclose(est.vel_err_ned_mps, (e - prev_e) / TICK_S, rtol=0, atol=1e-12)
        steps_e.append(np.abs(e - prev_e)[:, 0:2].max())
        steps_g.append(np.abs(est.gps_err_ned_m - prev_g)[:, 0:2].max())
        prev_e = e.copy()
        prev_g = est.gps_err_ned_m.copy()
    steps_g = np.array(steps_g)
    typical_gps_step = np.sqrt(np.mean(steps_g[steps_g > 0] ** 2))
    assert typical_gps_step > 0.005  # the raw fix jumps at 5 Hz ...
    assert max(steps_e) < 0.1 * typical_gps_step  # ... the reported estimate glides


def test_velocity_noise_is_small_and_centred_on_the_derivative():
    cfg = EstimatorConfig()
    est = Estimator.seeded(cfg, range(200), TICK_S)
    prev = est.pos_err_ned_m.copy()
    diffs = []
    for k in range(1, 1001):
        est.advance_to(k)
        diffs.append(est.vel_err_ned_mps - (est.pos_err_ned_m - prev) / TICK_S)
        prev = est.pos_err_ned_m.copy()
    diffs = np.array(diffs)
    assert 0.0 < diffs.std() < cfg.velocity_noise_sigma_mps
    assert abs(diffs.mean()) < 0.1 * diffs.std()


def test_with_accuracy_scales_the_model_to_the_asked_error():
    cfg = EstimatorConfig().with_accuracy(TICK_S, horizontal_drms_m=0.05, vertical_sigma_m=0.0)
    st = stationary_stats(cfg, TICK_S)
    assert st.pos_horizontal_drms_m == pytest.approx(0.05, rel=1e-9)
    assert st.pos_sigma_ned_m[2] == 0.0
    est = Estimator.seeded(cfg, [1], TICK_S)
    est.advance_to(500)
    assert est.pos_err_ned_m[0, 2] == 0.0 and est.pos_err_ned_m[0, 0] != 0.0
    with pytest.raises(ValueError, match="no error to scale"):
        cfg.with_accuracy(TICK_S, vertical_sigma_m=0.01)


def test_config_refuses_meaningless_values():
    bad = dataclasses.replace(EstimatorConfig().horizontal, bias_tau_s=0.0)
    with pytest.raises(ValueError, match="bias_tau_s"):
        EstimatorConfig(horizontal=bad)
    with pytest.raises(ValueError, match="sample_rate_hz"):
        EstimatorConfig(sample_rate_hz=-5.0)


class _State:
    """The two fields of a PlantState the estimator reads: packed (n, 17) and on_ground (n,)."""

    def __init__(self, up_m, on_ground, vz_mps=None) -> None:
        n = len(up_m)
        self.packed = np.zeros((n, 17))
        self.packed[:, 2] = up_m
        if vz_mps is not None:
            self.packed[:, 5] = vz_mps
        self.on_ground = np.array(on_ground, dtype=bool)


def test_at_rest_the_estimate_stands_still_and_returns_to_the_model_in_the_air():
    cfg = EstimatorConfig()
    ground = np.zeros(3)
    est = Estimator.seeded(cfg, [1, 2, 3], TICK_S)
    free = Estimator.seeded(cfg, [1, 2, 3], TICK_S)  # the same errors, nobody ever at rest
    # Vehicle 0 on the ground; 1 just off it but slow (a flickering contact: still at rest); 2 flying.
    resting = _State([0.0, 0.01, 10.0], [True, False, False], vz_mps=[0.0, 0.05, 0.0])
    est.settle(resting, ground)
    at_boot = est.rows()
    rows = []
    for k in range(1, 501):
        est.advance_to(k, resting, ground)
        free.advance_to(k)
        rows.append(est.rows())
    for i in (0, 1):
        assert all(r[i][0:3] == at_boot[i][0:3] and r[i][6] == at_boot[i][6] for r in rows)  # stands still
        assert all(r[i][3:6] == [0.0, 0.0, 0.0] for r in rows)  # zero-velocity update
    assert rows[-1][2] == free.rows()[2]  # the flying one is the model's
    assert rows[-1][0] != free.rows()[0]
    flying = _State([10.0, 10.0, 10.0], [False, False, False])
    before = est.rows()[0]
    est.advance_to(501, flying, ground)
    free.advance_to(501)
    assert np.abs(np.subtract(est.rows()[0][0:3], before[0:3])).max() < 1e-3  # no step on lift-off
    for k in range(502, 502 + int(12 * cfg.rest_release_tau_s / TICK_S)):
        est.advance_to(k, flying, ground)
        free.advance_to(k)
    np.testing.assert_allclose(est.rows()[0], free.rows()[0], atol=1e-6)  # back to the model's
