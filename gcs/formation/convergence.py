"""When a formation counts as converged: the rule the ground station and ``gcs simulate`` judge by (pure).

The ground station controls the **references** (the virtual structure of SPEC §5) and measures the
vehicles' **reported positions**, which are their autopilots' estimates. A real autopilot's estimate
wanders by centimetres in a hover (GPS, barometer, estimator), so the measured formation never holds
a tolerance of a couple of centimetres, while the references do. The rule therefore has two parts:

* **reference geometry** (:attr:`Tolerances.radius_m`, :attr:`Tolerances.spacing_m`): every active
  reference within the radius tolerance of the circle of radius ``d_targ`` about T, every neighbour
  spacing within the spacing tolerance of ``d_near`` (thesis eq. 4.4), the references at the target
  altitude (within the radius tolerance) and slower than :attr:`Tolerances.speed_mps`, after the climb;
* **tracking** (:attr:`Tolerances.tracking_m`): every active vehicle's measured position within the
  tracking tolerance of its reference (3-D distance).

Both must hold together, continuously for ``hold_s`` (:func:`hold_step`; a lapse restarts the hold).
The functions take floats or NumPy arrays of any shape (one element per formation), so the
ground station (one formation) and the Monte-Carlo engine (many at once) apply the same rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs.formation.metrics import FormationMetrics, formation_metrics

#: Converged also means settled: no reference faster than this, m/s.
REFERENCE_SPEED_TOL_MPS = 0.1


@dataclass(frozen=True)
class Tolerances:
    """The convergence tolerances of a mission (``[formation]``), m and m/s."""

    radius_m: float
    """Reference distance to T within this of ``d_targ``; reference altitude within this of the target."""
    spacing_m: float
    """Reference neighbour spacings within this of ``d_near``."""
    tracking_m: float
    """Measured position within this of its reference, every active vehicle (3-D distance)."""
    speed_mps: float = REFERENCE_SPEED_TOL_MPS
    """References slower than this."""


@dataclass(frozen=True)
class CheckFigures:
    """One check of the formation: what the rule looks at, m and m/s (NaN where undefined)."""

    after_climb: bool
    """The climb is over (the references can be at the target altitude)."""
    ref_radius_error_m: float
    """max_i | |r_i - T| - d_targ | over the active references (horizontal)."""
    ref_spacing_error_m: float
    """max | d_ij - d_near | over each active reference's two nearest neighbours (0 below two)."""
    ref_altitude_error_m: float
    """max_i | z_ref,i - target altitude |."""
    ref_speed_mps: float
    """Largest horizontal reference speed."""
    tracking_error_m: float
    """max_i |p_i - r_i| (3-D) over the active vehicles: measured against reference."""


def converged_now(
    after_climb,
    ref_radius_error_m,
    ref_spacing_error_m,
    ref_altitude_error_m,
    ref_speed_mps,
    tracking_error_m,
    tol: Tolerances,
):
    """True where the formation meets the rule at this check (elementwise; NaN never meets it)."""
    return (
        np.asarray(after_climb, bool)
        & (np.asarray(ref_radius_error_m) <= tol.radius_m)
        & (np.asarray(ref_spacing_error_m) <= tol.spacing_m)
        & (np.asarray(ref_altitude_error_m) <= tol.radius_m)
        & (np.asarray(ref_speed_mps) <= tol.speed_mps)
        & (np.asarray(tracking_error_m) <= tol.tracking_m)
    )


def figures_converged(fig: CheckFigures, tol: Tolerances) -> bool:
    """:func:`converged_now` of one check."""
    return bool(
        converged_now(
            fig.after_climb,
            fig.ref_radius_error_m,
            fig.ref_spacing_error_m,
            fig.ref_altitude_error_m,
            fig.ref_speed_mps,
            fig.tracking_error_m,
            tol,
        )
    )


def hold_step(held_since_s, ok, t_s, hold_s: float):
    """The continuous-hold rule, one check: ``(held_since_s, done)`` after a check at ``t_s`` (s).

    ``held_since_s`` is when the current hold began (NaN: not holding). A check that meets the rule
    starts a hold (or continues it); one that does not ends it. ``done`` once a hold has lasted
    ``hold_s``. Elementwise over arrays; floats in, a float and a bool out.
    """
    held = np.asarray(held_since_s, float)
    ok = np.asarray(ok, bool)
    t = np.asarray(t_s, float)
    held = np.where(ok, np.where(np.isnan(held), t, held), np.nan)
    done = ok & (t - held >= hold_s)
    if held.ndim == 0:
        return float(held), bool(done)
    return held, done


def check_figures(
    t_s: float,
    climb_time_s: float,
    ref_pos_enu_m: np.ndarray,
    ref_vel_enu_mps: np.ndarray,
    meas_pos_enu_m: np.ndarray,
    target_xy_m: np.ndarray,
    d_targ_m: float,
    target_alt_m: float,
) -> CheckFigures:
    """The figures of one formation (``k`` active vehicles): references ``(k, 3)`` world ENU, m and m/s,
    measured positions ``(k, 3)``, T ``(2,)``; ``t_s`` mission seconds since the formation began."""
    ref = np.asarray(ref_pos_enu_m, float).reshape(-1, 3)
    meas = np.asarray(meas_pos_enu_m, float).reshape(-1, 3)
    vel = np.asarray(ref_vel_enu_mps, float).reshape(-1, 3)
    if len(ref) == 0:
        nan = math.nan
        return CheckFigures(t_s >= climb_time_s, nan, nan, nan, nan, nan)
    m = formation_metrics(ref[:, :2], target_xy_m, d_targ_m, vel_xy_mps=vel[:, :2])
    tracking = float(np.max(np.linalg.norm(meas - ref, axis=1)))
    return CheckFigures(
        after_climb=bool(t_s >= climb_time_s),
        ref_radius_error_m=m.radius_error_m,
        ref_spacing_error_m=m.spacing_error_m,
        ref_altitude_error_m=float(np.max(np.abs(ref[:, 2] - target_alt_m))),
        ref_speed_mps=m.max_speed_mps,
        tracking_error_m=tracking,
    )


def is_converged(
    metrics: FormationMetrics,
    *,
    radius_tol_m: float = 0.01,
    spacing_tol_m: float = 0.01,
    speed_tol_mps: float | None = 0.01,
) -> bool:
    """True when radius and spacing errors are within tolerance and (if velocities
    were measured and ``speed_tol_mps`` is not None) every speed is below it."""
    ok = metrics.radius_error_m <= radius_tol_m and metrics.spacing_error_m <= spacing_tol_m
    if speed_tol_mps is not None and not math.isnan(metrics.max_speed_mps):
        ok = ok and metrics.max_speed_mps <= speed_tol_mps
    return bool(ok)


# ---------------------------------------------------------------- the records and the verdict
#
# The flight records its tolerances once (config_record) and every check (check_record); the
# report replays the checks (replay) and both build the report's formation section from the
# same records (formation_section), so the flight and the log give the same figures.


def config_record(
    sysids,
    tol: Tolerances,
    *,
    hold_time_s: float,
    timeout_s: float,
    climb_time_s: float,
    d_targ_m: float,
    altitude_m: float,
    safety_distance_m: float,
) -> dict:
    """``/formation/config``: what the formation is judged by."""
    return {
        "sysids": [int(s) for s in sysids],
        "radius_tolerance_m": tol.radius_m,
        "spacing_tolerance_m": tol.spacing_m,
        "tracking_tolerance_m": tol.tracking_m,
        "speed_tolerance_mps": tol.speed_mps,
        "hold_time_s": hold_time_s,
        "timeout_s": timeout_s,
        "climb_time_s": climb_time_s,
        "d_targ_m": d_targ_m,
        "altitude_m": altitude_m,
        "safety_distance_m": safety_distance_m,
    }


def tolerances_of(config: dict) -> Tolerances:
    """The :class:`Tolerances` of a :func:`config_record`."""

    def value(key: str) -> float:
        v = config.get(key)
        return math.inf if v is None else float(v)

    return Tolerances(
        value("radius_tolerance_m"),
        value("spacing_tolerance_m"),
        value("tracking_tolerance_m"),
        value("speed_tolerance_mps"),
    )


def check_record(
    t_s: float,
    sysids,
    figures: CheckFigures,
    tracking_m,
    measured,
    measured_altitude_error_m: float,
    min_separation_m: float,
    phase: str = "",
) -> dict:
    """``/formation/check``: one check. ``tracking_m`` (k,) per vehicle, ``measured`` the
    :class:`gcs.formation.metrics.FormationMetrics` of the reported positions, ``min_separation_m`` the
    smallest measured separation since the previous check."""
    return {
        "t_s": float(t_s),
        "phase": phase,
        "sysids": [int(s) for s in sysids],
        "after_climb": figures.after_climb,
        "ref_radius_error_m": figures.ref_radius_error_m,
        "ref_spacing_error_m": figures.ref_spacing_error_m,
        "ref_altitude_error_m": figures.ref_altitude_error_m,
        "ref_speed_mps": figures.ref_speed_mps,
        "tracking_error_m": figures.tracking_error_m,
        "tracking_m": [float(d) for d in tracking_m],
        "radius_error_m": measured.radius_error_m,
        "spacing_error_m": measured.spacing_error_m,
        "altitude_error_m": measured_altitude_error_m,
        "speed_mps": measured.max_speed_mps,
        "d_near_m": measured.d_near_m,
        "min_separation_m": min_separation_m,
    }


def _value(x) -> float:
    return math.nan if x is None else float(x)


def check_ok(check: dict, tol: Tolerances) -> bool:
    """:func:`converged_now` of a :func:`check_record` (None fields: undefined, never met)."""
    return bool(
        converged_now(
            bool(check["after_climb"]),
            _value(check["ref_radius_error_m"]),
            _value(check["ref_spacing_error_m"]),
            _value(check["ref_altitude_error_m"]),
            _value(check["ref_speed_mps"]),
            _value(check["tracking_error_m"]),
            tol,
        )
    )


@dataclass
class Verdict:
    """Where the rule stands after some checks (the flight keeps one up to date; :func:`replay`
    rebuilds it from the records)."""

    tol: Tolerances
    hold_s: float
    held_since_s: float = math.nan
    converged: bool = False
    time_to_converge_s: float | None = None
    final: dict | None = None
    """The check that ended the formation (or the latest)."""
    tracking_max_in_hold_m: float | None = None
    """Largest tracking error over the checks of the current (or successful) hold."""

    def add(self, check: dict) -> tuple[bool, bool]:
        """Take one check; returns (holding, done). A check after ``done`` changes nothing."""
        if self.converged:
            return True, True
        self.final = check
        was_holding = not math.isnan(self.held_since_s)
        self.held_since_s, done = hold_step(self.held_since_s, check_ok(check, self.tol), check["t_s"], self.hold_s)
        holding = not math.isnan(self.held_since_s)
        tracking = check.get("tracking_error_m")
        if holding:
            t = _value(tracking)
            prev = self.tracking_max_in_hold_m if was_holding else None
            self.tracking_max_in_hold_m = t if prev is None or not t <= prev else prev
        else:
            self.tracking_max_in_hold_m = None
        if done:
            self.converged, self.time_to_converge_s = True, self.held_since_s
        return holding, done


def replay(config: dict, checks) -> Verdict:
    """The :class:`Verdict` of recorded checks, in order, under the recorded ``config``."""
    verdict = Verdict(tolerances_of(config), float(config["hold_time_s"]))
    for check in checks:
        if verdict.add(check)[1]:
            break
    return verdict


def _finite(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def formation_section(
    config: dict | None, verdict: Verdict | None, outcome: dict | None, min_separation_m: float | None
) -> dict:
    """report.json ``formation`` (pure): the verdict, the figures of its final check, which vehicles
    were in the formation at the end (``outcome``: a ``/flight/outcome`` record) and the smallest
    measured separation over the flight."""
    out: dict = {"converged": False, "convergence": "NOT converged", "time_to_converge_s": None}
    for key in (
        "radius_error_m",
        "spacing_error_m",
        "altitude_error_m",
        "reference_radius_error_m",
        "reference_spacing_error_m",
        "reference_altitude_error_m",
        "tracking_error_m",
        "tracking_max_in_hold_m",
        "tracking_m",
        "d_near_m",
        "d_targ_m",
        "altitude_m",
        "safety_distance_m",
        "tolerances",
        "reported_accuracy_m",
        "geometry_uncertainty_m",
    ):
        out[key] = None
    vehicles = outcome.get("vehicles", []) if outcome else []
    in_formation = sorted(int(v["sysid"]) for v in vehicles if v.get("engaged") and not v.get("lost"))
    out["vehicles_in_formation"] = in_formation
    out["lost"] = sorted(int(v["sysid"]) for v in vehicles if v.get("lost"))
    out["min_separation_m"] = _finite(min_separation_m)
    if config is None or verdict is None:
        return out
    tol = verdict.tol
    out["tolerances"] = {
        "radius_m": tol.radius_m,
        "spacing_m": tol.spacing_m,
        "tracking_m": tol.tracking_m,
        "speed_mps": tol.speed_mps,
        "hold_time_s": verdict.hold_s,
    }
    out.update(
        d_targ_m=config.get("d_targ_m"),
        altitude_m=config.get("altitude_m"),
        safety_distance_m=config.get("safety_distance_m"),
    )
    if verdict.converged:
        out["converged"] = True
        out["time_to_converge_s"] = verdict.time_to_converge_s
        n, k = len(config.get("sysids") or vehicles), len(in_formation)
        out["convergence"] = "converged" if not vehicles or k == n else f"converged with {k} of {n}"
    final = verdict.final
    if final is not None:
        pair = len(final["sysids"]) >= 2
        out.update(
            radius_error_m=_finite(final.get("radius_error_m")),
            spacing_error_m=_finite(final.get("spacing_error_m")) if pair else None,
            altitude_error_m=_finite(final.get("altitude_error_m")),
            reference_radius_error_m=_finite(final.get("ref_radius_error_m")),
            reference_spacing_error_m=_finite(final.get("ref_spacing_error_m")) if pair else None,
            reference_altitude_error_m=_finite(final.get("ref_altitude_error_m")),
            tracking_error_m=_finite(final.get("tracking_error_m")),
            tracking_m={str(s): _finite(d) for s, d in zip(final["sysids"], final["tracking_m"])},
            d_near_m=_finite(final.get("d_near_m")),
        )
    out["tracking_max_in_hold_m"] = _finite(verdict.tracking_max_in_hold_m)
    accuracy = config.get("reported_accuracy_m") or {}
    out["reported_accuracy_m"] = dict(accuracy)
    known = [float(a) for a in accuracy.values() if a is not None]
    out["geometry_uncertainty_m"] = max(known) if known else None
    return out


__all__ = [
    "CheckFigures",
    "REFERENCE_SPEED_TOL_MPS",
    "Tolerances",
    "Verdict",
    "check_figures",
    "check_ok",
    "check_record",
    "config_record",
    "converged_now",
    "figures_converged",
    "formation_section",
    "hold_step",
    "is_converged",
    "replay",
    "tolerances_of",
]
