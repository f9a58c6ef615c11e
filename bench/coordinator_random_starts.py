"""Random-start sweep of the coordinator: prints JSON, never asserts.

For each neighbour rule / repulsion setting and each n, flies the virtual
masses (the pure coordinator, dt 0.02 s, no vehicles) from seeded random
starts: n points uniform in a 20 m square around T, pairwise >= 2 m apart.
Prints, per configuration and n, how many starts converged (radius and
spacing errors < 1 cm, every speed < 1 cm/s), the time to converge, and the
minimum separation over the whole run. This is the measurement behind the
safety distance stated in docs/coordinator.md and the coordinator tests.

Run: python bench/coordinator_random_starts.py [--n 3-12] [--seeds 20] [--config robust]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from gcs.formation.convergence import is_converged
from gcs.formation.coordinator import Coordinator
from gcs.formation.metrics import formation_metrics
from gcs.formation.params import CoordinatorParams, NeighbourRule

DT_S = 0.02

CONFIGS = {
    "spec": CoordinatorParams(),
    "angular": CoordinatorParams(neighbour_rule=NeighbourRule.ANGULAR),
    "robust": CoordinatorParams(neighbour_rule=NeighbourRule.ANGULAR, d_repel_m=1.0, k_repel=40.0, c_repel=20.0),
}


def random_start(rng: np.random.Generator, n: int, spacing_m: float = 2.0, half_width_m: float = 10.0) -> np.ndarray:
    """n points uniform in a square around T, pairwise >= spacing_m apart (bounded tries)."""
    pts: list[np.ndarray] = []
    for _ in range(10_000):
        if len(pts) == n:
            break
        q = rng.uniform(-half_width_m, half_width_m, 2)
        if all(np.linalg.norm(q - r) >= spacing_m for r in pts):
            pts.append(q)
    if len(pts) != n:
        raise RuntimeError(f"could not place {n} points {spacing_m} m apart")
    return np.array(pts)


def fly(start: np.ndarray, params: CoordinatorParams, duration_s: float, settle_s: float = 1.0) -> dict:
    """Step until converged for ``settle_s`` or ``duration_s``; converged time and min separation."""
    c = Coordinator(params, start)
    n = c.n
    iu = np.triu_indices(n, 1)
    min_sep = math.inf
    conv_at = None
    t_s = 0.0
    for k in range(int(round(duration_s / DT_S))):
        st = c.step(DT_S, (0.0, 0.0))
        t_s = (k + 1) * DT_S
        d = np.hypot(*(st.pos_xy_m[iu[0]] - st.pos_xy_m[iu[1]]).T)
        min_sep = min(min_sep, float(d.min()))
        if (k + 1) % 5 == 0:
            m = formation_metrics(st.pos_xy_m, (0.0, 0.0), params.d_targ, vel_xy_mps=st.vel_xy_mps)
            if is_converged(m):
                conv_at = t_s if conv_at is None else conv_at
                if t_s - conv_at >= settle_s:
                    break
            else:
                conv_at = None
    return {"converged_at_s": conv_at, "min_separation_m": min_sep}


def _range(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", default="3-12", help="formation sizes, e.g. 3-12 or 5 (default 3-12)")
    ap.add_argument("--seeds", type=int, default=20, help="random starts per size (default 20)")
    ap.add_argument(
        "--config",
        action="append",
        choices=sorted(CONFIGS),
        help="configuration(s) to sweep (default: all); robust = angular + repulsion",
    )
    ap.add_argument("--duration-s", type=float, default=80.0, help="give up after this long, s (default 80)")
    args = ap.parse_args(argv)
    sizes = _range(args.n)
    configs = args.config or list(CONFIGS)
    out: dict = {
        "dt_s": DT_S,
        "seeds_per_n": args.seeds,
        "start": "uniform in a 20 m square, >= 2 m apart",
        "converged": "radius and spacing errors < 0.01 m and speeds < 0.01 m/s",
        "configs": {},
    }
    t0 = time.monotonic()
    total = len(configs) * len(sizes) * args.seeds
    done = 0
    for name in configs:
        params = CONFIGS[name]
        rows = []
        for n in sizes:
            runs = []
            for seed in range(args.seeds):
                runs.append(fly(random_start(np.random.default_rng(seed * 100 + n), n), params, args.duration_s))
                done += 1
                print(f"\r{done}/{total} runs, {time.monotonic() - t0:.0f} s", end="", file=sys.stderr, flush=True)
            times = [r["converged_at_s"] for r in runs if r["converged_at_s"] is not None]
            seps = [r["min_separation_m"] for r in runs]
            rows.append(
                {
                    "n": n,
                    "converged": len(times),
                    "runs": len(runs),
                    "failed_seeds": [s for s, r in enumerate(runs) if r["converged_at_s"] is None],
                    "converge_time_s_max": round(max(times), 1) if times else None,
                    "converge_time_s_median": round(float(np.median(times)), 1) if times else None,
                    "min_separation_m": round(min(seps), 3),
                }
            )
        out["configs"][name] = {
            "params": {k: (v.value if hasattr(v, "value") else v) for k, v in vars(params).items()},
            "by_n": rows,
            "converged": sum(r["converged"] for r in rows),
            "runs": sum(r["runs"] for r in rows),
            "min_separation_m": min(r["min_separation_m"] for r in rows),
        }
    print(file=sys.stderr)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
