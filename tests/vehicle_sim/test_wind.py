"""Dryden turbulence (SPEC §4): scales, filters, statistics, spectra, seeding, axes.

Reference values are computed here from the SPEC §4 formulas directly (not
from the module), so a wrong constant or an unscaled noise in
``vehicle_sim.wind`` makes these tests fail.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy import integrate, signal

from vehicle_sim.wind import (
    DrydenWind,
    TurbulenceIntensity,
    WindConfig,
    dryden_scales,
    dryden_state_space,
    mean_wind_enu_mps,
    stationary_covariance,
    zoh_discretise,
)

LIGHT = TurbulenceIntensity.LIGHT
MODERATE = TurbulenceIntensity.MODERATE
SEVERE = TurbulenceIntensity.SEVERE
KT = 1852.0 / 3600.0
FT = 0.3048


# ---------------------------------------------------------------- reference formulas (SPEC §4)
def ref_scales(alt_m: float, w20_kt: float) -> dict[str, float]:
    h = min(max(alt_m / FT, 10.0), 1000.0)
    base = 0.177 + 0.000823 * h
    sigma_w = 0.1 * w20_kt * KT
    return {
        "L_u": h / base**1.2 * FT,
        "L_v": h / base**1.2 * FT,
        "L_w": h * FT,
        "sigma_u": sigma_w / base**0.4,
        "sigma_v": sigma_w / base**0.4,
        "sigma_w": sigma_w,
    }


def ref_tf(name: str, s: complex, alt_m: float, w20_kt: float, v: float, b: float) -> complex:
    """SPEC §4 shaping filters, upper signs (q: +, r: -)."""
    k = ref_scales(alt_m, w20_kt)
    lu, lv, lw = k["L_u"], k["L_v"], k["L_w"]

    def h_u() -> complex:
        return k["sigma_u"] * np.sqrt(2 * lu / (np.pi * v)) / (1 + lu / v * s)

    def h_v() -> complex:
        return k["sigma_v"] * np.sqrt(lv / (np.pi * v)) * (1 + np.sqrt(3) * lv / v * s) / (1 + lv / v * s) ** 2

    def h_w() -> complex:
        return k["sigma_w"] * np.sqrt(lw / (np.pi * v)) * (1 + np.sqrt(3) * lw / v * s) / (1 + lw / v * s) ** 2

    if name == "u":
        return h_u()
    if name == "v":
        return h_v()
    if name == "w":
        return h_w()
    if name == "p":
        return (
            k["sigma_w"]
            * np.sqrt(0.8 / v)
            * (np.pi / (4 * b)) ** (1 / 6)
            / (lw ** (1 / 3) * (1 + 4 * b / (np.pi * v) * s))
        )
    if name == "q":
        return (s / v) / (1 + 4 * b / (np.pi * v) * s) * h_w()
    if name == "r":
        return -(s / v) / (1 + 3 * b / (np.pi * v) * s) * h_v()
    raise ValueError(name)


OUTPUTS = ("u", "v", "w", "p", "q", "r")


def ref_variance(name: str, alt_m: float, w20_kt: float, v: float, b: float) -> float:
    """integral_0^inf |H(j w)|^2 dw: output variance for noise of two-sided PSD pi."""

    def f(x: float) -> float:
        return abs(ref_tf(name, 1j * x, alt_m, w20_kt, v, b)) ** 2

    # Split at the filter corner frequencies so quad resolves both ends.
    k = ref_scales(alt_m, w20_kt)
    corners = sorted({v / k["L_u"], v / k["L_w"], np.pi * v / (4 * b), np.pi * v / (3 * b)})
    edges = [0.0, *corners, 100 * corners[-1]]
    total = sum(integrate.quad(f, lo, hi, limit=200)[0] for lo, hi in zip(edges[:-1], edges[1:]))
    total += integrate.quad(f, edges[-1], np.inf, limit=200)[0]
    return total


def run(wind: DrydenWind, alt_m, airspeed_mps, steps: int, yaw=None) -> np.ndarray:
    """(steps, n, 6) gusts (u, v, w on gust axes; p, q, r)."""
    out = np.empty((steps, wind.n, 6))
    for k in range(steps):
        sample = wind.step(alt_m, airspeed_mps, yaw)
        out[k, :, :3] = sample.gust_uvw_mps
        out[k, :, 3:] = sample.omega_gust_flu_radps
    return out


def mean_square(wind: DrydenWind, alt_m, airspeed_mps, steps: int) -> np.ndarray:
    """(n, 6) time-mean of squared gusts, without storing the series."""
    acc = np.zeros((wind.n, 6))
    for _ in range(steps):
        sample = wind.step(alt_m, airspeed_mps)
        acc[:, :3] += sample.gust_uvw_mps**2
        acc[:, 3:] += sample.omega_gust_flu_radps**2
    return acc / steps


# ---------------------------------------------------------------- scales
def test_scales_match_hand_computed_mil_f_8785c_values():
    # h = 2 m = 6.56 ft -> clipped to 10 ft: 0.177 + 0.00823 = 0.18523,
    # 0.18523^0.4 = 0.509430, 0.18523^1.2 = 0.132207; light W20 = 15 kt = 7.71667 m/s.
    low = dryden_scales(np.array([2.0]), LIGHT)
    assert low.alt_ft[0] == pytest.approx(10.0)
    assert low.length_w_m[0] == pytest.approx(3.048, rel=1e-6)
    assert low.length_u_m[0] == pytest.approx(75.6391 * 0.3048, rel=1e-5)  # 23.0548 m
    assert low.length_v_m[0] == pytest.approx(23.0548, rel=1e-5)
    assert low.sigma_w_mps[0] == pytest.approx(0.771667, rel=1e-5)
    assert low.sigma_u_mps[0] == pytest.approx(0.771667 / 0.509430, rel=1e-5)  # 1.51477
    assert low.sigma_v_mps[0] == pytest.approx(1.51477, rel=1e-5)
    # h = 100 m = 328.084 ft: base = 0.447013, ^0.4 = 0.724650, ^1.2 = 0.380526; moderate 30 kt.
    mid = dryden_scales(np.array([100.0]), MODERATE)
    assert mid.length_w_m[0] == pytest.approx(100.0, rel=1e-9)
    assert mid.length_u_m[0] == pytest.approx(862.1855 * 0.3048, rel=1e-5)  # 262.794 m
    assert mid.sigma_w_mps[0] == pytest.approx(1.543333, rel=1e-5)
    assert mid.sigma_u_mps[0] == pytest.approx(1.543333 / 0.724650, rel=1e-5)  # 2.12976
    # h = 500 m -> clipped to 1000 ft where base = 1: L_u = L_v = L_w = 304.8 m, sigmas equal.
    top = dryden_scales(np.array([500.0]), SEVERE)
    assert top.alt_ft[0] == pytest.approx(1000.0)
    for length in (top.length_u_m, top.length_v_m, top.length_w_m):
        assert length[0] == pytest.approx(304.8, rel=1e-9)
    for sigma in (top.sigma_u_mps, top.sigma_v_mps, top.sigma_w_mps):
        assert sigma[0] == pytest.approx(2.315, rel=1e-5)  # 0.1 * 45 kt


def test_no_turbulence_scales_are_zero():
    none = dryden_scales(np.array([10.0]), TurbulenceIntensity.NONE)
    assert none.sigma_u_mps[0] == 0.0 and none.sigma_w_mps[0] == 0.0


# ---------------------------------------------------------------- filters, deterministic
CASES = [  # alt_m, intensity, w20_kt, airspeed_mps, rotor span m
    (2.0, LIGHT, 15.0, 1.0, 0.6),
    (5.0, LIGHT, 15.0, 5.0, 0.6),
    (100.0, MODERATE, 30.0, 12.0, 0.6),
    (30.0, SEVERE, 45.0, 3.0, 0.1),
]


@pytest.mark.parametrize("alt, intensity, w20, v, b", CASES)
def test_state_space_reproduces_spec_transfer_functions(alt, intensity, w20, v, b):
    a, bm, c = dryden_state_space(np.array([alt]), np.array([v]), intensity, b)
    noise_of = {"u": 0, "v": 1, "w": 2, "p": 3, "q": 2, "r": 1}
    for omega in (0.01, 0.3, 2.0, 15.0):
        s = 1j * omega
        h = c[0] @ np.linalg.solve(s * np.eye(8) - a[0], bm[0])  # (6, 4)
        for i, name in enumerate(OUTPUTS):
            expected = ref_tf(name, s, alt, w20, v, b)
            got = h[i, noise_of[name]]
            assert abs(got - expected) <= 1e-9 * max(abs(expected), 1e-12), (name, omega)
            # and no cross-talk from the other noise inputs
            others = [j for j in range(4) if j != noise_of[name]]
            assert np.all(np.abs(h[i, others]) < 1e-12)


@pytest.mark.parametrize("alt, intensity, w20, v, b", CASES)
def test_discrete_filter_stationary_std_matches_spec(alt, intensity, w20, v, b):
    """Sampled (ZOH, noise variance pi/dt) stationary variance = integral of |H|^2."""
    dt = 0.002
    a, bm, c = dryden_state_space(np.array([alt]), np.array([v]), intensity, b)
    ad, bd = zoh_discretise(a, bm, dt)
    cov = stationary_covariance(ad, bd @ np.swapaxes(bd, -1, -2) * (np.pi / dt))
    std = np.sqrt(np.diag(c[0] @ cov[0] @ c[0].T))
    ref = ref_scales(alt, w20)
    assert std[0] == pytest.approx(ref["sigma_u"], rel=0.01)
    assert std[1] == pytest.approx(ref["sigma_v"], rel=0.01)
    assert std[2] == pytest.approx(ref["sigma_w"], rel=0.01)
    for i, name in ((3, "p"), (4, "q"), (5, "r")):
        assert std[i] == pytest.approx(np.sqrt(ref_variance(name, alt, w20, v, b)), rel=0.02), name


def test_p_variance_matches_closed_form():
    # integral_0^inf |H_p|^2 = sigma_w^2 (0.8/V)(pi/4b)^(1/3) L_w^(-2/3) (pi/2)(pi V / 4b): V-free.
    alt, w20, b = 20.0, 30.0, 0.5
    k = ref_scales(alt, w20)
    closed = k["sigma_w"] ** 2 * 0.8 * (np.pi / (4 * b)) ** (1 / 3) / k["L_w"] ** (2 / 3) * np.pi**2 / (8 * b)
    for v in (1.0, 7.0):
        assert ref_variance("p", alt, w20, v, b) == pytest.approx(closed, rel=1e-6)


def test_zoh_matches_scipy_cont2discrete():
    """zoh_discretise (one augmented matrix exponential) equals scipy.signal's ZOH discretisation."""
    a, b, c = dryden_state_space(np.array([5.0, 80.0]), np.array([2.0, 15.0]), MODERATE, 0.4)
    ad, bd = zoh_discretise(a, b, 0.004)
    for i in range(2):
        ad_ref, bd_ref, *_ = signal.cont2discrete((a[i], b[i], c[i], np.zeros((6, 4))), 0.004, "zoh")
        assert np.allclose(ad[i], ad_ref, rtol=1e-10, atol=1e-13)
        assert np.allclose(bd[i], bd_ref, rtol=1e-10, atol=1e-13)


def test_step_is_the_exact_zoh_update_of_the_spec_filter():
    """White box: one DrydenWind.step equals x+ = Ad x + Bd sqrt(pi/dt) n, y = C x+ (dense)."""
    n, dt = 3, 0.004
    cfg = WindConfig(MODERATE, 4.0, 120.0)
    rng = np.random.default_rng(21)
    wind = DrydenWind(cfg, n, dt, rng, np.array([0.3, 0.6, 0.6]))
    alt, spd = np.array([3.0, 25.0, 400.0]), np.array([0.2, 4.0, 9.0])
    wind.step(alt, spd)  # tunes and draws the stationary start
    x0 = wind._state.copy()
    noise = copy.deepcopy(rng).standard_normal((n, 4))
    sample = wind.step(alt, spd, np.array([0.1, -2.0, 3.0]))
    a, b, c = dryden_state_space(wind.tuned_alt_ft * FT, wind.tuned_airspeed_mps, MODERATE, np.array([0.3, 0.6, 0.6]))
    ad, bd = zoh_discretise(a, b, dt)
    x1 = np.einsum("nij,nj->ni", ad, x0) + np.einsum("nij,nj->ni", bd, noise) * np.sqrt(np.pi / dt)
    y = np.einsum("nij,nj->ni", c, x1)
    assert np.allclose(wind._state, x1, rtol=1e-10, atol=1e-12)
    assert np.allclose(sample.gust_uvw_mps, y[:, :3], rtol=1e-10, atol=1e-12)
    heading = np.arctan2(*cfg.mean_wind_enu_mps[1::-1])
    rot = np.array([[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]])
    assert np.allclose(sample.vel_enu_mps[:, :2] - cfg.mean_wind_enu_mps[:2], y[:, :2] @ rot.T, atol=1e-12)
    delta = heading - np.array([0.1, -2.0, 3.0])
    p_body = np.cos(delta) * y[:, 3] - np.sin(delta) * y[:, 4]
    q_body = np.sin(delta) * y[:, 3] + np.cos(delta) * y[:, 4]
    assert np.allclose(sample.omega_gust_flu_radps, np.column_stack([p_body, q_body, y[:, 5]]), atol=1e-12)


def test_stationary_start_draws_each_vehicle_from_its_own_cell():
    """White box: the first retune draws x0 = V sqrt(L) z per vehicle, (V, L) the eigen-decomposition
    of the stationary covariance of that vehicle's grid cell (which solves P = Ad P Ad^T + Qd), with
    the cells interleaved across the vehicles."""
    n, dt = 6, 0.004
    rng = np.random.default_rng(5)
    wind = DrydenWind(WindConfig(MODERATE, 3.0, 45.0), n, dt, rng, np.array([0.3, 0.6, 0.3, 0.6, 0.3, 0.3]))
    alt, spd = np.array([40.0, 3.0, 3.0, 40.0, 40.0, 3.0]), np.array([6.0, 2.0, 6.0, 6.0, 6.0, 6.0])
    z = copy.deepcopy(rng).standard_normal((n, 8))
    wind.begin_steps(1, alt, spd)  # retunes and draws the stationary start, steps nothing
    keys = wind._keys.copy()
    assert len(set(keys.tolist())) == 4 and not np.all(np.diff(keys) >= 0)  # several cells, not in order
    for i in range(n):
        ad, bd, _ = wind._dense_cells(keys[i : i + 1])
        qd = bd[0] @ bd[0].T
        cov = stationary_covariance(ad, qd[None])[0]
        assert np.allclose(cov, ad[0] @ cov @ ad[0].T + qd, rtol=0.0, atol=1e-12 * np.abs(cov).max())
        evals, evecs = np.linalg.eigh(cov)
        expected = evecs @ (np.sqrt(np.clip(evals, 0.0, None)) * z[i])
        assert np.allclose(wind._state[i], expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max()), i


# ---------------------------------------------------------------- Monte Carlo statistics
@pytest.mark.parametrize("intensity, w20", [(LIGHT, 15.0), (MODERATE, 30.0)])
def test_velocity_gust_rms_matches_sigma(intensity, w20):
    """u, v, w RMS within 10 % of sigma at 5 m and 100 m (ensemble of 800 vehicles x 60 s)."""
    n_per = 400
    alts = np.repeat([5.0, 100.0], n_per)
    cfg = WindConfig(intensity, mean_speed_mps=10.0, mean_from_deg=200.0)
    wind = DrydenWind(cfg, alts.size, 0.01, np.random.default_rng(11), rotor_span_m=0.6)
    ms = mean_square(wind, alts, np.full(alts.size, 10.0), 6000)
    for g, alt in enumerate((5.0, 100.0)):
        rms = np.sqrt(ms[g * n_per : (g + 1) * n_per].mean(axis=0))
        ref = ref_scales(alt, w20)
        for i, key in enumerate(("sigma_u", "sigma_v", "sigma_w")):
            assert rms[i] == pytest.approx(ref[key], rel=0.10), (alt, key)


def test_rotational_gust_rms_matches_integrated_psd():
    """p, q, r RMS within 10 % of sqrt(integral |H|^2) at 5 m and 100 m, light turbulence."""
    n_per, v, b = 200, 5.0, 0.6
    alts = np.repeat([5.0, 100.0], n_per)
    wind = DrydenWind(WindConfig(LIGHT, mean_speed_mps=v), alts.size, 0.002, np.random.default_rng(5), b)
    ms = mean_square(wind, alts, np.full(alts.size, v), 5000)
    for g, alt in enumerate((5.0, 100.0)):
        rms = np.sqrt(ms[g * n_per : (g + 1) * n_per].mean(axis=0))
        for i, name in ((3, "p"), (4, "q"), (5, "r")):
            assert rms[i] == pytest.approx(np.sqrt(ref_variance(name, alt, 15.0, v, b)), rel=0.10), (alt, name)


def test_gusts_are_stationary_from_the_first_step():
    n = 4000
    wind = DrydenWind(WindConfig(MODERATE), n, 0.002, np.random.default_rng(2), 0.6)
    first = run(wind, np.full(n, 50.0), np.full(n, 8.0), 1)[0]
    ref = ref_scales(50.0, 30.0)
    std = first.std(axis=0)
    assert std[0] == pytest.approx(ref["sigma_u"], rel=0.06)
    assert std[1] == pytest.approx(ref["sigma_v"], rel=0.06)
    assert std[2] == pytest.approx(ref["sigma_w"], rel=0.06)
    assert std[3] == pytest.approx(np.sqrt(ref_variance("p", 50.0, 30.0, 8.0, 0.6)), rel=0.06)


def test_per_vehicle_rotor_span_sets_rotational_gusts():
    n = 4000
    span = np.repeat([0.1, 0.6], n // 2)
    wind = DrydenWind(WindConfig(LIGHT, 6.0), n, 0.002, np.random.default_rng(12), span)
    first = run(wind, np.full(n, 20.0), np.full(n, 6.0), 1)[0]
    for g, b in enumerate((0.1, 0.6)):
        std = first[g * n // 2 : (g + 1) * n // 2].std(axis=0)
        for i, name in ((3, "p"), (4, "q"), (5, "r")):
            assert std[i] == pytest.approx(np.sqrt(ref_variance(name, 20.0, 15.0, 6.0, b)), rel=0.08), (b, name)


def _half_power_hz(freq: np.ndarray, psd: np.ndarray, plateau: float) -> float:
    """First frequency where psd falls to plateau/2 (log-log interpolation)."""
    below = np.flatnonzero(psd < 0.5 * plateau)
    k = below[below > 0][0]
    x0, x1 = np.log(freq[k - 1]), np.log(freq[k])
    y0, y1 = np.log(psd[k - 1]), np.log(psd[k])
    return float(np.exp(x0 + (np.log(0.5 * plateau) - y0) * (x1 - x0) / (y1 - y0)))


def test_spectra_half_power_frequency_and_level_match_transfer_functions():
    """Welch PSD of u, v, w: -3 dB point within 20 %, low-frequency level within 15 %."""
    n, dt, v, alt = 64, 0.02, 30.0, 5.0
    wind = DrydenWind(WindConfig(MODERATE, mean_speed_mps=v), n, dt, np.random.default_rng(8), 0.6)
    series = run(wind, np.full(n, alt), np.full(n, v), 16384)[:, :, :3]  # 328 s
    # No detrending: the gusts have zero mean, and removing each segment's mean
    # would depress the lowest bins through the Hann window's main lobe.
    freq, psd = signal.welch(series, fs=1.0 / dt, nperseg=4096, axis=0, detrend=False)
    psd = psd.mean(axis=1)  # average over vehicles -> (f, 3)
    ref = ref_scales(alt, 30.0)
    # |H_u|^2 halves at w = V/L_u; |H_v|^2 ~ (1+3x^2)/(1+x^2)^2 halves at x^2 = 2 + sqrt(5).
    x_half = np.sqrt(2.0 + np.sqrt(5.0))
    expected_hz = [
        v / ref["L_u"] / (2 * np.pi),
        x_half * v / ref["L_v"] / (2 * np.pi),
        x_half * v / ref["L_w"] / (2 * np.pi),
    ]
    for i, name in enumerate(("u", "v", "w")):
        low = (freq > 0) & (freq < 0.2 * expected_hz[i])  # bin 0 is not doubled by welch: skip it
        plateau = psd[low, i][:4].mean()
        # one-sided PSD in Hz of the continuous model: 2 pi |H(0)|^2 for noise of PSD pi.
        assert plateau == pytest.approx(2 * np.pi * abs(ref_tf(name, 0.0, alt, 30.0, v, 0.6)) ** 2, rel=0.15)
        assert _half_power_hz(freq, psd[:, i], plateau) == pytest.approx(expected_hz[i], rel=0.20), name


def test_rotational_gust_signs_follow_frozen_field_convention():
    """q = +(s/V)(..) w and r = -(s/V)(..) v: q tracks dw/dt, r tracks -dv/dt."""
    n, dt = 50, 0.002
    wind = DrydenWind(WindConfig(MODERATE, mean_speed_mps=5.0), n, dt, np.random.default_rng(4), 0.2)
    series = run(wind, np.full(n, 10.0), np.full(n, 5.0), 3000)
    lag = 25  # ~ the 4b/(pi V) = 0.05 s pre-filter: compare with the recent slope of w, v
    dw = (series[lag:, :, 2] - series[:-lag, :, 2]).ravel()
    dv = (series[lag:, :, 1] - series[:-lag, :, 1]).ravel()
    q = series[lag:, :, 4].ravel()
    r = series[lag:, :, 5].ravel()
    assert np.corrcoef(q, dw)[0, 1] > 0.6
    assert np.corrcoef(r, dv)[0, 1] < -0.6


# ---------------------------------------------------------------- seeding
def test_same_seed_same_sequence_and_different_seed_differs():
    cfg = WindConfig(MODERATE, mean_speed_mps=4.0, mean_from_deg=45.0)

    def series(seed: int) -> np.ndarray:
        wind = DrydenWind(cfg, 5, 0.002, np.random.default_rng(seed), 0.5)
        alt = np.linspace(2.0, 40.0, 5)
        return np.stack(
            [
                np.hstack([(s := wind.step(alt, np.full(5, 4.0))).vel_enu_mps, s.omega_gust_flu_radps])
                for _ in range(300)
            ]
        )

    a, b, c = series(7), series(7), series(8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.std(a) > 0.1  # the gusts are not zero


# ---------------------------------------------------------------- mean wind, axes, NONE
@pytest.mark.parametrize(
    "from_deg, expected",
    [
        (0.0, (0.0, -1.0)),
        (90.0, (-1.0, 0.0)),
        (180.0, (0.0, 1.0)),
        (270.0, (1.0, 0.0)),
        (225.0, (np.sqrt(0.5), np.sqrt(0.5))),
    ],
)
def test_no_turbulence_gives_zero_gust_and_correct_mean_wind(from_deg, expected):
    speed = 6.0
    wind = DrydenWind(WindConfig(TurbulenceIntensity.NONE, speed, from_deg), 3, 0.002, np.random.default_rng(0), 0.5)
    for _ in range(5):
        sample = wind.step(np.full(3, 10.0), np.zeros(3))
        assert np.allclose(sample.vel_enu_mps, [speed * expected[0], speed * expected[1], 0.0], atol=1e-12)
        assert np.all(sample.omega_gust_flu_radps == 0.0)
        assert np.all(sample.gust_uvw_mps == 0.0)
    assert np.allclose(mean_wind_enu_mps(speed, from_deg)[:2], np.multiply(expected, speed), atol=1e-12)


def test_gust_axes_follow_mean_wind_direction():
    # Wind from north blows towards -y: u along -y, v (left of downwind) along +x (east), w up.
    wind = DrydenWind(WindConfig(MODERATE, 5.0, 0.0), 4, 0.002, np.random.default_rng(1), 0.5)
    for _ in range(10):
        s = wind.step(np.full(4, 20.0), np.full(4, 5.0))
        gust_enu = s.vel_enu_mps - np.array([0.0, -5.0, 0.0])
        u, v, w = s.gust_uvw_mps.T
        assert np.allclose(gust_enu, np.column_stack([v, -u, w]), atol=1e-12)
    assert np.std(s.gust_uvw_mps) > 0.05
    # No mean wind: gust axes are ENU (u east).
    still = DrydenWind(WindConfig(MODERATE), 4, 0.002, np.random.default_rng(1), 0.5)
    s = still.step(np.full(4, 20.0), np.zeros(4))
    assert np.allclose(s.vel_enu_mps, s.gust_uvw_mps, atol=1e-12)


def test_yaw_turns_rotational_gusts_into_body_frame():
    cfg = WindConfig(MODERATE, 5.0, 0.0)  # downwind heading -pi/2 (south)
    args = (3, 0.002, 0.5)
    plain = DrydenWind(cfg, args[0], args[1], np.random.default_rng(9), args[2])
    aligned = DrydenWind(cfg, args[0], args[1], np.random.default_rng(9), args[2])
    turned = DrydenWind(cfg, args[0], args[1], np.random.default_rng(9), args[2])
    alt, spd = np.full(3, 10.0), np.full(3, 5.0)
    for _ in range(20):
        g = plain.step(alt, spd).omega_gust_flu_radps
        a = aligned.step(alt, spd, np.full(3, -np.pi / 2)).omega_gust_flu_radps
        t = turned.step(alt, spd, np.full(3, -np.pi)).omega_gust_flu_radps  # facing west
        assert np.allclose(a, g, atol=1e-12)
        # heading(x_g) - yaw = +pi/2: body x = -y_g, body y = +x_g.
        assert np.allclose(t, np.column_stack([-g[:, 1], g[:, 0], g[:, 2]]), atol=1e-12)


def test_airspeed_helper_is_speed_relative_to_mean_air():
    wind = DrydenWind(WindConfig(LIGHT, 4.0, 90.0), 2, 0.002, np.random.default_rng(0), 0.5)
    vel = np.array([[0.0, 0.0, 0.0], [-4.0, 3.0, 0.0]])  # hover; drifting with the wind + 3 m/s north
    assert np.allclose(wind.airspeed_mps(vel), [4.0, 3.0])


# ---------------------------------------------------------------- retuning
def test_parameters_snap_to_cached_grid_with_clip_and_floor():
    cfg = WindConfig(LIGHT, 3.0, airspeed_floor_mps=1.5)
    wind = DrydenWind(cfg, 3, 0.01, np.random.default_rng(0), 0.5, grid_step=0.03, retune_period_s=0.0)
    wind.step(np.array([1.0, 50.0, 2000.0]), np.array([0.0, 10.0, 10.0]))
    alt_ft, speed = wind.tuned_alt_ft, wind.tuned_airspeed_mps
    assert alt_ft[0] == pytest.approx(10.0) and alt_ft[2] == pytest.approx(1000.0)  # clipped
    assert alt_ft[1] == pytest.approx(50.0 / FT, rel=0.015)  # within half a grid step
    assert speed[0] == pytest.approx(1.5)  # floored
    assert speed[1] == pytest.approx(10.0, rel=0.015) and speed[2] == pytest.approx(10.0, rel=0.015)
    assert wind.cells_computed == 3
    count, cells = wind.retune_count, wind.cells_computed
    # Small moves stay in the cell; vehicle 3's airspeed triples: one switch, one new cell.
    wind.step(np.array([2.0, alt_ft[1] * FT * 1.01, 3000.0]), np.array([1.0, speed[1] * 0.99, 30.0]))
    assert wind.retune_count == count + 1 and wind.cells_computed == cells + 1
    assert np.array_equal(wind.tuned_alt_ft, alt_ft)
    assert wind.tuned_airspeed_mps[2] == pytest.approx(30.0, rel=0.015)
    # Going back is a cache hit.
    wind.step(np.array([2.0, 50.0, 3000.0]), np.array([1.0, 10.0, 10.0]))
    assert wind.retune_count == count + 2 and wind.cells_computed == cells + 1
    wind.step(np.array([2.0, 50.0 * 1.05, 3000.0]), np.array([1.0, 10.0, 10.0]))
    assert wind.tuned_alt_ft[1] == pytest.approx(50.0 * 1.05 / FT, rel=0.015)
    # Vehicles in the same cell share one discretisation.
    shared = DrydenWind(cfg, 6, 0.01, np.random.default_rng(0), 0.5)
    shared.step(np.full(6, 7.0), np.full(6, 4.0))
    assert shared.cells_computed == 1


def test_altitude_change_within_grid_cell_keeps_the_sequence_beyond_changes_it():
    cfg = WindConfig(MODERATE, 5.0, 10.0)
    probe = DrydenWind(cfg, 1, 0.002, np.random.default_rng(0), 0.5)
    probe.step(np.array([40.0]), np.array([5.0]))
    centre_m = float(probe.tuned_alt_ft[0]) * FT  # the grid point 40 m snaps to

    def series(alt_after: float) -> np.ndarray:
        wind = DrydenWind(cfg, 2, 0.002, np.random.default_rng(3), 0.5, retune_period_s=0.01)
        out = [wind.step(np.full(2, centre_m), np.full(2, 5.0)).vel_enu_mps]
        out += [wind.step(np.full(2, alt_after), np.full(2, 5.0)).vel_enu_mps for _ in range(50)]
        return np.stack(out)

    base = series(centre_m)
    assert np.array_equal(series(centre_m * 1.01), base)  # 1 % < half a 3 % step: same cell
    moved = series(60.0)
    # Checks run on steps 0, 5, 10, ... (every 0.01 s / 0.002 s): the new altitude,
    # passed from step 1 on, is first read on step 5.
    assert np.array_equal(moved[:5], base[:5])
    assert not np.allclose(moved[5], base[5])


def test_reconfigure_turns_turbulence_on_and_off_and_turns_mean_wind():
    wind = DrydenWind(WindConfig(), 3, 0.002, np.random.default_rng(0), 0.5)
    alt, spd = np.full(3, 10.0), np.full(3, 2.0)
    assert np.all(wind.step(alt, spd).vel_enu_mps == 0.0)
    wind.reconfigure(WindConfig(SEVERE, 2.0, 270.0))
    s = wind.step(alt, spd)
    assert np.std(s.gust_uvw_mps) > 0.1
    assert np.allclose(s.vel_enu_mps - s.gust_uvw_mps, [2.0, 0.0, 0.0])  # from west, u along east
    wind.reconfigure(WindConfig(TurbulenceIntensity.NONE, 2.0, 180.0))
    assert np.allclose(wind.step(alt, spd).vel_enu_mps, [0.0, 2.0, 0.0])


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"mean_speed_mps": -1.0}, "mean_speed_mps"),
        ({"mean_speed_mps": float("nan")}, "mean_speed_mps"),
        ({"mean_from_deg": float("inf")}, "mean_from_deg"),
        ({"airspeed_floor_mps": 0.0}, "airspeed_floor_mps"),
        ({"intensity": "light"}, "intensity"),
    ],
)
def test_bad_config_is_rejected_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        WindConfig(**kwargs)


def test_bad_constructor_and_step_input_rejected():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="rotor_span_m"):
        DrydenWind(WindConfig(LIGHT), 2, 0.002, rng, 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        DrydenWind(WindConfig(LIGHT), 2, 0.0, rng, 0.5)
    wind = DrydenWind(WindConfig(LIGHT), 2, 0.002, rng, 0.5)
    with pytest.raises(ValueError, match="finite"):
        wind.step(np.array([1.0, np.nan]), np.ones(2))


# ---------------------------------------------------------------- mission-wide frozen field
from vehicle_sim.wind import FrozenDrydenField, plane_spectra  # noqa: E402


@pytest.mark.parametrize("length", [5.0, 36.6])
def test_plane_spectra_have_dryden_marginals_and_unit_variance(length):
    for k1 in (0.0, 0.3 / length, 1.0 / length, 4.0 / length):
        x = length * k1
        marg = [integrate.quad(lambda k2: plane_spectra(k1, k2, length, 1.0)[c], -np.inf, np.inf)[0] for c in range(3)]
        # two-sided 1-D Dryden spectra: longitudinal L/pi/(1+x^2), transverse L/(2pi)(1+3x^2)/(1+x^2)^2
        assert marg[0] == pytest.approx(length / np.pi / (1 + x * x), rel=1e-6)
        for c in (1, 2):
            assert marg[c] == pytest.approx(length / (2 * np.pi) * (1 + 3 * x * x) / (1 + x * x) ** 2, rel=1e-6)
    # (the 1-D Dryden spectra integrate to sigma^2 = 1, hence so does each plane spectrum)


@pytest.fixture(scope="module")
def hover_line_series():
    """32 vehicles hovering 8 m apart across a 20 m/s easterly, one full field period."""
    u_mps, dt, n = 20.0, 0.05, 32
    field = FrozenDrydenField(WindConfig(MODERATE, u_mps, 90.0), n, dt, np.random.default_rng(17), 0.6)
    pos = np.column_stack([np.zeros(n), np.arange(n) * 8.0, np.full(n, 5.0)])  # wind from east: y is across
    steps = int(round(field.grid_shape[0] * field.cell_m[0] / (u_mps * dt)))  # one period along the wind
    series = run_frozen(field, pos, steps)
    return field, series, u_mps, dt


def run_frozen(field: FrozenDrydenField, pos: np.ndarray, steps: int) -> np.ndarray:
    out = np.empty((steps, field.n, 3))
    alt = pos[:, 2].copy()
    for k in range(steps):
        out[k] = field.step(alt, pos_enu_m=pos).gust_uvw_mps
    return out


def test_frozen_field_hovering_vehicles_see_dryden_sigma_and_w_spectrum(hover_line_series):
    field, series, u_mps, dt = hover_line_series
    ref = ref_scales(5.0, 30.0)
    rms = np.sqrt((series**2).mean(axis=(0, 1)))
    assert rms[0] == pytest.approx(ref["sigma_u"], rel=0.10)
    assert rms[1] == pytest.approx(ref["sigma_v"], rel=0.10)
    assert rms[2] == pytest.approx(ref["sigma_w"], rel=0.10)
    # Temporal spectrum of w for a hovering vehicle = Dryden H_w at V = U (Taylor).
    freq, psd = signal.welch(series[:, :, 2], fs=1.0 / dt, nperseg=512, axis=0, detrend=False)
    psd = psd.mean(axis=1)
    expected_hz = np.sqrt(2.0 + np.sqrt(5.0)) * u_mps / ref["L_w"] / (2 * np.pi)
    plateau = psd[(freq > 0) & (freq < 0.2 * expected_hz)][:4].mean()
    assert plateau == pytest.approx(2 * np.pi * abs(ref_tf("w", 0.0, 5.0, 30.0, u_mps, 0.6)) ** 2, rel=0.15)
    assert _half_power_hz(freq, psd, plateau) == pytest.approx(expected_hz, rel=0.20)


def test_frozen_field_cross_wind_correlation_follows_isotropic_dryden(hover_line_series):
    """w at horizontal separation r (transverse): cov = sigma_w^2 g(r), g(r) = (1 - r/2L) exp(-r/L).

    (Covariance, not correlation: the sub-cell variance the grid lacks is
    uncorrelated over a few cells, so it lowers the variance, not the covariance.)
    """
    field, *_ = hover_line_series
    assert field.cell_m == (1.0, 1.0)  # auto grid at 5 m: L_w / 5
    w = field.field_uvw_mps[:, :, 2].astype(float)
    ref = ref_scales(5.0, 30.0)
    length = ref["L_w"]
    for r in (2, 5, 10):
        cov = np.mean(w * np.roll(w, -r, axis=1)) / ref["sigma_w"] ** 2
        assert cov == pytest.approx((1 - r / (2 * length)) * np.exp(-r / length), abs=0.05), r
    assert 0.85 < field.resolved_variance_fraction[2] < 1.0


def test_frozen_field_is_advected_downwind_and_shared_by_vehicles():
    u_mps, dt = 10.0, 0.01
    field = FrozenDrydenField(
        WindConfig(LIGHT, u_mps, 0.0), 3, dt, np.random.default_rng(2), 0.6, grid_shape=(1024, 32)
    )
    # Wind from north: vehicle 1 is 20 m downwind (south) of vehicle 0, vehicle 2 at the same point.
    pos = np.array([[0.0, 0.0, 5.0], [0.0, -20.0, 5.0], [0.0, 0.0, 5.0]])
    series = run_frozen(field, pos, 600)
    delay = int(round(20.0 / u_mps / dt))
    assert np.allclose(series[delay:, 1], series[:-delay, 0], atol=1e-5)  # same air, 2 s later
    assert np.array_equal(series[:, 2], series[:, 0])
    assert np.std(series[:, 0, 0]) > 0.1
    # Independent per-vehicle gusts (DrydenWind) are uncorrelated at the same point.
    wind = DrydenWind(WindConfig(LIGHT, u_mps, 0.0), 2, dt, np.random.default_rng(2), 0.6)
    indep = run(wind, np.full(2, 5.0), np.full(2, u_mps), 600)
    assert not np.allclose(indep[:, 0, :3], indep[:, 1, :3], atol=0.1)


def test_frozen_field_seeding_none_and_mean_wind():
    cfg = WindConfig(MODERATE, 3.0, 270.0)
    pos = np.array([[1.0, 2.0, 4.0], [-3.0, 0.5, 6.0]])

    def series(seed: int) -> np.ndarray:
        field = FrozenDrydenField(cfg, 2, 0.01, np.random.default_rng(seed), 0.5, grid_shape=(256, 16))
        return np.stack(
            [
                np.hstack([(s := field.step(pos[:, 2], pos_enu_m=pos)).vel_enu_mps, s.omega_gust_flu_radps])
                for _ in range(50)
            ]
        )

    assert np.array_equal(series(4), series(4))
    assert not np.allclose(series(4), series(5))
    calm = FrozenDrydenField(WindConfig(TurbulenceIntensity.NONE, 3.0, 270.0), 2, 0.01, np.random.default_rng(0), 0.5)
    s = calm.step(pos[:, 2], pos_enu_m=pos)
    assert np.allclose(s.vel_enu_mps, [[3.0, 0.0, 0.0]] * 2) and np.all(s.omega_gust_flu_radps == 0.0)
    with pytest.raises(ValueError, match="pos_enu_m"):
        FrozenDrydenField(cfg, 2, 0.01, np.random.default_rng(0), 0.5, grid_shape=(64, 8)).step(
            pos[:, 2], pos_enu_m=np.full((2, 3), np.nan)
        )


def test_frozen_field_scales_sigma_with_vehicle_altitude():
    field = FrozenDrydenField(
        WindConfig(MODERATE, 6.0, 45.0),
        2,
        0.01,
        np.random.default_rng(6),
        0.5,
        field_alt_m=5.0,
        grid_shape=(256, 32),
        cell_m=(1.0, 1.0),
    )
    pos = np.array([[3.0, 4.0, 5.0], [3.0, 4.0, 2.0]])  # same point; 5 m and 2 m (clipped to 10 ft)
    s = field.step(np.array([5.0, 2.0]), pos_enu_m=pos)
    uv_ratio = ref_scales(2.0, 30.0)["sigma_u"] / ref_scales(5.0, 30.0)["sigma_u"]  # 1.9630 / 1.9411
    assert np.allclose(s.gust_uvw_mps[1], s.gust_uvw_mps[0] * [uv_ratio, uv_ratio, 1.0], rtol=1e-12)
    assert uv_ratio == pytest.approx(1.0113, abs=1e-4)
