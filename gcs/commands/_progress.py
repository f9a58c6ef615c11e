"""Progress lines for ``gcs run`` / ``gcs fly`` (the CLI decides what the user sees)."""

from __future__ import annotations

import sys
from typing import TextIO

from gcs.flight import Progress


def _fmt(value) -> str:
    """A figure for a summary line: 3 significant digits, ``n/a`` for none."""
    return "n/a" if value is None else f"{value:.3g}"


def formation_figures_text(f: dict) -> str:
    """The formation figures of a report.json ``formation`` section, one line (pure)."""
    tol = f.get("tolerances") or {}
    tracking = f"tracking {_fmt(f.get('tracking_error_m'))} m"
    if tol.get("tracking_m") is not None:
        tracking += f" (tolerance {_fmt(tol['tracking_m'])} m)"
    return (
        f"references: radius error {_fmt(f.get('reference_radius_error_m'))} m, spacing error "
        f"{_fmt(f.get('reference_spacing_error_m'))} m; {tracking}; measured: radius error "
        f"{_fmt(f.get('radius_error_m'))} m, spacing error {_fmt(f.get('spacing_error_m'))} m; "
        f"min separation {_fmt(f.get('min_separation_m'))} m, time to converge "
        f"{_fmt(f.get('time_to_converge_s'))} s"
        + (
            f"; positions reported to within {_fmt(f['geometry_uncertainty_m'])} m"
            if f.get("geometry_uncertainty_m") is not None
            else ""
        )
    )


def result_formation(result) -> dict:
    """The figures of a :class:`gcs.flight.FlightResult` in report.json ``formation`` keys (pure)."""
    c, m, tol = result.final_check, result.final_metrics, result.tolerances

    def finite(x):
        return None if x is None or x != x or x in (float("inf"), float("-inf")) else float(x)

    return {
        "reference_radius_error_m": finite(c.ref_radius_error_m) if c else None,
        "reference_spacing_error_m": finite(c.ref_spacing_error_m) if c else None,
        "tracking_error_m": finite(c.tracking_error_m) if c else None,
        "tolerances": {"tracking_m": tol.tracking_m} if tol else None,
        "radius_error_m": finite(m.radius_error_m) if m else None,
        "spacing_error_m": finite(m.spacing_error_m) if m and m.n_active >= 2 else None,
        "min_separation_m": finite(result.min_separation_m),
        "time_to_converge_s": finite(result.time_to_converge_s),
        "geometry_uncertainty_m": result.formation_section().get("geometry_uncertainty_m"),
    }


def ending_lines(result) -> list[str]:
    """One line per vehicle of a :class:`gcs.flight.FlightResult` that did not end landed and
    disarmed, saying how it ended (pure)."""
    from gcs.flight import Ending

    return [
        f"  vehicle {sysid}: {o.ending.value}"
        for sysid, o in sorted(result.vehicles.items())
        if o.ending is not Ending.LANDED_DISARMED
    ]


def report_ending_lines(report: dict) -> list[str]:
    """:func:`ending_lines` from a report.json (pure)."""
    from gcs.flight import Ending

    lines = []
    for sysid, v in sorted(report.get("vehicles", {}).items(), key=lambda kv: int(kv[0])):
        ending = v.get("ending")
        if ending and ending != Ending.LANDED_DISARMED.name.lower():
            lines.append(f"  vehicle {sysid}: {Ending[ending.upper()].value}")
    return lines


class ProgressPrinter:
    """Prints one line per event and a status line about once a mission second, to ``stream``."""

    def __init__(self, stream: TextIO = sys.stderr, quiet: bool = False) -> None:
        self.stream = stream
        self.quiet = quiet

    def __call__(self, p: Progress) -> None:
        if self.quiet and not p.message.startswith("phase"):
            return
        distance = (
            "" if p.distance_to_formation_m is None else f"  distance to formation {p.distance_to_formation_m:6.3f} m"
        )
        if p.tracking_error_m is not None:
            distance += f", tracking {p.tracking_error_m:6.3f} m"
        line = (
            f"[{p.mission_time_s:7.1f} s] {p.phase.value:<18} {p.vehicles_connected}/{p.vehicles_expected} "
            f"vehicles{distance}"
        )
        if p.message:
            line += f"  {p.message}"
        print(line, file=self.stream, flush=True)

    def notice(self, text: str) -> None:
        print(text, file=self.stream, flush=True)
