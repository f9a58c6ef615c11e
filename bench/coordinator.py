"""Benchmark the virtual-structure coordinator: prints JSON, never asserts.

Coordinator steps per second (one step advances every vehicle's virtual mass
by dt, including the neighbour search) for n in {5, 100, 250, 1000}, starting
from random positions spread so the formation is mid-manoeuvre (springs
stretched, limits active), plus the time of the neighbour search alone. The
step is one compiled call (:mod:`gcs.formation.law`), whose neighbour search
is a brute force over the active masses (:mod:`gcs.formation.neighbours`).

Run: .venv/bin/python bench/coordinator.py
"""

from __future__ import annotations

import json
import time

import numpy as np

from gcs.formation.coordinator import Coordinator
from gcs.formation.neighbours import nearest_neighbours
from gcs.formation.params import CoordinatorParams


def _bench(n: int, min_time_s: float = 1.0, max_steps: int = 20000) -> dict:
    rng = np.random.default_rng(n)
    # Start on a disc a few formation radii out, so the springs are stretched.
    radius_m = 6.0 + 0.2 * np.sqrt(n)
    r = radius_m * np.sqrt(rng.uniform(0.2, 1.0, n))
    th = rng.uniform(0, 2 * np.pi, n)
    start = np.column_stack([r * np.cos(th), r * np.sin(th)])
    params = CoordinatorParams(d_targ=max(2.0, 0.3 * n / (2 * np.pi)))
    c = Coordinator(params, start)
    dt_s = 0.02
    for _ in range(10):  # warm up
        c.step(dt_s, (0.0, 0.0))
    steps = 0
    t0 = time.perf_counter()
    while steps < max_steps and (time.perf_counter() - t0) < min_time_s:
        c.step(dt_s, (0.0, 0.0))
        steps += 1
    elapsed = time.perf_counter() - t0
    # Neighbour search alone on the final positions.
    reps = max(10, steps // 4)
    t1 = time.perf_counter()
    for _ in range(reps):
        nearest_neighbours(c.state.pos_xy_m, c.state.active)
    nb_s = (time.perf_counter() - t1) / reps
    step_s = elapsed / steps
    return {
        "n": n,
        "steps": steps,
        "steps_per_s": round(steps / elapsed, 1),
        "us_per_step": round(step_s * 1e6, 1),
        "vehicle_steps_per_s": round(n * steps / elapsed, 1),
        "neighbour_search": "compiled brute force",
        "neighbour_search_us": round(nb_s * 1e6, 1),
        "realtime_factor_at_50_hz": round(steps / elapsed / 50.0, 1),
    }


def main() -> None:
    results = [_bench(n) for n in (5, 100, 250, 1000)]
    print(
        json.dumps(
            {"benchmark": "gcs.formation.coordinator.Coordinator.step", "dt_s": 0.02, "results": results}, indent=2
        )
    )


if __name__ == "__main__":
    main()
