"""``gcs simulate`` speed (target: >= 500x real time for the 5-vehicle mission). Prints JSON.

Real-time factor (RTF) = simulated mission seconds / wall seconds; for a
batch the aggregate counts every seed's mission seconds. Per case:

* ``one_seed``: one seed alone (``fly_batch`` in this process, after a warm-up
  flight so numba's cached kernels are loaded);
* ``batch``: ``--batch`` seeds in one batch (their vehicles stepped together);
* ``physics`` (once): :meth:`VehicleBatch.step` alone, ns per vehicle and
  physics step, fused and step by step, for one seed and for the batch;
* ``cli_jobs``: the user-facing command, ``python -m formation_mc --seeds 1-N
  --jobs J`` (process start, imports, report writing included), wall time of
  the whole command.

Each also gives ``rtf_cpu`` (mission seconds / CPU seconds of the simulating
process(es)): on a loaded machine the wall figure mostly measures the other
load, the CPU one is what an idle core would give. The load average before and
after is recorded. Missions: ``thesis_5quad`` as committed and the same with
``formation.separation_horizon_s = 0`` ("full flight": the separation guard
judges the current distance only, never along a predicted path; since the
guard also predicts along the coordinator's plan, both fly the calm thesis
mission in 40.5 s, the second without the roll-outs of the plan).

What is timed is :func:`formation_mc.engine.fly_batch`, whose physics is
:meth:`vehicle_sim.sim.VehicleBatch.step` in its fused form (one compiled
call per position step for every vehicle; ``tests/vehicle_sim/test_fused.py``
holds it to the step-by-step path).

Usage: ``python bench/simulate.py [--batch 100] [--jobs 2] [--seeds-cli 100] [--out FILE]``.
Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from formation_mc.engine import fly_batch  # noqa: E402
from gcs.mission import load_mission, parse_mission  # noqa: E402


def _missions():
    text = (ROOT / "missions" / "thesis_5quad.toml").read_text("utf-8")
    full = text.replace("safety_distance_m = 0.5", "safety_distance_m = 0.5\nseparation_horizon_s = 0.0")
    return {
        "thesis_5quad": load_mission(ROOT / "missions" / "thesis_5quad.toml"),
        "thesis_5quad_full_flight": parse_mission(
            full, "thesis_5quad (separation_horizon_s = 0)", base_dir=ROOT / "missions"
        ),
    }


def _fly(mission, seeds) -> dict:
    t0, c0 = time.monotonic(), time.process_time()
    flights = fly_batch(mission, seeds)
    wall, cpu = time.monotonic() - t0, time.process_time() - c0
    sim = sum(f.sim_time_s for f in flights)
    return {
        "seeds": len(seeds),
        "vehicles": len(seeds) * mission.n_vehicles,
        "mission_s_per_seed": flights[0].sim_time_s,
        "converged": sum(f.result.converged for f in flights),
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu, 3),
        "rtf_per_mission": round(flights[0].sim_time_s / wall * len(seeds), 1) if len(seeds) == 1 else None,
        "rtf_aggregate": round(sim / wall, 1),
        "rtf_cpu": round(sim / cpu, 1),
    }


def _physics(mission, seeds: int, ticks: int = 400) -> dict:
    """``VehicleBatch.step`` alone on the mission's batch (armed, climbing): fused against step by step."""
    import numpy as np

    from formation_mc.engine import build_batch

    out = {"vehicles": seeds * mission.n_vehicles}
    for name, fused in (("fused", True), ("step_by_step", False)):
        batch = build_batch(mission, list(range(1, seeds + 1)), fused=fused)
        batch.set_armed(np.arange(batch.n), True)
        batch.set_reference(np.arange(batch.n), batch.state.pos_enu_m + [0.0, 0.0, 3.0], [0.5, 0.0, 0.0], 0.0, 0.0)
        per_tick = batch.rates.divisors()[1]
        batch.step(200 * per_tick)  # off the ground
        t0, c0 = time.monotonic(), time.process_time()
        for _ in range(ticks):
            batch.step(per_tick)
        wall, cpu = time.monotonic() - t0, time.process_time() - c0
        steps = ticks * per_tick * batch.n
        out[name] = {
            "ns_per_vehicle_step_wall": round(wall / steps * 1e9, 1),
            "ns_per_vehicle_step_cpu": round(cpu / steps * 1e9, 1),
        }
    return out


def _cli(mission_path: Path, seeds: int, jobs: int, batch: int, extra_toml: str | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = mission_path
        if extra_toml is not None:
            path = Path(tmp) / mission_path.name
            path.write_text(extra_toml, "utf-8")
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.monotonic()
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "formation_mc",
                str(path),
                "--seeds",
                f"1-{seeds}",
                "--jobs",
                str(jobs),
                "--batch",
                str(batch),
                "--out",
                str(Path(tmp) / "out"),
                "-q",
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        wall = time.monotonic() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        summary = json.loads((Path(tmp) / "out" / "summary.json").read_text()) if proc.returncode in (0, 1) else {}
    sim = summary.get("sim_time_s_total", float("nan"))
    return {
        "seeds": seeds,
        "jobs": jobs,
        "batch": batch,
        "exit_code": proc.returncode,
        "converged": summary.get("converged"),
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "rtf_aggregate": round(sim / wall, 1),
        "rtf_cpu": round(sim / cpu, 1),
        "stderr_tail": proc.stderr.strip().splitlines()[-1:] if proc.returncode not in (0, 1) else [],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=100, help="seeds in the in-process batch case")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes in the command-line case")
    ap.add_argument("--seeds-cli", type=int, default=100, help="seeds in the command-line case")
    ap.add_argument("--skip-cli", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args()
    missions = _missions()
    out: dict = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "loadavg_before": [round(x, 2) for x in os.getloadavg()],
        },
        "target": "gcs simulate >= 500x real time for the 5-vehicle mission",
        "cases": {},
    }
    fly_batch(missions["thesis_5quad"], [0])  # warm-up: load the cached numba kernels
    text_full = (
        (ROOT / "missions" / "thesis_5quad.toml")
        .read_text("utf-8")
        .replace("safety_distance_m = 0.5", "safety_distance_m = 0.5\nseparation_horizon_s = 0.0")
    )
    out["physics"] = {
        "one_seed": _physics(missions["thesis_5quad"], 1, 2000),
        "batch": _physics(missions["thesis_5quad"], args.batch),
    }
    print(f"physics: {json.dumps(out['physics'])}", file=sys.stderr, flush=True)
    for name, mission in missions.items():
        case = {"one_seed": _fly(mission, [1]), "batch": _fly(mission, list(range(1, args.batch + 1)))}
        if not args.skip_cli:
            case["cli_jobs"] = _cli(
                ROOT / "missions" / "thesis_5quad.toml",
                args.seeds_cli,
                args.jobs,
                max(1, -(-args.seeds_cli // args.jobs)),
                None if name == "thesis_5quad" else text_full,
            )
        out["cases"][name] = case
        print(f"{name}: {json.dumps(case)}", file=sys.stderr, flush=True)
    out["machine"]["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    text = json.dumps(out, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", "utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
