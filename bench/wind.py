"""Benchmark DrydenWind.step: prints microseconds per step; never asserts.

Run: .venv/bin/python bench/wind.py
"""

from __future__ import annotations

import time

import numpy as np

from vehicle_sim.wind import DrydenWind, FrozenDrydenField, TurbulenceIntensity, WindConfig


def _bench(label: str, n: int, steps: int, alt_fn, speed_fn, yaw: bool = False) -> None:
    cfg = WindConfig(TurbulenceIntensity.MODERATE, mean_speed_mps=5.0, mean_from_deg=30.0)
    dt_s = 0.002
    wind = DrydenWind(cfg, n, dt_s, np.random.default_rng(1), rotor_span_m=0.6)
    yaw_rad = np.zeros(n) if yaw else None
    wind.step(alt_fn(0), speed_fn(0), yaw_rad)
    retunes0 = wind.retune_count
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        wind.step(alt_fn(k), speed_fn(k), yaw_rad)
    elapsed = time.perf_counter() - t0
    us = elapsed / steps * 1e6
    print(
        f"{label:<42s} n={n:4d}: {us:7.1f} us/step, {n * steps / elapsed / 1e6:6.2f} M vehicle-steps/s, "
        f"cell switches/step {(wind.retune_count - retunes0) / steps:.3f}, cells discretised {wind.cells_computed}"
    )


def main() -> None:
    rng = np.random.default_rng(0)
    for n in (1, 10, 100, 1000):
        steps = 20000 if n <= 100 else 2000
        alt = np.full(n, 5.0)
        spd = np.full(n, 5.0)
        _bench("hover (constant alt, airspeed)", n, steps, lambda k: alt, lambda k: spd)
    n = 100
    jitter = 5.0 + 0.1 * rng.standard_normal((1000, n))
    _bench("hover, airspeed jitter 0.1 m/s", n, 20000, lambda k: np.full(n, 5.0), lambda k: jitter[k % 1000])
    _bench(
        "climb 0 -> 20 m at 1 m/s (retuning)",
        n,
        10000,
        lambda k: np.full(n, 1.0 * k * 0.002),
        lambda k: np.full(n, 5.0),
    )
    walk_alt = 5.0 + np.cumsum(0.01 * rng.standard_normal((20001, n)), axis=0)
    walk_spd = np.abs(5.0 + np.cumsum(0.01 * rng.standard_normal((20001, n)), axis=0))
    _bench("random walk in altitude and airspeed", n, 20000, lambda k: walk_alt[k], lambda k: walk_spd[k])
    _bench("hover with yaw rotation of p,q,r", n, 20000, lambda k: np.full(n, 5.0), lambda k: np.full(n, 5.0), yaw=True)
    _bench_frozen(100, 20000)


def _bench_frozen(n: int, steps: int) -> None:
    cfg = WindConfig(TurbulenceIntensity.MODERATE, mean_speed_mps=5.0, mean_from_deg=30.0)
    t0 = time.perf_counter()
    field = FrozenDrydenField(cfg, n, 0.002, np.random.default_rng(1), rotor_span_m=0.6)
    init_s = time.perf_counter() - t0
    rng = np.random.default_rng(2)
    pos = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), np.full(n, 5.0)])
    alt, spd = pos[:, 2].copy(), np.full(n, 5.0)
    field.step(alt, spd, pos_enu_m=pos)
    t0 = time.perf_counter()
    for _ in range(steps):
        field.step(alt, spd, pos_enu_m=pos)
    us = (time.perf_counter() - t0) / steps * 1e6
    print(
        f"{'frozen field (grid ' + str(field.grid_shape) + ')':<42s} n={n:4d}: {us:7.1f} us/step, "
        f"{n * steps / (us * steps / 1e6) / 1e6:6.2f} M vehicle-steps/s, synthesis {init_s:.2f} s"
    )


if __name__ == "__main__":
    main()
