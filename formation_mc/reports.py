"""report.json per seed (the same content as ``gcs run``'s) and the Monte-Carlo summary (pure).

A seed's report is built by gcs's own code: the flight part by
:func:`gcs.orchestrator.build_report_json` from the :class:`~gcs.flight.FlightResult`,
the tracking part by :func:`gcs.recording.report.tracking_json` from the
in-memory series, merged with :func:`gcs.recording.report.merge_report`, as
``gcs run`` merges the log's report into its report.json. Differences, all
documented in the values: ``messages`` counts are 0 with ``source`` "none"
(no MAVLink), ``log`` is null and ``figures`` empty, times are mission seconds
from arming (``gcs run`` counts from the start of the log, before the
connect and pre-flight phases), ``wall_time_s`` is the seed's share of its
batch's wall time, and a ``simulator`` entry says how the run was made.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation_mc.engine import SeedFlight
from gcs.mission import Controller, Mission, WindIntensity
from gcs.orchestrator import RunOptions, apply_overrides, build_report_json
from gcs.recording.report import RMS_KEYS, merge_report, tracking_json

PERCENTILES = (5, 50, 95)
FORMATION_METRICS = ("time_to_converge_s", "radius_error_m", "spacing_error_m", "min_separation_m")


def mission_for(mission: Mission, seed: int, controller: Controller | None, wind: WindIntensity | None) -> Mission:
    """The mission with the command line's overrides, as ``gcs run`` applies them."""
    return apply_overrides(mission, RunOptions(out_dir=Path("."), controller=controller, wind=wind, seed=seed))


def seed_report(mission: Mission, flight: SeedFlight, wall_time_s: float, simulator: dict[str, Any]) -> dict[str, Any]:
    """report.json content of one seed's flight (``mission`` already has the seed's overrides)."""
    report = build_report_json(mission, flight.result, wall_time_s)
    report["interrupted"] = False
    end_ns = int(round(flight.sim_time_s * 1e9))
    merge_report(
        report,
        {
            "vehicles": tracking_json(flight.tracks, 0, end_ns),
            "messages": {"rx": 0, "tx": 0, "logged": 0, "logged_rx": 0, "logged_tx": 0, "raw": 0, "source": "none"},
            "log": None,
            "figures": [],
        },
    )
    report["simulator"] = dict(simulator)
    return report


def stats(values: Sequence[float | None]) -> dict[str, Any]:
    """count (finite values), mean, std, min, p5, p50, p95, max of the finite values (None if none)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    out: dict[str, Any] = {"count": int(v.size)}
    if v.size == 0:
        out.update({k: None for k in ("mean", "std", "min", *(f"p{p}" for p in PERCENTILES), "max")})
        return out
    out.update(mean=float(v.mean()), std=float(v.std()), min=float(v.min()))
    out.update({f"p{p}": float(np.percentile(v, p)) for p in PERCENTILES})
    out["max"] = float(v.max())
    return out


def summarise(reports: Sequence[dict[str, Any]], wall_time_s: float) -> dict[str, Any]:
    """summary.json content over the seeds' reports (in seed order)."""
    if not reports:
        raise ValueError("summarise: no reports")
    first = reports[0]
    seeds = [r["seed"] for r in reports]
    converged = [r["seed"] for r in reports if r["formation"]["converged"]]
    success = [
        r["seed"] for r in reports if r["formation"]["converged"] and r["completed"] and not r["formation"]["lost"]
    ]
    sysids = sorted({s for r in reports for s in r["vehicles"]}, key=int)

    def rms_of(r, sysid, key):
        return ((r["vehicles"].get(sysid) or {}).get("rms") or {}).get(key)

    sim_total = float(sum(r["sim_time_s"] for r in reports))
    return {
        "mission": first["mission"],
        "mission_file": first["mission_file"],
        "controller": first["controller"],
        "wind": first["wind"],
        "seeds": seeds,
        "n_seeds": len(seeds),
        "converged": len(converged),
        "completed": sum(1 for r in reports if r["completed"]),
        "success": len(success),
        "not_converged_seeds": [s for s in seeds if s not in set(converged)],
        "formation": {k: stats([r["formation"][k] for r in reports]) for k in FORMATION_METRICS},
        "sim_time_s": stats([r["sim_time_s"] for r in reports]),
        "rms": {k: stats([rms_of(r, s, k) for r in reports for s in sysids]) for k in RMS_KEYS},
        "rms_by_vehicle": {s: {k: stats([rms_of(r, s, k) for r in reports]) for k in RMS_KEYS} for s in sysids},
        "wall_time_s": wall_time_s,
        "sim_time_s_total": sim_total,
        "realtime_factor": sim_total / wall_time_s if wall_time_s > 0 else None,
        "simulator": first.get("simulator", {}),
    }


def _cell(x) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def summary_markdown(summary: dict[str, Any]) -> str:
    """summary.md: counts and a per-metric table (mean, min, percentiles, max)."""
    cols = ("count", "mean", "std", "min", "p5", "p50", "p95", "max")
    lines = [
        f"# Monte-Carlo summary: `{summary['mission']}`",
        "",
        f"Controller {summary['controller']}, wind {summary['wind']}, {summary['n_seeds']} seeds "
        f"({_seed_text(summary['seeds'])}). Converged: **{summary['converged']} of {summary['n_seeds']}**; "
        f"completed (landed, disarmed): {summary['completed']}; success (exit 0 criterion): {summary['success']}.",
        "",
        f"Simulated {summary['sim_time_s_total']:.1f} mission s in {summary['wall_time_s']:.1f} wall s "
        f"(real-time factor {_cell(summary['realtime_factor'])}).",
        "",
        "| Metric | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    rows = [(f"formation.{k}", v) for k, v in summary["formation"].items()]
    rows.append(("sim_time_s", summary["sim_time_s"]))
    rows += [
        (f"rms e_{k} ({'rad' if k in ('phi', 'theta', 'psi') else 'm'}, all vehicles)", v)
        for k, v in summary["rms"].items()
    ]
    for name, st in rows:
        lines.append(f"| {name} | " + " | ".join(str(st[c]) if c == "count" else _cell(st[c]) for c in cols) + " |")
    if summary["not_converged_seeds"]:
        lines += ["", "Not converged: seeds " + ", ".join(map(str, summary["not_converged_seeds"])) + "."]
    lines += ["", "Per seed: `seed_<n>/report.json` (same fields as `gcs run`'s report.json).", ""]
    return "\n".join(lines)


def _seed_text(seeds: Sequence[int]) -> str:
    if not seeds:
        return "none"
    if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ",".join(map(str, seeds[:20])) + ("..." if len(seeds) > 20 else "")


__all__ = ["mission_for", "seed_report", "stats", "summarise", "summary_markdown"]
