"""The flight's monitor: convergence checks, the separation guard and the measured separation.

Convergence (:mod:`gcs.formation.convergence`) is judged on what the ground station controls and what it
can measure: the references it sends (the virtual structure within ``formation.radius_tolerance_m``
of the circle and ``formation.spacing_tolerance_m`` of ``d_near``, at the target altitude, settled)
and every vehicle's reported position within ``formation.tracking_tolerance_m`` of its reference,
held continuously for ``formation.hold_time_s`` (a lapse restarts the hold).
``time_to_converge_s`` is the start of the hold that succeeded. Every check is recorded
(``/formation/check``, with the mission's tolerances on ``/formation/config``), so ``gcs report``
recomputes the verdict from the log alone.

The separation guard (:mod:`gcs.formation.safety`) sees the flying vehicles' measured states and the
coordinator's plan; on HOLD every vehicle is pinned where it is. Lost vehicles' last known positions
count, as obstacles and in the minimum separation: they hover in their failsafe hold where the link
dropped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from gcs.clock import Clock
from gcs.flight.results import EventFn, Phase
from gcs.flight.roster import Member, Roster, measured
from gcs.flight.stream import SetpointStream
from gcs.formation.convergence import CheckFigures, Tolerances, Verdict, check_figures, check_record, config_record
from gcs.formation.metrics import FormationMetrics, formation_metrics
from gcs.formation.safety import PLAN_STEPS, GuardAction, SeparationGuard, predicted_min_separation_planned
from gcs.link import Message
from gcs.mission import Mission
from gcs.recording.recorder import json_safe


def reported_accuracy_m(msg: Message | None) -> float | None:
    """The horizontal position accuracy a vehicle reports, m: GPS_RAW_INT ``h_acc`` (mm, MAVLink 2;
    0 means unknown), or None (pure). eph is a dilution of precision, not a distance, and is not used."""
    if msg is None:
        return None
    h_acc_mm = msg.fields.get("h_acc") or 0
    return h_acc_mm * 1e-3 if h_acc_mm > 0 else None


def accuracy_statement(
    accuracy_m: dict[int, float | None], tol: Tolerances, widened_from_m: float | None = None
) -> str:
    """What the ground station can honestly judge, given the accuracy each vehicle reports (pure);
    ``widened_from_m``: the mission's tracking tolerance, when ``tol`` widened it to that accuracy."""
    judged = (
        f"the formation is judged in the vehicles' own position estimates: references within "
        f"{tol.radius_m:g} m (radius) and {tol.spacing_m:g} m (spacing), every vehicle within {tol.tracking_m:g} m "
        "of its reference"
        + (
            f" (the mission's {widened_from_m:g} m widened to the accuracy the vehicles report)"
            if widened_from_m is not None
            else ""
        )
    )
    known = {s: a for s, a in accuracy_m.items() if a is not None}
    if not known:
        return judged + "; the vehicles report no position accuracy (GPS_RAW_INT h_acc)"
    worst = max(known, key=known.get)
    return (
        judged + f"; they report their positions to within {known[worst]:.3g} m (GPS_RAW_INT h_acc, vehicle "
        f"{worst}), so the formation's true geometry is known to within that"
    )


def min_distance_m(pos_m: np.ndarray) -> float:
    """Smallest pairwise distance of the ``(k, 3)`` points, m (``k >= 2``; pure).

    A few points (the usual formation) as floats: NumPy's broadcasting or scipy's pdist cost tens of
    microseconds in call overhead alone, and this runs at the setpoint rate; many at once in NumPy.
    """
    if len(pos_m) <= 10:
        pts = pos_m.tolist()
        return min(math.dist(a, b) for i, a in enumerate(pts) for b in pts[i + 1 :])
    d = np.linalg.norm(pos_m[:, None, :] - pos_m[None, :, :], axis=2)
    d[np.diag_indices(len(pos_m))] = np.inf
    return float(d.min())


class SeparationTracker:
    """The smallest measured 3-D distance between two vehicles in the air: over the whole flight
    (``min_m``) and since the last convergence check (``since_check_m``), m."""

    def __init__(self, roster: Roster) -> None:
        self._roster = roster
        self.min_m = math.inf
        self.since_check_m = math.inf
        self._key: list = []  # the LOCAL_POSITION_NED messages the last measurement saw

    def track(self) -> None:
        """Measure the separation if some vehicle reported a new position (every setpoint tick)."""
        # Positions change with LOCAL_POSITION_NED (25 Hz, slower than the 50 Hz stream): while no
        # vehicle's latest one is new there is nothing new to measure. Tested first, on every
        # vehicle: sorting out which of them count costs more. A vehicle that starts or
        # stops counting is measured with its next position, at most one telemetry period later.
        roster = self._roster
        key = [
            m.vehicle.session.latest("LOCAL_POSITION_NED") if m.vehicle is not None else None for m in roster.members
        ]
        old = self._key
        if len(key) == len(old) and all(a is b for a, b in zip(key, old)):
            return
        self._key = key
        flying = [m for m in roster.members if m.flying and m.vehicle.state() is not None]
        # Lost vehicles at their last known positions count too: they hover in their failsafe hold.
        members = flying + roster.lost_airborne()
        if len(members) < 2:
            return
        d_m = min_distance_m(measured(members))
        self.min_m = min(self.min_m, d_m)
        self.since_check_m = min(self.since_check_m, d_m)

    def take_since_check(self) -> float:
        """``since_check_m``, and a new interval from now (a convergence check records it)."""
        d_m, self.since_check_m = self.since_check_m, math.inf
        return d_m


class FlightMonitor:
    """Judges the formation (:meth:`begin`, :meth:`check`) and guards its separation
    (:meth:`separation_guard`).

    Reads the roster's formation and what ``stream`` sent; ``guard`` is the separation guard that
    the stream obeys; ``separation`` the minimum-separation tracking the stream feeds. ``recorder``
    (or None) gets ``/formation/config`` and ``/formation/check``.
    """

    def __init__(
        self,
        mission: Mission,
        clock: Clock,
        roster: Roster,
        stream: SetpointStream,
        guard: SeparationGuard,
        separation: SeparationTracker,
        *,
        event: EventFn,
        recorder=None,
        time_ns: Callable[[], int],
    ) -> None:
        self._mission = mission
        self._clock = clock
        self._roster = roster
        self._stream = stream
        self.guard = guard
        """HOLD freezes the coordinator and holds every vehicle in place (read-only outside)."""
        self._separation = separation
        self._event = event
        self._recorder = recorder
        self._time_ns = time_ns
        fm = mission.formation
        self.tolerances = Tolerances(fm.radius_tolerance_m, fm.spacing_tolerance_m, fm.tracking_tolerance_m)
        """The tolerances the formation is judged by (the tracking one widened by :meth:`begin`)."""
        self.distance_m: float | None = None
        """Largest reference error at the last check, m (the progress line's distance to formation)."""
        self.tracking_m: float | None = None
        """Largest tracking error at the last check, m."""
        self.last_check: tuple[CheckFigures, FormationMetrics] | None = None
        """The figures and measured metrics of the last check."""

    def begin(self) -> tuple[dict, Verdict]:
        """Start judging the formation that just began: the tolerances (the tracking one widened to
        the accuracy the vehicles report, when the mission says so), said and recorded as
        ``/formation/config``. Returns that record and the convergence rule to feed."""
        mission, fm = self._mission, self._mission.formation
        formation = self._roster.formation
        accuracy = {m.sysid: reported_accuracy_m(m.vehicle.session.latest("GPS_RAW_INT")) for m in formation.members}
        known = [a for a in accuracy.values() if a is not None]
        widened_from_m = None
        if fm.tracking_tolerance_from_accuracy and known and max(known) > self.tolerances.tracking_m:
            widened_from_m = self.tolerances.tracking_m
            self.tolerances = replace(self.tolerances, tracking_m=max(known))
        tol = self.tolerances
        config = config_record(
            [m.sysid for m in self._roster.members],
            tol,
            hold_time_s=fm.hold_time_s,
            timeout_s=fm.timeout_s,
            climb_time_s=formation.plan.climb_time_s,
            d_targ_m=mission.coordinator.d_targ,
            altitude_m=mission.altitude.target_m,
            safety_distance_m=fm.safety_distance_m,
        )
        config["reported_accuracy_m"] = {str(k): v for k, v in accuracy.items()}
        self._event(accuracy_statement(accuracy, tol, widened_from_m))
        if self._recorder is not None:
            self._recorder.record_formation_config(self._time_ns(), config)
        return config, Verdict(tol, fm.hold_time_s)

    def check(self, t_s: float, phase: Phase) -> tuple[CheckFigures, FormationMetrics, dict] | None:
        """One convergence check of the flying formation members at ``t_s`` (mission s since the
        formation began; None: none is flying): the rule's figures (references sent at the last
        setpoint tick against the measured positions), the measured formation's metrics and the
        ``/formation/check`` record (as the log holds it: NaN and inf as None), which is recorded."""
        mission = self._mission
        formation = self._roster.formation
        flying = [m for m in formation.members if m.flying and m.vehicle.state() is not None]
        if not flying:
            return None
        pos = measured(flying)
        vel = np.array([m.vehicle.state().vel_enu_mps for m in flying]).reshape(-1, 3)
        ref_pos, ref_vel = self._stream.references_sent(flying)
        target_xy = mission.target_enu_m()[:2]
        figures = check_figures(
            t_s,
            formation.plan.climb_time_s,
            ref_pos,
            ref_vel,
            pos,
            target_xy,
            mission.coordinator.d_targ,
            mission.altitude.target_m,
        )
        metrics = formation_metrics(pos[:, :2], target_xy, mission.coordinator.d_targ, vel_xy_mps=vel[:, :2])
        alt_err_m = float(np.max(np.abs(pos[:, 2] - mission.altitude.target_m)))
        self.distance_m = max(figures.ref_radius_error_m, figures.ref_spacing_error_m, figures.ref_altitude_error_m)
        self.tracking_m = figures.tracking_error_m
        self.last_check = (figures, metrics)
        record = check_record(
            t_s,
            [m.sysid for m in flying],
            figures,
            np.linalg.norm(pos - ref_pos, axis=1),
            metrics,
            alt_err_m,
            self._separation.take_since_check(),
            phase.value,
        )
        # What the log will hold (NaN and inf become null there): the verdict and the report then
        # see the same numbers.
        record = json_safe(record)
        if self._recorder is not None:
            self._recorder.record_formation_check(self._time_ns(), record)
        return figures, metrics, record

    def separation_guard(self) -> GuardAction:
        """Feed the guard the flying vehicles' measured states; on HOLD pin every vehicle where it is."""
        members = self._roster.formation_members
        flying = [m for m in members if m.flying and m.vehicle.state() is not None]
        lost = self._roster.lost_airborne()  # obstacles at their last known positions, standing still
        if len(flying) + len(lost) < 2 or not flying or self._mission.formation.safety_distance_m <= 0.0:
            return self.guard.action
        vel = np.array([m.vehicle.state().vel_enu_mps for m in flying] + [np.zeros(3)] * len(lost)).reshape(-1, 3)
        pos = measured(flying + lost)
        d = self.guard.update(
            self._clock.now_s(),
            pos,
            vel,
            labels=[m.sysid for m in flying + lost],
            planned=lambda: self.planned_separation(flying, pos, vel),
        )
        if d.changed:
            if d.action is not GuardAction.FLY:
                for m in members:
                    if m.flying and m.vehicle.state() is not None:
                        m.hold_pos_enu_m = m.vehicle.state().pos_enu_m.copy()
            self._event(d.reason, warning=d.action is not GuardAction.FLY)
        return d.action

    def planned_separation(self, flying: Sequence[Member], pos: np.ndarray, vel: np.ndarray):
        """Closest approach along the coordinator's plan over the guard horizon (see gcs/safety.py),
        or None when there is no plan to follow (no coordinator yet, holding, a vehicle not in it).
        ``pos``, ``vel``: (n + l, 3) world ENU of the ``flying`` members, then of the lost ones."""
        formation = self._roster.formation
        if formation is None or self.guard.action is not GuardAction.FLY:
            return None
        c = formation.coordinator
        index = {id(m): k for k, m in enumerate(formation.members)}
        ks = [index.get(id(m), -1) for m in flying]
        if any(k < 0 or not c.state.active[k] for k in ks):
            return None
        mission = self._mission
        horizon_s = self.guard.config.horizon_s
        t_s = self._clock.now_s() - formation.t0_s
        moving = t_s >= (0.0 if mission.altitude.overlap else formation.plan.climb_time_s)
        # The references sent over the last LAG_WINDOW_S, then the plan: a vehicle that lags its
        # references (link latency, tracking lag) is still on this path, only behind.
        now_xy = c.state.pos_xy_m[ks]
        past = self._stream.recent_references_xy(ks) or [now_xy]
        path = past + [now_xy]
        if moving and horizon_s > 0.0:
            plan = c.rollout(horizon_s / PLAN_STEPS, mission.target_enu_m()[:2], PLAN_STEPS)
            path += list(plan[1:, ks])
        n = len(flying)
        # How far a vehicle is off that path (not behind along it): its distance to the nearest
        # recent reference. A vehicle pushed off its track shows here, a late one does not.
        recent = np.array(past + [c.state.pos_xy_m[ks]])  # (h, n, 2)
        margin = np.min(np.linalg.norm(recent - pos[None, :n, :2], axis=2), axis=0)
        return predicted_min_separation_planned(np.array(path), margin, pos[n:, :2])


__all__ = ["FlightMonitor", "SeparationTracker", "accuracy_statement", "min_distance_m", "reported_accuracy_m"]
