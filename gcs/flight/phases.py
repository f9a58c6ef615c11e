"""The mission runner: fly one formation mission over already-open links.

Phases (:class:`~gcs.flight.results.Phase`): connect (discover the mission's system ids),
pre-flight checks (origin, local position, stream rates, each autopilot's kinematic limits), arm
(each vehicle's adapter takes control; PX4 needs setpoints flowing first, ArduPilot takes off to
1 m), formation (the virtual-structure coordinator of :mod:`gcs.formation.coordinator` drives every vehicle;
the altitude follows the quintic climb, so the climb is part of this phase), hold (the converged
formation is held for ``formation.hold_time_s``), land, disarm.

:class:`FlightRunner` sequences the phases and wires the collaborators that do the work: the
:class:`~gcs.flight.roster.Roster` (members, loss and rejoin, control take-back), the
:class:`~gcs.flight.stream.SetpointStream` (the setpoint loop), the
:class:`~gcs.flight.monitor.FlightMonitor` (convergence checks, separation guard and separation),
the :class:`~gcs.flight.landing.Landing` (land and disarm goals, the stop request, endings) and the
:class:`~gcs.recording.scene.FlightScene` (the Foxglove scene). One vehicle's failure (refused
arming, lost link) is recorded in its :class:`~gcs.flight.results.VehicleOutcome`, never an
exception that aborts the others.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Awaitable, Callable, Sequence

import numpy as np

from gcs.autopilots import AdapterTimeouts, AutopilotAdapter, EngageError, adapter_for
from gcs.autopilots.base import fleet_limits, wait_until
from gcs.clock import Clock
from gcs.flight.landing import Landing, settle_endings
from gcs.flight.monitor import FlightMonitor, SeparationTracker
from gcs.flight.results import FlightResult, FlightTimeouts, Phase, Progress, ProgressFn
from gcs.flight.roster import Formation, Member, Roster, measured
from gcs.flight.stream import SetpointStream
from gcs.formation.convergence import Tolerances
from gcs.formation.coordinator import Coordinator, warm_up_compiled
from gcs.formation.safety import GuardAction, GuardConfig, SeparationGuard
from gcs.limits import Plan, plan_needs, plan_within
from gcs.link import Link, Message
from gcs.mission import Autopilot, Mission, VehicleLimits
from gcs.recording.scene import FlightScene
from gcs.session import SessionParams, VehicleSession, discover
from gcs.vehicle import Vehicle
from mavwire.enums import MavAutopilot

log = logging.getLogger("gcs.flight")

# Rounds of re-arming vehicles that disarmed themselves before the formation started.
_REARM_ROUNDS = 3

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


def _autopilot_name(autopilot: int) -> str:
    """``PX4``, ``ArduPilot`` or ``autopilot <MAV_AUTOPILOT number>`` for a HEARTBEAT's field."""
    names = {MavAutopilot.PX4: "PX4", MavAutopilot.ARDUPILOTMEGA: "ArduPilot"}
    return names.get(autopilot, f"autopilot {autopilot}")


class FlightRunner:
    """Runs ``mission`` with the vehicles reachable over ``links`` (already open).

    ``recorder``: a :class:`gcs.recording.FlightRecorder` (or None) for poses,
    references, scene, coordinator state and events; the links record MAVLink
    themselves. ``progress`` is called on phase changes and about once a
    mission second. :meth:`run` never raises for vehicle failures; it returns
    a :class:`~gcs.flight.results.FlightResult`.

    The collaborators are attributes for inspection (``roster``, ``stream``, ``monitor``,
    ``landing``); the runner alone wires them.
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
        self.members = [Member(i, v.sysid) for i, v in enumerate(mission.vehicles)]
        self.phase = Phase.CONNECT
        self._t0_s = clock.now_s()
        self._last_progress_s = -math.inf
        self.result = FlightResult({m.sysid: m.outcome for m in self.members})
        self._background: list[asyncio.Future] = []
        self._heard: set[int] = set()  # sysids whose heartbeat the connect phase heard
        fm = mission.formation
        self.roster = Roster(
            self.members, clock, session_params, event=self._event, report=self._report, spawn=self._spawn
        )
        self._scene = FlightScene(recorder, mission, time_ns) if recorder is not None else None
        # Separation guard (gcs.formation.safety): HOLD freezes the coordinator and holds every vehicle in place.
        guard = SeparationGuard(GuardConfig(safety_distance_m=fm.safety_distance_m, horizon_s=fm.separation_horizon_s))
        self._separation = SeparationTracker(self.roster)
        self.stream = SetpointStream(
            mission,
            clock,
            self.roster,
            guard,
            on_tick=self._separation.track,
            recorder=recorder,
            scene=self._scene,
            record_period_s=self.record_period_s,
        )
        self.monitor = FlightMonitor(
            mission,
            clock,
            self.roster,
            self.stream,
            guard,
            self._separation,
            event=self._event,
            recorder=recorder,
            time_ns=time_ns,
        )
        self.landing = Landing(mission, clock, timeouts, event=self._event)

    @property
    def coordinator(self) -> Coordinator | None:
        """The formation's coordinator (None before the formation begins)."""
        formation = self.roster.formation
        return formation.coordinator if formation is not None else None

    @property
    def tolerances(self) -> Tolerances:
        """The tolerances the formation is (to be) judged by."""
        return self.monitor.tolerances

    # -- reporting -------------------------------------------------------------------

    def request_stop(self) -> list[int]:
        """End the mission now and land every vehicle (the user's first Ctrl-C). Returns the
        sysids of the vehicles that may be airborne (armed and flying, or lost while flying).
        Thread-unsafe: call on the event loop. A second call does nothing more."""
        self.landing.request_stop()
        return self.airborne_now()

    def airborne_now(self) -> list[int]:
        """Sysids of the vehicles that are (or may be) airborne now, as their telemetry says."""
        return self.roster.airborne_now()

    def _report(self, message: str = "", *, force: bool = False) -> None:
        now_s = self.clock.now_s()
        if not force and not message and now_s - self._last_progress_s < 1.0:
            return
        self._last_progress_s = now_s
        if self.phase is Phase.CONNECT:  # no sessions yet: the vehicles heard so far
            connected = len(self._heard)
        else:  # linked and not lost (a new session counts before its own first heartbeat)
            connected = sum(1 for m in self.members if m.vehicle is not None and not m.vehicle.session.lost.is_set())
        self._progress_fn(
            Progress(
                self.phase,
                now_s - self._t0_s,
                connected,
                len(self.members),
                self.monitor.distance_m,
                message,
                self.monitor.tracking_m,
            )
        )

    def _event(self, message: str, *, warning: bool = False) -> None:
        (log.warning if warning else log.info)("%s", message)
        if self.recorder is not None:
            from gcs.recording.foxglove import LogLevel

            self.recorder.record_log(self._time_ns(), LogLevel.WARNING if warning else LogLevel.INFO, message)
        self._report(message)

    def _set_phase(self, phase: Phase) -> None:
        self.phase = phase
        self._event(f"phase: {phase.value}")
        if phase is Phase.LAND and self._scene is not None:
            self._scene.mark_landing([m.sysid for m in self.roster.formation_members])

    def _fail(self, member: Member, error: str) -> None:
        member.outcome.error = error
        member.streaming = False
        self._event(error, warning=True)

    def _spawn(self, work: Awaitable) -> asyncio.Future:
        """Start ``work`` as a task of this flight (cancelled when :meth:`run` ends)."""
        task = asyncio.ensure_future(work)
        self._background.append(task)
        return task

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
            self.result.min_separation_m = self._separation.min_m
            settle_endings(self.members)
            self._record_outcome()
            for m in self.members:
                if m.vehicle is not None:
                    m.vehicle.session.close()
            self.result.mission_time_s = self.clock.now_s() - self._t0_s
            if self.result.first_heard_wall_s is not None:
                self.result.wall_time_s = self._monotonic_s() - self.result.first_heard_wall_s
            self.phase = Phase.DONE
            self._report(force=True)
        return self.result

    def _record_outcome(self) -> None:
        """``/flight/outcome``: how the mission and each vehicle ended."""
        if self.recorder is not None:
            record = self.result.outcome_record()
            record["min_separation_m"] = self._separation.since_check_m  # since the last check
            with contextlib.suppress(RuntimeError):  # a recorder closed under us: the report says less
                self.recorder.record_flight_outcome(self._time_ns(), record)

    async def _fly(self, tg: asyncio.TaskGroup) -> None:
        """The mission until it lands (or :meth:`request_stop` ends it), then every vehicle down."""
        if await self.landing.unless_stopped(self._fly_mission(tg)):
            if self.result.final_metrics is None and self.roster.formation is not None:
                self._measure_final()
        if self.landing.stop_requested:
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
        self._background.append(tg.create_task(self.stream.run()))
        await self._each(self._engage, ready)
        await self._rearm_idle_disarmed()
        if not any(m.flying for m in self.members):
            self.result.errors.append("no vehicle could be armed")
            return
        await self._formation()

    async def _each(self, step, members: Sequence[Member]) -> None:
        """Run ``step(member)`` for every member concurrently; failures become outcomes."""

        async def guarded(member: Member) -> None:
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

        found_map = await discover(
            self.links, self.clock, expected_sysids=by_sysid, timeout_s=self.timeouts.connect_s, on_found=found
        )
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
                self._fail(
                    member, f"vehicle {sysid}: mission expects {expected.value}, HEARTBEAT says {adapter.kind.value}"
                )
                continue
            session = VehicleSession(link, sysid, self.clock, self.session_params)
            member.vehicle = Vehicle(session, adapter, self.mission.origin.point())
            member.outcome.connected = True
            member.outcome.autopilot = adapter.kind.value
            session.add_listener(self._statustext_listener(sysid), ("STATUSTEXT",))
            self._background.append(tg.create_task(session.run()))

    def _statustext_listener(self, sysid: int):
        def on_message(msg: Message) -> None:
            if msg.name == "STATUSTEXT" and self.recorder is not None:
                from gcs.recording.foxglove import mav_severity_to_log_level

                self.recorder.record_log(
                    self._time_ns(),
                    mav_severity_to_log_level(msg["severity"]),
                    str(msg["text"]),
                    name=f"vehicle{sysid}",
                )

        return on_message

    async def _preflight(self, member: Member) -> None:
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
            needs = plan_needs(
                mission.coordinator, mission.altitude.target_m - start_alt_m, mission.altitude.climb_time_s
            )
            for change in await vehicle.adapter.raise_limits(session, needs):
                self._event(f"vehicle {member.sysid}: raised {change} (the mission's setpoints.vehicle_limits)")
        member.limits = await vehicle.adapter.read_limits(session)

    # -- arming -----------------------------------------------------------------------

    async def _engage(self, member: Member) -> None:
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

    def _start_streaming(self, member: Member) -> None:
        member.hold_pos_enu_m = member.vehicle.state().pos_enu_m.copy()
        member.streaming = True

    # -- formation ----------------------------------------------------------------------

    async def _formation(self) -> None:
        mission, monitor = self.mission, self.monitor
        # Coordinator index k <-> every vehicle that connected; those not flying start inactive.
        members = [m for m in self.members if m.vehicle is not None]
        start = measured(members)
        active = np.array([m.flying for m in members])
        start_alt_m = start[:, 2] if mission.altitude.start_m is None else np.full(len(start), mission.altitude.start_m)
        plan = self._plan_for_the_fleet(members, start_alt_m)
        coordinator = Coordinator(plan.params, start[:, :2], active=active)
        self.roster.form(Formation(members, coordinator, plan, start_alt_m, self.clock.now_s()))
        formation_t0_s = self.roster.formation.t0_s
        self._set_phase(Phase.FORMATION)
        fm = mission.formation
        self.result.config, verdict = monitor.begin()
        self.result.tolerances = monitor.tolerances
        self.result.verdict = verdict
        poll_s = min(0.1, 1.0 / mission.setpoints.rate_hz * 5)
        while True:
            await self.clock.sleep(poll_s)
            t_s = self.clock.now_s() - formation_t0_s
            self.roster.check_losses()
            self.roster.check_control()
            if monitor.separation_guard() is GuardAction.LAND:
                self.result.errors.append("separation guard: formation abandoned, landing")
                self._measure_final()
                break
            check = monitor.check(t_s, self.phase)
            if check is None:
                self.result.errors.append("every vehicle was lost during the formation")
                return
            figures, metrics, record = check
            was_holding = not math.isnan(verdict.held_since_s)
            holding, done = verdict.add(record)
            if holding and not was_holding:
                self._set_phase(Phase.HOLD)
                self._event(
                    f"formation converged after {t_s:.1f} s (references: radius error "
                    f"{figures.ref_radius_error_m:.3f} m, spacing error {figures.ref_spacing_error_m:.3f} m; "
                    f"tracking {figures.tracking_error_m:.3f} m); holding {fm.hold_time_s:g} s"
                )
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

    def _plan_for_the_fleet(self, members: Sequence[Member], start_alt_m: np.ndarray) -> Plan:
        """The coordinator's parameters and the climb every flying one of ``members`` can fly
        (gcs.limits)."""
        mission = self.mission
        flying = [m for m in members if m.flying and m.limits is not None]
        fleet, who = fleet_limits([(m.sysid, m.limits) for m in flying])
        climbs = mission.altitude.target_m - np.asarray(start_alt_m, dtype=float)
        climb_m = float(climbs[np.argmax(np.abs(climbs))]) if climbs.size else 0.0
        plan = plan_within(mission.coordinator, climb_m, mission.altitude.climb_time_s, fleet, who)
        for change in plan.changes:
            self._event(f"planned within the vehicles' limits: {change}")
        return plan

    def _measure_final(self) -> None:
        """The figures at the end of a formation that ended without its rule's verdict: those of
        its last recorded check (what ``gcs report`` finds in the log)."""
        if self.monitor.last_check is not None:
            self.result.final_check, self.result.final_metrics = self.monitor.last_check

    # -- landing ---------------------------------------------------------------------------

    async def _bring_down_all(self) -> None:
        """Land and disarm every vehicle that may have left the ground (see :mod:`gcs.flight.landing`)."""
        targets = [m for m in self.members if m.vehicle is not None and (m.outcome.engaged or m.vehicle.armed)]
        if not targets:
            return
        self.stream.hold_at_last_sent(targets)  # each holds where it was sent last until it is landing
        self._set_phase(Phase.LAND)
        await asyncio.gather(*(self.landing.land(m) for m in targets))
        self._set_phase(Phase.DISARM)
        await asyncio.gather(*(self.landing.disarm(m) for m in targets))


__all__ = ["TELEMETRY_RATES_HZ", "FlightRunner"]
