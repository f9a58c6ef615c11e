"""The mission runner: fly one formation mission over already-open links.

Phases (:class:`Phase`): connect (discover the mission's system ids),
pre-flight checks (origin, local position, stream rates), arm (each
vehicle's adapter takes control; PX4 needs setpoints flowing first, ArduPilot
takes off to 1 m), formation (the virtual-structure coordinator of
:mod:`gcs.coordinator` drives every vehicle; the altitude follows the quintic
climb, so the climb is part of this phase), hold (the
converged formation is held for ``formation.hold_time_s``), land, disarm.

Setpoints go out at ``setpoints.rate_hz`` (mission time, see
:mod:`gcs.clock`) with position, velocity, acceleration and yaw, through
each vehicle's adapter and in its own local NED (:class:`gcs.vehicle.Vehicle`).
A vehicle whose link falls silent (see :class:`gcs.session.SessionParams`)
is dropped from the coordinator: the rest re-space to the new ``d_near``.
When its link comes back during the formation it rejoins: if it is still
armed and airborne (its setpoint-loss failsafe held it in the air, PX4
``COM_OBL_RC_ACT`` hold / ArduPilot ``FS_GCS``-style brake) the ground station
streams a hold setpoint at its measured position, asks it back into
setpoint control (PX4 OFFBOARD, ArduPilot GUIDED) and re-adds its mass to
the coordinator at its measured position and velocity, and the formation
re-spaces for the larger count. A vehicle that landed or disarmed during its
failsafe stays out (taking off again amid a flying formation is a decision
for an operator, not for an automatic rejoin); it stays counted as lost.
Lost vehicles' last known positions count in the minimum separation (they
hover in their failsafe hold where the link dropped). One vehicle's failure
(refused arming, lost link) is recorded in its :class:`VehicleOutcome`,
never an exception that aborts the others.

Convergence (:mod:`gcs.convergence`) is judged on what the ground station controls and what it
can measure: the references it sends (the virtual structure within ``formation.radius_tolerance_m``
of the circle and ``formation.spacing_tolerance_m`` of ``d_near``, at the target altitude, settled)
and every vehicle's reported position within ``formation.tracking_tolerance_m`` of its reference,
held continuously for ``formation.hold_time_s`` (a lapse restarts the hold).
``time_to_converge_s`` is the start of the hold that succeeded. Every check is recorded
(``/formation/check``, with the mission's tolerances on ``/formation/config``), so ``gcs report``
recomputes the verdict from the log alone.

Landing and disarming are goals, not commands: each vehicle is worked down until its own
telemetry shows it landed and disarmed, retrying with backoff through every way its autopilot
accepts (:meth:`~gcs.autopilots.base.AutopilotAdapter.land_requests`) for as long as it is heard;
a lost acknowledgement is not a refusal when the vehicle's mode or landed state shows the
request took effect. A vehicle no longer heard is left to its own failsafe. :meth:`request_stop`
(the user's first Ctrl-C) ends the mission early and lands every vehicle the same way; each
vehicle's :class:`Ending` says how it ended.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import enum
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from gcs.autopilots import AdapterTimeouts, AutopilotAdapter, EngageError, adapter_for
from gcs.autopilots.base import KinematicLimits, fleet_limits, wait_until
from gcs.clock import Clock
from gcs.convergence import (
    CheckFigures,
    Tolerances,
    Verdict,
    check_figures,
    check_record,
    config_record,
    formation_section,
)
from gcs.coordinator import (
    Coordinator,
    FormationMetrics,
    Stage,
    formation_metrics,
    quintic_profile,
    warm_up_compiled,
)
from gcs.limits import Plan, plan_needs, plan_within
from gcs.link import Link, Message
from mavwire.enums import MavAutopilot, MavLandedState, MavResult
from gcs.mission import Autopilot, Mission, VehicleLimits
from gcs.recording.recorder import json_safe
from gcs.safety import (
    LAG_WINDOW_S,
    PLAN_STEPS,
    GuardAction,
    GuardConfig,
    SeparationGuard,
    predicted_min_separation_planned,
)
from gcs.session import SessionParams, VehicleSession, discover
from gcs.vehicle import SetpointBatch, Vehicle, attitude_quats_enu_wxyz
from geoframes.frames import quat_from_euler_wxyz
from geoframes.geodesy import geodetic_from_enu

log = logging.getLogger(__name__)


# At most this many coordinator steps per setpoint tick when catching up after a stall.
_MAX_CATCH_UP_STEPS = 25
# A coordinator step or a 10 Hz record counts as due this long before its instant (mission s): the
# instants and the clock are float sums that land on the same grid by different roundings.
_STEP_DUE_EPS_S = 1e-6
# Landing: the first wait for a request to show in the vehicle's telemetry, and the longest, mission s.
_LAND_BACKOFF_S = 1.0
_LAND_BACKOFF_MAX_S = 8.0
# Rounds of re-arming vehicles that disarmed themselves before the formation started.
_REARM_ROUNDS = 3
# Ask a vehicle that left setpoint control back at most this often, mission s.
_RESUME_PERIOD_S = 2.0
# A rejoining vehicle's position and heartbeat must be at most this old, mission s.
_REJOIN_FRESH_S = 1.0
# Wait this long for a rejoining vehicle to enter setpoint control, mission s (then try again later).
_REJOIN_TIMEOUT_S = 5.0


def coordinator_steps_due(coordinator_t_s: float, horizontal_t_s: float, period_s: float,
                          max_steps: int = _MAX_CATCH_UP_STEPS) -> int:
    """How many coordinator steps of ``period_s`` bring it from ``coordinator_t_s`` up to
    ``horizontal_t_s`` (mission s since the horizontal motion began; at most ``max_steps``; pure).

    A step is due when it ends at most :data:`_STEP_DUE_EPS_S` after ``horizontal_t_s``. In lockstep
    the formation starts at a vehicle time stamp, on the grid of the setpoint ticks, so every tick
    falls on a step boundary: compared exactly, rounding in the two float sums of periods would decide
    it, some tick would take 0 steps and a later one 2, and the references would skip a step (the
    tracking errors then differ from the 1x run's, which rounds differently).
    """
    n = 0
    while n < max_steps and coordinator_t_s + (n + 1) * period_s <= horizontal_t_s + _STEP_DUE_EPS_S:
        n += 1
    return n


def next_record_due_s(now_s: float, due_s: float, period_s: float) -> float | None:
    """The 10 Hz Foxglove records: None if none is due at ``now_s`` (mission s), else the next
    instant one is due (pure).

    The instants lie on a grid of ``period_s`` from the first record, and one is due
    :data:`_STEP_DUE_EPS_S` before its instant; a loop that fell more than a period behind starts a
    new grid. Testing ``now - last record >= period`` instead would miss the instant by rounding at
    many records in lockstep, where the ticks fall on it, and take the next tick: the channels
    would run below 10 Hz.
    """
    if now_s < due_s - _STEP_DUE_EPS_S:
        return None
    following_s = due_s + period_s
    return following_s if following_s > now_s else now_s + period_s


#: Telemetry the ground station asks each vehicle for (simulated Hz). Enough for the
#: formation (positions), the tracking report (targets against actuals) and the log;
#: every message costs ground-station CPU, and a CPU-starved ground station stalls its
#: setpoint stream (PX4 then leaves OFFBOARD).
TELEMETRY_RATES_HZ: tuple[tuple[str, float], ...] = (
    ("LOCAL_POSITION_NED", 25.0),
    # Targets at the rate of their actuals: the vehicle sends same-rate streams on the same
    # tick, so the report compares reference and actual at one time_boot_ms (SPEC §6).
    ("POSITION_TARGET_LOCAL_NED", 25.0),
    ("ATTITUDE", 25.0),
    ("ATTITUDE_TARGET", 25.0),
    ("EXTENDED_SYS_STATE", 2.0),
    ("SYS_STATUS", 1.0),
    ("GLOBAL_POSITION_INT", 2.0),
    ("HOME_POSITION", 0.5),
    ("GPS_GLOBAL_ORIGIN", 0.5),
    # The accuracy the vehicle claims for its position (h_acc, v_acc): what the report can promise.
    ("GPS_RAW_INT", 1.0),
)


def reported_accuracy_m(msg: Message | None) -> float | None:
    """The horizontal position accuracy a vehicle reports, m: GPS_RAW_INT ``h_acc`` (mm, MAVLink 2;
    0 means unknown), or None (pure). eph is a dilution of precision, not a distance, and is not used."""
    if msg is None:
        return None
    h_acc_mm = msg.fields.get("h_acc") or 0
    return h_acc_mm * 1e-3 if h_acc_mm > 0 else None


def accuracy_statement(accuracy_m: dict[int, float | None], tol: Tolerances,
                       widened_from_m: float | None = None) -> str:
    """What the ground station can honestly judge, given the accuracy each vehicle reports (pure);
    ``widened_from_m``: the mission's tracking tolerance, when ``tol`` widened it to that accuracy."""
    judged = (f"the formation is judged in the vehicles' own position estimates: references within "
              f"{tol.radius_m:g} m (radius) and {tol.spacing_m:g} m (spacing), every vehicle within {tol.tracking_m:g} m "
              "of its reference"
              + (f" (the mission's {widened_from_m:g} m widened to the accuracy the vehicles report)"
                 if widened_from_m is not None else ""))
    known = {s: a for s, a in accuracy_m.items() if a is not None}
    if not known:
        return judged + "; the vehicles report no position accuracy (GPS_RAW_INT h_acc)"
    worst = max(known, key=known.get)
    return (judged + f"; they report their positions to within {known[worst]:.3g} m (GPS_RAW_INT h_acc, vehicle "
            f"{worst}), so the formation's true geometry is known to within that")


def _autopilot_name(autopilot: int) -> str:
    """``PX4``, ``ArduPilot`` or ``autopilot <MAV_AUTOPILOT number>`` for a HEARTBEAT's field."""
    names = {MavAutopilot.PX4: "PX4", MavAutopilot.ARDUPILOTMEGA: "ArduPilot"}
    return names.get(autopilot, f"autopilot {autopilot}")


def _min_distance_m(pos_m: np.ndarray) -> float:
    """Smallest pairwise distance of the ``(k, 3)`` points, m (``k >= 2``).

    A few points (the usual formation) as floats: NumPy's broadcasting or scipy's pdist cost tens of
    microseconds in call overhead alone, and this runs at the setpoint rate; many at once in NumPy.
    """
    if len(pos_m) <= 10:
        pts = pos_m.tolist()
        return min(math.dist(a, b) for i, a in enumerate(pts) for b in pts[i + 1:])
    d = np.linalg.norm(pos_m[:, None, :] - pos_m[None, :, :], axis=2)
    d[np.diag_indices(len(pos_m))] = np.inf
    return float(d.min())


class Phase(enum.Enum):
    CONNECT = "connect"
    PREFLIGHT = "pre-flight checks"
    ARM = "arm"
    FORMATION = "formation"
    HOLD = "hold"
    LAND = "land"
    DISARM = "disarm"
    DONE = "done"


@dataclass(frozen=True)
class Progress:
    """What the CLI shows while a mission runs."""

    phase: Phase
    mission_time_s: float
    vehicles_connected: int
    vehicles_expected: int
    distance_to_formation_m: float | None
    """Largest of the radius, spacing and altitude errors of the references, m (None before the
    formation starts)."""
    message: str = ""
    tracking_error_m: float | None = None
    """Largest distance of a vehicle's reported position from its reference, m (None before the
    formation starts)."""


class Ending(enum.Enum):
    """How a vehicle ended the mission."""

    LANDED_DISARMED = "landed and disarmed"
    LANDED_BY_FAILSAFE = "landed by its own failsafe"
    """Its link was lost; it was heard again on the ground (or disarmed)."""
    LOST_AIRBORNE = "lost while airborne, left to its own failsafe"
    LEFT_AIRBORNE = "left airborne by the user"
    LANDED_ARMED = "landed, still armed"
    """The user stopped the ground station before the vehicle disarmed."""
    NEVER_FLEW = "never flew"
    """Not found, refused its pre-flight checks or arming, or the mission ended before it armed."""


ProgressFn = Callable[[Progress], None]


@dataclass(frozen=True)
class FlightTimeouts:
    """Mission-time limits of the phases that wait on vehicles, s."""

    connect_s: float = 60.0
    preflight_s: float = 120.0
    """Origin and local position (ArduPilot SITL sets its origin after ~20 s)."""
    arm_s: float = 120.0
    """Estimator warm-up: arming is retried this long (ArduPilot SITL ~42 s)."""
    land_s: float = 60.0
    """A vehicle still airborne this long after its landing began is reported and asked again
    (the ground station never gives up on a vehicle it hears)."""
    disarm_s: float = 3.0
    """On the ground and still armed this long: the ground station asks it to disarm (autopilots
    disarm by themselves after landing, PX4 ``COM_DISARM_LAND``, ArduPilot's LAND mode)."""


@dataclass
class VehicleOutcome:
    """How one vehicle fared."""

    sysid: int
    autopilot: str = ""
    connected: bool = False
    engaged: bool = False
    lost: bool = False
    """Out of the formation at the end (link lost, or back but landed during its failsafe)."""
    times_lost: int = 0
    """How often the ground station declared the vehicle lost."""
    rejoined: int = 0
    """How often it rejoined the formation after its link came back."""
    landed_in_failsafe: bool = False
    """Its link came back with it on the ground or disarmed: it stayed out."""
    landed: bool = False
    disarmed: bool = False
    error: str | None = None
    final_position_enu_m: list[float] | None = None
    ending: Ending = Ending.NEVER_FLEW
    """How it ended (set when the mission ends)."""
    land_requests: int = 0
    """Land requests sent to it (each retried by the session when its acknowledgement is lost)."""


@dataclass
class FlightResult:
    """Outcome of a mission (see :meth:`completed`)."""

    vehicles: dict[int, VehicleOutcome]
    converged: bool = False
    final_metrics: FormationMetrics | None = None
    time_to_converge_s: float | None = None
    """Mission seconds from the start of the formation phase to first convergence."""
    min_separation_m: float = math.inf
    """Smallest 3-D distance between two flying vehicles, measured, over the whole flight, m."""
    mission_time_s: float = 0.0
    """Mission (simulated) seconds from the first vehicle heard to the end (from the start of the
    connect phase if none was heard)."""
    final_check: CheckFigures | None = None
    """The convergence rule's figures at the last check (references and tracking)."""
    tolerances: Tolerances | None = None
    """The tolerances the formation was judged by."""
    config: dict | None = None
    """The ``/formation/config`` record (None: the formation never started)."""
    verdict: Verdict | None = None
    """The convergence rule's state at the end (its ``final`` check record holds the figures)."""
    stopped_by_user: bool = False
    """The user stopped the mission (first Ctrl-C): it ended early and every vehicle was landed."""
    first_heard_wall_s: float | None = None
    """Monotonic wall time at which the first vehicle was heard (None: none was)."""
    wall_time_s: float | None = None
    """Wall seconds from the first vehicle heard to the end (None: none was heard). Before it the
    clock has no vehicle to follow and runs at the nominal speed-up while simulators start."""
    errors: list[str] = field(default_factory=list)

    @property
    def completed(self) -> bool:
        """Every vehicle flew and every vehicle still linked landed and disarmed (a lost one may
        have been left to its own failsafe)."""
        return not self.errors and not self.stopped_by_user and all(
            v.engaged and v.ending in (Ending.LANDED_DISARMED, Ending.LANDED_BY_FAILSAFE, Ending.LOST_AIRBORNE)
            for v in self.vehicles.values())

    @property
    def lost_sysids(self) -> list[int]:
        """Vehicles out of the formation at the end (lost and not rejoined)."""
        return sorted(s for s, v in self.vehicles.items() if v.lost)

    @property
    def in_formation_sysids(self) -> list[int]:
        """Vehicles that flew and were in the formation at the end."""
        return sorted(s for s, v in self.vehicles.items() if v.engaged and not v.lost)

    @property
    def success(self) -> bool:
        """Exit status 0: completed, converged, no vehicle lost at the end (a formation that
        converged with k < n vehicles is reported, but is not success) and every vehicle landed
        and disarmed by the ground station."""
        return (self.completed and self.converged and not self.lost_sysids
                and all(v.ending is Ending.LANDED_DISARMED for v in self.vehicles.values()))

    def airborne_sysids(self) -> list[int]:
        """Vehicles whose ending says they may still be in the air."""
        return sorted(s for s, v in self.vehicles.items() if v.ending in (Ending.LOST_AIRBORNE, Ending.LEFT_AIRBORNE))

    def outcome_record(self) -> dict:
        """``/flight/outcome`` (without the separation since the last check): how it ended."""
        return {"completed": self.completed, "stopped_by_user": self.stopped_by_user, "errors": list(self.errors),
                "vehicles": [{"sysid": sysid, "ending": o.ending.name.lower(), "ending_text": o.ending.value,
                              "engaged": o.engaged, "lost": o.lost, "error": o.error}
                             for sysid, o in self.vehicles.items()]}

    def formation_section(self) -> dict:
        """report.json ``formation``, as :func:`gcs.recording.report.formation_json` rebuilds it from the log."""
        return formation_section(self.config, self.verdict, self.outcome_record(), self.min_separation_m)

    def convergence_text(self) -> str:
        """``converged``, ``converged with k of n`` (vehicles lost) or ``NOT converged``."""
        if not self.converged:
            return "NOT converged"
        n, k = len(self.vehicles), len(self.in_formation_sysids)
        return "converged" if k == n else f"converged with {k} of {n}"


class _Member:
    """Runner-side bookkeeping of one mission vehicle (index into the coordinator)."""

    def __init__(self, index: int, sysid: int) -> None:
        self.index = index
        self.sysid = sysid
        self.vehicle: Vehicle | None = None
        self.streaming = False
        self.hold_pos_enu_m: np.ndarray | None = None
        self.last_resume_s = -math.inf
        self.recovering = False
        self.rejoining = False
        self.limits: KinematicLimits | None = None  # read from its parameters before it flies
        self.outcome = VehicleOutcome(sysid)

    @property
    def flying(self) -> bool:
        return self.vehicle is not None and self.outcome.engaged and not self.outcome.lost


class FlightRunner:
    """Runs ``mission`` with the vehicles reachable over ``links`` (already open).

    ``recorder``: a :class:`gcs.recording.FlightRecorder` (or None) for poses,
    references, scene, coordinator state and events; the links record MAVLink
    themselves. ``progress`` is called on phase changes and about once a
    mission second. :meth:`run` never raises for vehicle failures; it returns
    a :class:`FlightResult`.
    """

    def __init__(
        self,
        mission: Mission,
        links: Sequence[Link],
        clock: Clock,
        *,
        recorder=None,
        progress: ProgressFn | None = None,
        timeouts: FlightTimeouts = FlightTimeouts(),
        session_params: SessionParams = SessionParams(),
        adapter_timeouts: AdapterTimeouts | None = None,
        record_rate_hz: float = 10.0,
        time_ns: Callable[[], int] = time.time_ns,
        monotonic_s: Callable[[], float] = time.monotonic,
    ) -> None:
        self.mission = mission
        self.links = list(links)
        self.clock = clock
        self.recorder = recorder
        self._progress_fn = progress or (lambda p: None)
        self.timeouts = timeouts
        self.session_params = session_params
        self.adapter_timeouts = adapter_timeouts or AdapterTimeouts(arm_timeout_s=timeouts.arm_s)
        self.record_period_s = 1.0 / record_rate_hz
        self._time_ns = time_ns
        self._monotonic_s = monotonic_s
        self.members = [_Member(i, v.sysid) for i, v in enumerate(mission.vehicles)]
        self.phase = Phase.CONNECT
        self.coordinator: Coordinator | None = None
        self._distance_m: float | None = None
        self._t0_s = clock.now_s()
        self._formation_t0_s: float | None = None
        self._last_progress_s = -math.inf
        self._record_due_s = -math.inf  # the next 10 Hz record's instant, mission s
        self._setpoints = SetpointBatch()
        self.result = FlightResult({m.sysid: m.outcome for m in self.members})
        self._background: list[asyncio.Task] = []
        self._formation_members: list[_Member] = []
        # Horizontal references sent over the last LAG_WINDOW_S (the separation guard's path).
        self._ref_history: collections.deque = collections.deque(
            maxlen=max(1, int(round(LAG_WINDOW_S * mission.setpoints.rate_hz))))
        self._start_alt_m = np.zeros(0)
        self._coordinator_t_s = 0.0
        # Separation guard (gcs.safety): HOLD freezes the coordinator and holds every vehicle in place.
        self._guard = SeparationGuard(GuardConfig(safety_distance_m=mission.formation.safety_distance_m,
                                                  horizon_s=mission.formation.separation_horizon_s))
        self._heard: set[int] = set()  # sysids whose heartbeat the connect phase heard
        self._separation_key: list = []  # the LOCAL_POSITION_NED messages min_separation_m last saw
        self._separation_since_check_m = math.inf  # smallest measured separation since the last check
        fm = mission.formation
        self.tolerances = Tolerances(fm.radius_tolerance_m, fm.spacing_tolerance_m, fm.tracking_tolerance_m)
        # What the setpoint stream sent at its last tick: (members, (k, 3) positions, (k, 3) velocities),
        # world ENU; the convergence checks hold the measured positions against it.
        self._sent: tuple[list[_Member], np.ndarray, np.ndarray] | None = None
        self._tracking_m: float | None = None
        self._last_check: tuple[CheckFigures, FormationMetrics] | None = None
        self._last_record: dict | None = None  # the last /formation/check record
        self._stop = asyncio.Event()  # request_stop(): end the mission, land everything
        self._plan = Plan(mission.coordinator, mission.altitude.climb_time_s)  # within the vehicles' limits
        self._landing = False  # every vehicle holds where it is while it is brought down
        self._landing_set: set[_Member] = set()  # vehicles whose landing is being worked on

    # -- reporting -------------------------------------------------------------------

    def request_stop(self) -> list[int]:
        """End the mission now and land every vehicle (the user's first Ctrl-C). Returns the
        sysids of the vehicles that may be airborne (armed and flying, or lost while flying).
        Thread-unsafe: call on the event loop. A second call does nothing more."""
        if not self._stop.is_set():
            self._stop.set()
            self._event("stop requested: landing every vehicle before the ground station exits", warning=True)
        return self.airborne_now()

    def airborne_now(self) -> list[int]:
        """Sysids of the vehicles that are (or may be) airborne now, as their telemetry says."""
        return sorted(m.sysid for m in self.members if m.vehicle is not None and self._may_be_airborne(m))

    @staticmethod
    def _may_be_airborne(m: _Member) -> bool:
        if not m.outcome.engaged:
            return False
        v = m.vehicle
        return v.armed and v.landed_state is not MavLandedState.ON_GROUND

    def _report(self, message: str = "", *, force: bool = False) -> None:
        now_s = self.clock.now_s()
        if not force and not message and now_s - self._last_progress_s < 1.0:
            return
        self._last_progress_s = now_s
        if self.phase is Phase.CONNECT:  # no sessions yet: the vehicles heard so far
            connected = len(self._heard)
        else:  # linked and not lost (a new session counts before its own first heartbeat)
            connected = sum(1 for m in self.members if m.vehicle is not None and not m.vehicle.session.lost.is_set())
        self._progress_fn(Progress(self.phase, now_s - self._t0_s, connected, len(self.members),
                                   self._distance_m, message, self._tracking_m))

    def _event(self, message: str, *, warning: bool = False) -> None:
        (log.warning if warning else log.info)("%s", message)
        if self.recorder is not None:
            from gcs.recording.foxglove import LogLevel

            self.recorder.record_log(self._time_ns(), LogLevel.WARNING if warning else LogLevel.INFO, message)
        self._report(message)

    def _set_phase(self, phase: Phase) -> None:
        self.phase = phase
        self._event(f"phase: {phase.value}")
        if phase is Phase.LAND and self.recorder is not None:
            # Marks the landing start for the tracking report's window.
            sysids = [m.sysid for m in self._formation_members]
            self.recorder.record_coordinator_state(self._time_ns(), "LAND", None, sysids,
                                                   np.full(len(sysids), np.nan))

    def _fail(self, member: _Member, error: str) -> None:
        member.outcome.error = error
        member.streaming = False
        self._event(error, warning=True)

    # -- main ------------------------------------------------------------------------

    async def run(self) -> FlightResult:
        """Fly the mission; returns the result (also on failure of some or all vehicles).

        Cancelling it (the user's second Ctrl-C) leaves airborne vehicles where they are: their
        endings say so."""
        warm_up_compiled(self.mission.coordinator)  # before any vehicle depends on the setpoint stream
        try:
            async with asyncio.TaskGroup() as tg:
                try:
                    await self._connect(tg)
                    if any(m.vehicle for m in self.members):
                        await self._fly(tg)
                finally:
                    for task in self._background:  # sessions' heartbeat tasks and the setpoint loop
                        task.cancel()
        finally:
            self._settle_endings()
            for m in self.members:
                if m.vehicle is not None:
                    m.vehicle.session.close()
            self.result.mission_time_s = self.clock.now_s() - self._t0_s
            if self.result.first_heard_wall_s is not None:
                self.result.wall_time_s = self._monotonic_s() - self.result.first_heard_wall_s
            self.phase = Phase.DONE
            self._report(force=True)
        return self.result

    async def _fly(self, tg: asyncio.TaskGroup) -> None:
        """The mission until it lands (or :meth:`request_stop` ends it), then every vehicle down."""
        mission = asyncio.ensure_future(self._fly_mission(tg))
        stop = asyncio.ensure_future(self._stop.wait())
        try:
            await asyncio.wait({mission, stop}, return_when=asyncio.FIRST_COMPLETED)
        except BaseException:
            mission.cancel()
            raise
        finally:
            stop.cancel()
        if not mission.done():
            mission.cancel()
            try:
                await mission
            except asyncio.CancelledError:
                if asyncio.current_task().cancelling():  # this task is being cancelled too: go
                    raise
            if self.result.final_metrics is None and self._formation_members:
                self._measure_final()
        else:
            mission.result()  # its exceptions are ours
        if self._stop.is_set():
            self.result.stopped_by_user = True
            self.result.errors.append("stopped by the user before the mission ended")
        await self._bring_down_all()

    async def _fly_mission(self, tg: asyncio.TaskGroup) -> None:
        self._set_phase(Phase.PREFLIGHT)
        await self._each(self._preflight, [m for m in self.members if m.vehicle is not None])
        ready = [m for m in self.members if m.vehicle is not None and m.outcome.error is None]
        if not ready:
            self.result.errors.append("no vehicle passed pre-flight checks")
            return
        self._set_phase(Phase.ARM)
        self._background.append(tg.create_task(self._setpoint_loop()))
        await self._each(self._engage, ready)
        await self._rearm_idle_disarmed()
        if not any(m.flying for m in self.members):
            self.result.errors.append("no vehicle could be armed")
            return
        await self._formation()

    async def _each(self, step, members: Sequence[_Member]) -> None:
        """Run ``step(member)`` for every member concurrently; failures become outcomes."""
        async def guarded(member: _Member) -> None:
            try:
                await step(member)
            except (EngageError, TimeoutError) as exc:
                self._fail(member, str(exc))

        await asyncio.gather(*(guarded(m) for m in members))

    # -- connect and pre-flight ----------------------------------------------------------

    async def _connect(self, tg: asyncio.TaskGroup) -> None:
        self._t0_s = self.clock.now_s()  # after the kernels' warm-up; again when the first vehicle is heard
        self._set_phase(Phase.CONNECT)
        by_sysid = {m.sysid: m for m in self.members}

        def found(sysid: int, link: Link, heartbeat: Message) -> None:
            if self.result.first_heard_wall_s is None:
                # Mission time from here: before it, the clock has no vehicle to follow and runs at the
                # nominal speed-up while the simulators start (at 20x, 2 s of start-up are 40 s).
                self.result.first_heard_wall_s = self._monotonic_s()
                self._t0_s = self.clock.now_s()
            self._heard.add(sysid)
            self._event(f"vehicle {sysid} found on {link.url.text} ({_autopilot_name(heartbeat['autopilot'])})")

        found_map = await discover(self.links, self.clock, expected_sysids=by_sysid,
                                   timeout_s=self.timeouts.connect_s, on_found=found)
        for sysid, member in by_sysid.items():
            if sysid not in found_map:
                self._fail(member, f"vehicle {sysid}: no heartbeat in {self.timeouts.connect_s:.0f} s")
                continue
            link, heartbeat = found_map[sysid]
            expected = self.mission.expected_autopilot(member.index)
            try:
                adapter = adapter_for(heartbeat["autopilot"], self.adapter_timeouts)
            except ValueError as exc:
                self._fail(member, f"vehicle {sysid}: {exc}")
                continue
            if expected is not Autopilot.AUTO and expected.value != adapter.kind.value:
                self._fail(member, f"vehicle {sysid}: mission expects {expected.value}, "
                                   f"HEARTBEAT says {adapter.kind.value}")
                continue
            session = VehicleSession(link, sysid, self.clock, self.session_params)
            member.vehicle = Vehicle(session, adapter, self.mission.origin.point())
            member.outcome.connected = True
            member.outcome.autopilot = adapter.kind.value
            session.add_listener(self._statustext_listener(sysid))
            self._background.append(tg.create_task(session.run()))

    def _statustext_listener(self, sysid: int):
        def on_message(msg: Message) -> None:
            if msg.name == "STATUSTEXT" and self.recorder is not None:
                from gcs.recording.foxglove import mav_severity_to_log_level

                self.recorder.record_log(self._time_ns(), mav_severity_to_log_level(msg["severity"]),
                                         str(msg["text"]), name=f"vehicle{sysid}")
        return on_message

    async def _preflight(self, member: _Member) -> None:
        vehicle = member.vehicle
        session = vehicle.session
        for name, hz in TELEMETRY_RATES_HZ:
            result = await session.set_message_interval(name, hz)
            if not result.accepted:
                self._event(f"vehicle {member.sysid}: stream {name} at {hz:g} Hz: {result.describe()}", warning=True)
        origin = await vehicle.wait_origin(self.timeouts.preflight_s)
        self._event(f"vehicle {member.sysid}: origin {origin.lat_deg:.7f}, {origin.lon_deg:.7f}, {origin.alt_m:.2f} m")
        if not await wait_until(lambda: vehicle.state() is not None, session, self.timeouts.preflight_s):
            raise TimeoutError(f"vehicle {member.sysid}: no LOCAL_POSITION_NED in {self.timeouts.preflight_s:.0f} s")
        mission = self.mission
        if mission.setpoints.vehicle_limits is VehicleLimits.RAISE:
            start_alt_m = vehicle.state().pos_enu_m[2] if mission.altitude.start_m is None else mission.altitude.start_m
            needs = plan_needs(mission.coordinator, mission.altitude.target_m - start_alt_m,
                               mission.altitude.climb_time_s)
            for change in await vehicle.adapter.raise_limits(session, needs):
                self._event(f"vehicle {member.sysid}: raised {change} (the mission's setpoints.vehicle_limits)")
        member.limits = await vehicle.adapter.read_limits(session)

    # -- arming -----------------------------------------------------------------------

    async def _engage(self, member: _Member) -> None:
        vehicle = member.vehicle
        adapter: AutopilotAdapter = vehicle.adapter
        if adapter.streams_before_engage:
            self._start_streaming(member)
        await adapter.engage(vehicle.session, lambda text: self._report(text))
        if not adapter.streams_before_engage:
            self._start_streaming(member)
        member.outcome.engaged = True
        heartbeat = vehicle.session.heartbeat
        self._event(f"vehicle {member.sysid}: armed" + (f", {adapter.mode_name(heartbeat)}" if heartbeat else ""))

    async def _rearm_idle_disarmed(self) -> None:
        """Re-engage vehicles that disarmed themselves while waiting for the others.

        Autopilots disarm an armed vehicle that does not take off within a few
        seconds (PX4 COM_DISARM_PRFLT, ArduPilot DISARM_DELAY); in a mixed
        fleet the fast PX4s wait for the ArduPilots' estimator warm-up and
        take-off. Up to ``_REARM_ROUNDS`` rounds, until every engaged vehicle
        is armed at the same time.
        """
        for _ in range(_REARM_ROUNDS):
            await self.clock.sleep(self.session_params.heartbeat_period_s * 1.5)  # fresh heartbeats
            idle = [m for m in self.members if m.flying and not m.vehicle.armed]
            if not idle:
                return
            for m in idle:
                m.outcome.engaged = False
                self._event(f"vehicle {m.sysid} disarmed itself while waiting; arming it again", warning=True)
            await self._each(self._engage, idle)

    def _start_streaming(self, member: _Member) -> None:
        member.hold_pos_enu_m = member.vehicle.state().pos_enu_m.copy()
        member.streaming = True

    # -- formation ----------------------------------------------------------------------

    def _measured(self, members: Sequence[_Member]) -> np.ndarray:
        """(k, 3) measured world-ENU positions of ``members``."""
        return np.array([m.vehicle.state().pos_enu_m for m in members]).reshape(-1, 3)

    async def _formation(self) -> None:
        mission = self.mission
        # Coordinator index k <-> every vehicle that connected; those not flying start inactive.
        self._formation_members = [m for m in self.members if m.vehicle is not None]
        start = self._measured(self._formation_members)
        active = np.array([m.flying for m in self._formation_members])
        start_alt_m = start[:, 2] if mission.altitude.start_m is None else np.full(len(start), mission.altitude.start_m)
        self._start_alt_m = start_alt_m
        self._plan_for_the_fleet(start_alt_m)
        self.coordinator = Coordinator(self._plan.params, start[:, :2], active=active)
        self._formation_t0_s = self.clock.now_s()
        self._set_phase(Phase.FORMATION)
        fm = mission.formation
        accuracy = {m.sysid: reported_accuracy_m(m.vehicle.session.latest("GPS_RAW_INT"))
                    for m in self._formation_members}
        known = [a for a in accuracy.values() if a is not None]
        widened_from_m = None
        if fm.tracking_tolerance_from_accuracy and known and max(known) > self.tolerances.tracking_m:
            widened_from_m = self.tolerances.tracking_m
            self.tolerances = replace(self.tolerances, tracking_m=max(known))
        tol = self.result.tolerances = self.tolerances
        self.result.config = config_record(
            [m.sysid for m in self.members], tol, hold_time_s=fm.hold_time_s, timeout_s=fm.timeout_s,
            climb_time_s=self._plan.climb_time_s, d_targ_m=mission.coordinator.d_targ,
            altitude_m=mission.altitude.target_m, safety_distance_m=fm.safety_distance_m)
        self.result.config["reported_accuracy_m"] = {str(k): v for k, v in accuracy.items()}
        self._event(accuracy_statement(accuracy, tol, widened_from_m))
        if self.recorder is not None:
            self.recorder.record_formation_config(self._time_ns(), self.result.config)
        verdict = self.result.verdict = Verdict(tol, fm.hold_time_s)
        poll_s = min(0.1, 1.0 / mission.setpoints.rate_hz * 5)
        while True:
            await self.clock.sleep(poll_s)
            t_s = self.clock.now_s() - self._formation_t0_s
            self._check_losses()
            self._check_control()
            if self._separation_guard() is GuardAction.LAND:
                self.result.errors.append("separation guard: formation abandoned, landing")
                self._measure_final()
                break
            check = self._check(t_s)
            if check is None:
                self.result.errors.append("every vehicle was lost during the formation")
                return
            figures, metrics = check
            was_holding = not math.isnan(verdict.held_since_s)
            holding, done = verdict.add(self._last_record)
            if holding and not was_holding:
                self._set_phase(Phase.HOLD)
                self._event(f"formation converged after {t_s:.1f} s (references: radius error "
                            f"{figures.ref_radius_error_m:.3f} m, spacing error {figures.ref_spacing_error_m:.3f} m; "
                            f"tracking {figures.tracking_error_m:.3f} m); holding {fm.hold_time_s:g} s")
            elif was_holding and not holding:
                self._set_phase(Phase.FORMATION)
                self._event("formation left its tolerances during the hold", warning=True)
            if done:
                self.result.final_metrics, self.result.final_check = metrics, figures
                self.result.converged = True
                self.result.time_to_converge_s = verdict.time_to_converge_s
                break
            if not holding and t_s >= fm.timeout_s:
                self.result.final_metrics, self.result.final_check = metrics, figures
                self._event(f"formation did not converge in {fm.timeout_s:.0f} s", warning=True)
                break
            self._report()
        for m in self.members:
            if m.flying:
                m.outcome.final_position_enu_m = [float(x) for x in m.vehicle.state().pos_enu_m]

    def _plan_for_the_fleet(self, start_alt_m: np.ndarray) -> None:
        """The coordinator's parameters and the climb every flying vehicle can fly (gcs.limits)."""
        mission = self.mission
        flying = [m for m in self._formation_members if m.flying and m.limits is not None]
        fleet, who = fleet_limits([(m.sysid, m.limits) for m in flying])
        climbs = mission.altitude.target_m - np.asarray(start_alt_m, dtype=float)
        climb_m = float(climbs[np.argmax(np.abs(climbs))]) if climbs.size else 0.0
        self._plan = plan_within(mission.coordinator, climb_m, mission.altitude.climb_time_s, fleet, who)
        for change in self._plan.changes:
            self._event(f"planned within the vehicles' limits: {change}")

    def _measure_final(self) -> None:
        """The figures at the end of a formation that ended without its rule's verdict: those of
        its last recorded check (what ``gcs report`` finds in the log)."""
        if self._last_check is not None:
            self.result.final_check, self.result.final_metrics = self._last_check

    def _check(self, t_s: float) -> tuple[CheckFigures, FormationMetrics] | None:
        """One convergence check of the flying formation members (None: none is flying): the
        rule's figures (references sent at the last setpoint tick against the measured positions)
        and the measured formation's metrics; recorded on ``/formation/check``."""
        mission = self.mission
        flying = [m for m in self._formation_members if m.flying and m.vehicle.state() is not None]
        if not flying:
            return None
        pos = self._measured(flying)
        vel = np.array([m.vehicle.state().vel_enu_mps for m in flying]).reshape(-1, 3)
        ref_pos, ref_vel = self._sent_references(flying)
        target_xy = mission.target_enu_m()[:2]
        figures = check_figures(t_s, self._plan.climb_time_s, ref_pos, ref_vel, pos, target_xy,
                                mission.coordinator.d_targ, mission.altitude.target_m)
        metrics = formation_metrics(pos[:, :2], target_xy, mission.coordinator.d_targ, vel_xy_mps=vel[:, :2])
        alt_err_m = float(np.max(np.abs(pos[:, 2] - mission.altitude.target_m)))
        self._distance_m = max(figures.ref_radius_error_m, figures.ref_spacing_error_m, figures.ref_altitude_error_m)
        self._tracking_m = figures.tracking_error_m
        self._last_check = (figures, metrics)
        record = check_record(t_s, [m.sysid for m in flying], figures, np.linalg.norm(pos - ref_pos, axis=1),
                              metrics, alt_err_m, self._separation_since_check_m, self.phase.value)
        # What the log will hold (NaN and inf become null there): the verdict and the report then
        # see the same numbers.
        self._last_record = record = json_safe(record)
        if self.recorder is not None:
            self.recorder.record_formation_check(self._time_ns(), record)
        self._separation_since_check_m = math.inf
        return figures, metrics

    def _sent_references(self, members: Sequence[_Member]) -> tuple[np.ndarray, np.ndarray]:
        """(k, 3) positions and velocities the setpoint stream last sent ``members``, world ENU (a
        member it did not send to: its measured position, at rest)."""
        sent = self._sent
        rows = {} if sent is None else {id(m): j for j, m in enumerate(sent[0])}
        pos = np.empty((len(members), 3))
        vel = np.zeros((len(members), 3))
        for i, m in enumerate(members):
            j = rows.get(id(m))
            if j is None or not np.isfinite(sent[1][j]).all():
                pos[i] = m.vehicle.state().pos_enu_m
            else:
                pos[i], vel[i] = sent[1][j], sent[2][j]
        return pos, vel

    def _separation_guard(self) -> GuardAction:
        """Feed the guard the flying vehicles' measured states; on HOLD pin every vehicle where it is."""
        flying = [m for m in self._formation_members if m.flying and m.vehicle.state() is not None]
        lost = self._lost_airborne()  # obstacles at their last known positions, standing still
        if len(flying) + len(lost) < 2 or not flying or self.mission.formation.safety_distance_m <= 0.0:
            return self._guard.action
        vel = np.array([m.vehicle.state().vel_enu_mps for m in flying] + [np.zeros(3)] * len(lost)).reshape(-1, 3)
        pos = self._measured(flying + lost)
        d = self._guard.update(self.clock.now_s(), pos, vel, labels=[m.sysid for m in flying + lost],
                               planned=lambda: self._planned_separation(flying, pos, vel))
        if d.changed:
            if d.action is not GuardAction.FLY:
                for m in self._formation_members:
                    if m.flying and m.vehicle.state() is not None:
                        m.hold_pos_enu_m = m.vehicle.state().pos_enu_m.copy()
            self._event(d.reason, warning=d.action is not GuardAction.FLY)
        return d.action

    def _planned_separation(self, flying: list[_Member], pos: np.ndarray, vel: np.ndarray):
        """Closest approach along the coordinator's plan over the guard horizon (see gcs/safety.py),
        or None when there is no plan to follow (no coordinator yet, holding, a vehicle not in it)."""
        c = self.coordinator
        if c is None or self._formation_t0_s is None or self._guard.action is not GuardAction.FLY:
            return None
        index = {id(m): k for k, m in enumerate(self._formation_members)}
        ks = [index.get(id(m), -1) for m in flying]
        if any(k < 0 or not c.state.active[k] for k in ks):
            return None
        mission = self.mission
        horizon_s = self._guard.config.horizon_s
        t_s = self.clock.now_s() - self._formation_t0_s
        moving = t_s >= (0.0 if mission.altitude.overlap else self._plan.climb_time_s)
        # The references sent over the last LAG_WINDOW_S, then the plan: a vehicle that lags its
        # references (link latency, tracking lag) is still on this path, only behind.
        now_xy = c.state.pos_xy_m[ks]
        past = [h[ks] for h in self._ref_history] or [now_xy]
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

    def _check_losses(self) -> None:
        """Drop vehicles whose link fell silent; start a rejoin for lost ones whose link is back."""
        now_s = self.clock.now_s()
        for k, m in enumerate(self._formation_members):
            if m.flying and m.vehicle.session.lost.is_set():
                m.outcome.lost = True
                m.outcome.times_lost += 1
                m.streaming = False
                self.coordinator.drop(k)
                self._event(f"vehicle {m.sysid} lost (nothing heard for "
                            f"{self.session_params.heartbeat_timeout_s:.1f} s): {self.coordinator.n_active} "
                            f"vehicles re-space to {self.coordinator.d_near_m:.2f} m", warning=True)
            elif (m.outcome.lost and m.outcome.engaged and not m.outcome.landed_in_failsafe
                  and not m.rejoining and m.vehicle.session.alive and now_s - m.last_resume_s >= _RESUME_PERIOD_S):
                m.last_resume_s = now_s
                self._background.append(asyncio.ensure_future(self._rejoin(k, m)))

    async def _rejoin(self, k: int, member: _Member) -> None:
        """Bring a lost vehicle whose link is back into the formation (see the module docstring)."""
        vehicle, session = member.vehicle, member.vehicle.session
        member.rejoining = True
        try:
            self._event(f"vehicle {member.sysid}: link back; rejoining")
            try:  # fresh state and heartbeat: the cached ones are from before the loss
                if session.age_s("LOCAL_POSITION_NED") > _REJOIN_FRESH_S:
                    await session.wait_message("LOCAL_POSITION_NED", timeout_s=_REJOIN_TIMEOUT_S)
                if session.age_s("HEARTBEAT") > _REJOIN_FRESH_S:
                    await session.wait_message("HEARTBEAT", timeout_s=_REJOIN_TIMEOUT_S)
            except TimeoutError:
                self._event(f"vehicle {member.sysid}: no fresh telemetry after its link came back; "
                            "trying again later", warning=True)
                return
            hb = session.heartbeat
            if not hb.armed or vehicle.landed_state is MavLandedState.ON_GROUND:
                member.outcome.landed_in_failsafe = True
                self._event(f"vehicle {member.sysid}: back on the ground after its failsafe "
                            f"({vehicle.adapter.mode_name(hb)}, {'armed' if hb.armed else 'disarmed'}); "
                            "it stays out of the formation", warning=True)
                return
            member.hold_pos_enu_m = vehicle.state().pos_enu_m.copy()
            member.streaming = True  # hold where it hovers; PX4 needs the stream before OFFBOARD
            if not vehicle.adapter.in_control_mode(hb):
                in_control = False
                for _ in range(3):  # PX4 refuses OFFBOARD until the setpoint stream has run a while
                    await self.clock.sleep(1.0)
                    result = await vehicle.adapter.resume(session)
                    in_control = await wait_until(
                        lambda: session.heartbeat is not None and vehicle.adapter.in_control_mode(session.heartbeat),
                        session, _REJOIN_TIMEOUT_S if result.accepted else 1.0)
                    if in_control or session.lost.is_set():
                        break
                if not in_control or session.lost.is_set():
                    member.streaming = False
                    self._event(f"vehicle {member.sysid}: would not return to setpoint control "
                                f"({result.describe()}); trying again later", warning=True)
                    return
            state = vehicle.state()
            self.coordinator.add(k, state.pos_enu_m, state.vel_enu_mps)
            member.outcome.lost = False
            member.outcome.rejoined += 1
            self._event(f"vehicle {member.sysid} rejoined at its measured position: {self.coordinator.n_active} "
                        f"vehicles re-space to {self.coordinator.d_near_m:.2f} m")
        finally:
            member.rejoining = False

    def _lost_airborne(self) -> list[_Member]:
        """Lost vehicles that may still be in the air (hovering in their failsafe hold)."""
        return [m for m in self._formation_members or self.members
                if m.outcome.lost and m.outcome.engaged and not m.outcome.landed_in_failsafe
                and m.vehicle is not None and m.vehicle.state() is not None]

    def _check_control(self) -> None:
        """Take back vehicles that slipped out of control, at most once per ``_RESUME_PERIOD_S``:
        one that left the setpoint-following mode while armed (a failsafe, a pilot) is asked
        back into it; one that disarmed itself (idle on the ground too long) is engaged again."""
        now_s = self.clock.now_s()
        for m in self._formation_members:
            hb = m.vehicle.session.heartbeat if m.flying else None
            if hb is None or (hb.armed and m.vehicle.adapter.in_control_mode(hb)):
                continue
            if now_s - m.last_resume_s < _RESUME_PERIOD_S or m.recovering:
                continue
            m.last_resume_s = now_s
            if hb.armed:
                self._event(f"vehicle {m.sysid} left setpoint control ({m.vehicle.adapter.mode_name(hb)}); "
                            "asking it back", warning=True)
                self._background.append(asyncio.ensure_future(m.vehicle.adapter.resume(m.vehicle.session)))
            else:
                self._event(f"vehicle {m.sysid} disarmed itself; engaging it again", warning=True)
                self._background.append(asyncio.ensure_future(self._reengage(m)))

    async def _reengage(self, member: _Member) -> None:
        member.recovering = True
        try:
            await member.vehicle.adapter.engage(member.vehicle.session, lambda text: self._report(text))
        except (EngageError, TimeoutError) as exc:
            self._event(str(exc), warning=True)
        finally:
            member.recovering = False

    # -- the setpoint stream ----------------------------------------------------------------

    async def _setpoint_loop(self) -> None:
        """Send every streaming vehicle its setpoint at the mission rate; step the coordinator."""
        mission = self.mission
        period_s = 1.0 / mission.setpoints.rate_hz
        yaw = mission.setpoints.yaw_enu_rad
        zero = np.zeros(3)
        next_s = self.clock.now_s()
        while True:
            next_s += period_s
            await self.clock.sleep(next_s - self.clock.now_s())
            now_s = self.clock.now_s()
            if now_s - next_s > 10 * period_s:  # fell far behind (loaded machine): resynchronise
                next_s = now_s
            ref = None
            if (self.coordinator is not None and self._formation_t0_s is not None
                    and self._guard.action is GuardAction.FLY and not self._landing):
                # The tick's scheduled time, not the clock's: with the loop's wake-up jitter the
                # coordinator would take 0 or 2 steps in ticks near its step boundaries, and the
                # references would stutter (the RMS would differ from run to run).
                t_s = next_s - self._formation_t0_s
                # Horizontal motion starts with the climb (overlap) or after it; the coordinator
                # advances in fixed steps of the setpoint period and catches up if this loop lagged.
                horizontal_t_s = t_s - (0.0 if mission.altitude.overlap else self._plan.climb_time_s)
                for _ in range(coordinator_steps_due(self._coordinator_t_s, horizontal_t_s, period_s)):
                    self.coordinator.step(period_s, mission.target_enu_m()[:2])
                    self._coordinator_t_s += period_s
                alt = quintic_profile(t_s, self._start_alt_m, mission.altitude.target_m,
                                      self._plan.climb_time_s)  # SPEC §5 quintic climb
                ref = self.coordinator.setpoints(alt, yaw)  # stage info only when recorded
                self._ref_history.append(self.coordinator.state.pos_xy_m.copy())
            elif self._guard.action is not GuardAction.FLY:
                self._coordinator_t_s += period_s  # frozen while held: no catch-up burst on resume
            members = self._formation_members if ref is not None else self.members
            if ref is not None and all(m.streaming for m in members) and ref.active.all():
                # The formation's usual tick: every vehicle gets its row of the reference as it is.
                vehicles = [m.vehicle for m in members]
                pos, vel, acc = ref.pos_enu_m, ref.vel_enu_mps, ref.acc_enu_mps2
                sent_members = members
            else:
                vehicles, pos, vel, acc, sent_members = [], [], [], [], []
                for k, m in enumerate(members):
                    if not m.streaming:
                        continue
                    vehicles.append(m.vehicle)
                    sent_members.append(m)
                    if ref is not None and ref.active[k]:
                        pos.append(ref.pos_enu_m[k])
                        vel.append(ref.vel_enu_mps[k])
                        acc.append(ref.acc_enu_mps2[k])
                    else:
                        pos.append(m.hold_pos_enu_m)
                        vel.append(zero)
                        acc.append(zero)
                pos, vel, acc = np.array(pos), np.array(vel), np.array(acc)
            if vehicles:  # one frame conversion and one recorder call for every vehicle of the tick
                with self.recorder.batched() if self.recorder is not None else contextlib.nullcontext():
                    self._setpoints.send(vehicles, pos, vel, acc, yaw)
                self._sent = (sent_members, pos, vel)
            self._track_separation()
            if self.recorder is not None and (due_s := next_record_due_s(now_s, self._record_due_s,
                                                                          self.record_period_s)) is not None:
                self._record_due_s = due_s
                self._record(ref)

    def _track_separation(self) -> None:
        # Positions change with LOCAL_POSITION_NED (25 Hz, slower than this 50 Hz loop): while no
        # vehicle's latest one is new there is nothing new to measure. Tested first, on every
        # vehicle: sorting out which of them count costs more. A vehicle that starts or
        # stops counting is measured with its next position, at most one telemetry period later.
        key = [m.vehicle.session.latest("LOCAL_POSITION_NED") if m.vehicle is not None else None
               for m in self.members]
        old = self._separation_key
        if len(key) == len(old) and all(a is b for a, b in zip(key, old)):
            return
        self._separation_key = key
        flying = [m for m in self.members if m.flying and m.vehicle.state() is not None]
        # Lost vehicles at their last known positions count too: they hover in their failsafe hold.
        members = flying + self._lost_airborne()
        if len(members) < 2:
            return
        d_m = _min_distance_m(self._measured(members))
        self.result.min_separation_m = min(self.result.min_separation_m, d_m)
        self._separation_since_check_m = min(self._separation_since_check_m, d_m)

    def _record(self, ref) -> None:
        members = [m for m in self.members if m.vehicle is not None and m.vehicle.state() is not None]
        if not members:
            return
        t_ns = self._time_ns()
        sysids = [m.sysid for m in members]
        pos = self._measured(members)
        quat = attitude_quats_enu_wxyz([m.vehicle for m in members])
        self.recorder.record_vehicle_poses(t_ns, sysids, pos, quat)
        lats, lons, alts = geodetic_from_enu(pos, self.mission.origin.point())  # all vehicles at once
        self.recorder.record_locations(t_ns, sysids, lats.tolist(), lons.tolist(), alts.tolist())
        scene: dict = {"target_enu_m": self.mission.target_enu_m()}
        if ref is not None:
            index = {m.sysid: k for k, m in enumerate(self._formation_members)}
            ks = [index[m.sysid] for m in members]
            yaw_q = quat_from_euler_wxyz(0.0, 0.0, self.mission.setpoints.yaw_enu_rad)
            self.recorder.record_references(t_ns, sysids, ref.pos_enu_m[ks], np.tile(yaw_q, (len(ks), 1)))
            scene.update(virtual_mass_enu_m=ref.pos_enu_m[ks],
                         circle_center_enu_m=self.mission.target_enu_m() + [0.0, 0.0, self.mission.altitude.target_m],
                         circle_radius_m=self.mission.coordinator.d_targ)
            pos_of = {k: j for j, k in enumerate(ks)}
            info = self.coordinator.info  # of the step that made ref
            springs = sorted({tuple(sorted((pos_of[k], pos_of[int(nb)])))
                              for k in ks for nb in info.neighbours[k] if nb >= 0 and int(nb) in pos_of})
            scene["springs"] = springs
            stages = [Stage(int(s)).name.lower() if int(s) in Stage._value2member_map_ else str(int(s))
                      for s in info.stage[ks]]
            k_active = info.k_coord[ks][np.isfinite(info.k_coord[ks])]
            self.recorder.record_coordinator_state(
                t_ns, ",".join(stages), float(k_active.max()) if k_active.size else None,
                sysids, info.d_c_m[ks])
        self.recorder.record_scene(t_ns, sysids, pos, quat, **scene)

    # -- landing ---------------------------------------------------------------------------

    async def _bring_down_all(self) -> None:
        """Land and disarm every vehicle that may have left the ground (see the module docstring)."""
        targets = [m for m in self.members if m.vehicle is not None and (m.outcome.engaged or m.vehicle.armed)]
        if not targets:
            return
        self._landing = True
        for m in targets:  # hold where each was sent last until it is landing
            if self._sent is not None and m in self._sent[0]:
                j = self._sent[0].index(m)
                if np.isfinite(self._sent[1][j]).all():
                    m.hold_pos_enu_m = np.array(self._sent[1][j], dtype=float)
        self._set_phase(Phase.LAND)
        await asyncio.gather(*(self._land_goal(m) for m in targets))
        self._set_phase(Phase.DISARM)
        await asyncio.gather(*(self._disarm_goal(m) for m in targets))

    async def _land_goal(self, member: _Member) -> None:
        """Until ``member`` is on the ground (or disarmed), or no longer heard once every vehicle
        that is heard is down: ask it to land, trying each of its autopilot's ways in turn."""
        vehicle, session, clock = member.vehicle, member.vehicle.session, self.clock
        requests = list(vehicle.adapter.land_requests())
        if self.mission.formation.land_fallback_rtl:
            requests.append(vehicle.adapter.return_request())
        started_s = clock.now_s()
        next_notice_s = started_s + self.timeouts.land_s
        next_request_s = started_s
        backoff_s = _LAND_BACKOFF_S
        k = 0
        announced_lost = False
        was_lost = member.outcome.lost  # out of the formation: its failsafe may have brought it down
        saw_landing = False
        self._landing_set.add(member)
        try:
            while True:
                if not session.alive:  # not heard: its own failsafe decides
                    was_lost = True
                    if not announced_lost:
                        announced_lost = True
                        self._event(f"vehicle {member.sysid}: not heard while landing; left to its own failsafe "
                                    "unless it is heard again", warning=True)
                    if not any(o.vehicle.session.alive for o in self._landing_set if o is not member):
                        return  # every vehicle that is heard is down
                    await clock.sleep(0.2)
                    continue
                announced_lost = False
                if not vehicle.armed or vehicle.landed_state is MavLandedState.ON_GROUND:
                    member.outcome.landed = True
                    if was_lost and not saw_landing:
                        member.outcome.landed_in_failsafe = True
                    self._event(f"vehicle {member.sysid}: landed"
                                + (" (by its own failsafe)" if member.outcome.landed_in_failsafe else ""))
                    return
                now_s = clock.now_s()
                hb = session.heartbeat
                landing = ((hb is not None and vehicle.adapter.is_landing_mode(hb))
                           or vehicle.landed_state is MavLandedState.LANDING)
                if landing:
                    saw_landing = True
                    member.streaming = False
                    backoff_s = _LAND_BACKOFF_S
                    next_request_s = max(next_request_s, now_s + backoff_s)
                elif now_s >= next_request_s:
                    request = requests[k % len(requests)]
                    member.outcome.land_requests += 1
                    result = await request.send(session)
                    if result.result is not None and not result.accepted and result.result is not MavResult.IN_PROGRESS:
                        k += 1  # refused: the next way next time
                        self._event(f"vehicle {member.sysid}: {request.name} refused ({result.describe()}); "
                                    f"trying {requests[k % len(requests)].name} in {backoff_s:.0f} s", warning=True)
                    elif result.result is None:
                        self._event(f"vehicle {member.sysid}: {request.name}: no acknowledgement; watching its "
                                    f"mode, asking again in {backoff_s:.0f} s", warning=True)
                    next_request_s = clock.now_s() + backoff_s
                    backoff_s = min(2.0 * backoff_s, _LAND_BACKOFF_MAX_S)
                if now_s >= next_notice_s:
                    next_notice_s = now_s + self.timeouts.land_s
                    next_request_s = min(next_request_s, now_s)  # and ask again, whatever its mode says
                    self._event(f"vehicle {member.sysid} still airborne {now_s - started_s:.0f} s after its landing "
                                f"began ({vehicle.adapter.mode_name(hb) if hb else 'no heartbeat'}); still landing it",
                                warning=True)
                await clock.sleep(0.1)
        finally:
            self._landing_set.discard(member)

    async def _disarm_goal(self, member: _Member) -> None:
        """Until ``member`` is disarmed, while it is heard (its autopilot disarms it after landing;
        after ``timeouts.disarm_s`` on the ground the ground station asks, with backoff). Sets
        its ending."""
        vehicle, session, clock = member.vehicle, member.vehicle.session, self.clock
        on_ground_s = clock.now_s()
        next_request_s = on_ground_s + self.timeouts.disarm_s
        backoff_s = _LAND_BACKOFF_S
        while True:
            if not session.alive:
                member.outcome.ending = Ending.LOST_AIRBORNE if not member.outcome.landed else Ending.LANDED_ARMED
                if not member.outcome.landed:
                    self._event(f"vehicle {member.sysid}: lost while airborne; left to its own failsafe", warning=True)
                return
            if not vehicle.armed:
                member.outcome.landed = member.outcome.disarmed = True
                member.outcome.ending = (Ending.LANDED_BY_FAILSAFE if member.outcome.landed_in_failsafe
                                         else Ending.LANDED_DISARMED)
                pos = vehicle.state()
                if pos is not None and member.outcome.final_position_enu_m is None:
                    member.outcome.final_position_enu_m = [float(x) for x in pos.pos_enu_m]
                self._event(f"vehicle {member.sysid}: disarmed")
                return
            now_s = clock.now_s()
            if vehicle.landed_state is not MavLandedState.ON_GROUND and not member.outcome.landed:
                await self._land_goal(member)  # heard again, airborne: land it first
                continue
            if now_s >= next_request_s:
                result = await vehicle.adapter.disarm(session)
                if not result.accepted and vehicle.armed:
                    self._event(f"vehicle {member.sysid}: disarm: {result.describe()}; asking again in "
                                f"{backoff_s:.0f} s", warning=True)
                next_request_s = clock.now_s() + backoff_s
                backoff_s = min(2.0 * backoff_s, _LAND_BACKOFF_MAX_S)
            await clock.sleep(0.1)

    def _settle_endings(self) -> None:
        """Endings of the vehicles whose landing did not decide one (the mission ended early, the
        user insisted on leaving); recorded on ``/flight/outcome``."""
        for m in self.members:
            o = m.outcome
            if o.ending is not Ending.NEVER_FLEW or m.vehicle is None:
                continue
            v = m.vehicle
            if not (o.engaged or v.armed):
                continue  # never armed: it never flew
            heard = v.session.alive
            if heard and not v.armed:
                o.ending = Ending.LANDED_BY_FAILSAFE if o.landed_in_failsafe else Ending.LANDED_DISARMED
            elif heard and v.landed_state is MavLandedState.ON_GROUND:
                o.ending = Ending.LANDED_ARMED
            elif heard:
                o.ending = Ending.LEFT_AIRBORNE
            else:
                o.ending = Ending.LOST_AIRBORNE
        if self.recorder is not None:
            record = self.result.outcome_record()
            record["min_separation_m"] = self._separation_since_check_m  # since the last check
            with contextlib.suppress(RuntimeError):  # a recorder closed under us: the report says less
                self.recorder.record_flight_outcome(self._time_ns(), record)


__all__ = ["Ending", "FlightResult", "FlightRunner", "FlightTimeouts", "Phase", "Progress", "VehicleOutcome"]
