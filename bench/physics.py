"""Benchmark of the simulation core: prints one JSON line per batch size; never asserts.

One vehicle-step is one physics step of one vehicle with its controllers:
RK4 6-DOF dynamics at 500 Hz, IB attitude loop + mixer at 250 Hz and IB
position loop at 100 Hz (amortised over the physics steps), calm air (no
wind). The vehicles hover in closed loop at their setpoint while timed.

Targets on one core: >= 10,000 vehicle-steps/s at n = 1 and >= 100,000 at
n = 100.

Usage: python bench/physics.py [--seconds S]   (S: wall time per batch size, default 1.5)
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from vehicle_sim.airframe import load_airframe
from vehicle_sim.sim import ControllerKind, VehicleBatch


def measure(n: int, seconds: float) -> float:
    """Vehicle-steps per second for a batch of ``n`` IB vehicles hovering 2 m up."""
    airframe = load_airframe("os4")
    starts = np.zeros((n, 3))
    starts[:, 0] = 3.0 * np.arange(n)
    vb = VehicleBatch(airframe, n, rng=np.random.default_rng(0), controller=ControllerKind.IB, start_pos_enu_m=starts)
    everyone = np.arange(n)
    vb.set_armed(everyone, True)
    vb.set_reference(everyone, starts + [0.0, 0.0, 2.0], np.zeros(3), np.zeros(3), 0.0)
    vb.step(1000)  # compile, take off
    chunk = 100  # a multiple of the controller divisors (2 and 5)
    steps = 0
    t0 = time.perf_counter()
    while True:
        vb.step(chunk)
        steps += chunk
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            break
    return n * steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1.5, help="wall time per batch size")
    args = parser.parse_args()
    for n in (1, 10, 100, 1000):
        rate = measure(n, args.seconds)
        print(json.dumps({"n": n, "vehicle_steps_per_s": round(rate), "includes": "dynamics+ib"}), flush=True)


if __name__ == "__main__":
    main()
