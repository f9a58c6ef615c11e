"""Landing: the land and disarm goals, the user's stop request and the endings.

Landing and disarming are goals, not commands: each vehicle is worked down until its own
telemetry shows it landed and disarmed, retrying with backoff through every way its autopilot
accepts (:meth:`~gcs.autopilots.base.AutopilotAdapter.land_requests`) for as long as it is heard;
a lost acknowledgement is not a refusal when the vehicle's mode or landed state shows the
request took effect. A vehicle no longer heard is left to its own failsafe. :meth:`Landing.request_stop`
(the user's first Ctrl-C) ends the mission early and lands every vehicle the same way; each
vehicle's :class:`~gcs.flight.results.Ending` says how it ended (:func:`settle_endings` for those
whose landing did not decide one).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Sequence

from gcs.clock import Clock
from gcs.flight.results import Ending, EventFn, FlightTimeouts
from gcs.flight.roster import Member
from gcs.mission import Mission
from mavwire.enums import MavLandedState, MavResult

# Landing: the first wait for a request to show in the vehicle's telemetry, and the longest, mission s.
_LAND_BACKOFF_S = 1.0
_LAND_BACKOFF_MAX_S = 8.0


class Landing:
    """Brings vehicles down (:meth:`land`, then :meth:`disarm`, each pursued until the vehicle's
    telemetry shows it) and holds the user's stop request (:meth:`request_stop`)."""

    def __init__(self, mission: Mission, clock: Clock, timeouts: FlightTimeouts, *, event: EventFn) -> None:
        self._mission = mission
        self._clock = clock
        self._timeouts = timeouts
        self._event = event
        self._stop = asyncio.Event()  # request_stop(): end the mission, land everything
        self._landing_set: set[Member] = set()  # vehicles whose landing is being worked on

    # -- the user's stop request ---------------------------------------------------------------

    def request_stop(self) -> None:
        """End the mission now and land every vehicle (the user's first Ctrl-C). Thread-unsafe: call
        on the event loop. A second call does nothing more."""
        if not self._stop.is_set():
            self._stop.set()
            self._event("stop requested: landing every vehicle before the ground station exits", warning=True)

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    async def unless_stopped(self, mission: Awaitable[None]) -> bool:
        """Run ``mission`` until it ends or :meth:`request_stop` ends it first (it is cancelled and
        awaited); True in the second case. ``mission``'s exceptions are raised; a cancellation of the
        caller cancels it."""
        task = asyncio.ensure_future(mission)
        stop = asyncio.ensure_future(self._stop.wait())
        try:
            await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        except BaseException:
            task.cancel()
            raise
        finally:
            stop.cancel()
        if task.done():
            task.result()  # its exceptions are ours
            return False
        task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            if asyncio.current_task().cancelling():  # this task is being cancelled too: go
                raise
        return True

    # -- the goals -------------------------------------------------------------------------------

    async def land(self, member: Member) -> None:
        """Until ``member`` is on the ground (or disarmed), or no longer heard once every vehicle
        that is heard is down: ask it to land, trying each of its autopilot's ways in turn."""
        vehicle, session, clock = member.vehicle, member.vehicle.session, self._clock
        requests = list(vehicle.adapter.land_requests())
        if self._mission.formation.land_fallback_rtl:
            requests.append(vehicle.adapter.return_request())
        started_s = clock.now_s()
        next_notice_s = started_s + self._timeouts.land_s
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
                        self._event(
                            f"vehicle {member.sysid}: not heard while landing; left to its own failsafe "
                            "unless it is heard again",
                            warning=True,
                        )
                    if not any(o.vehicle.session.alive for o in self._landing_set if o is not member):
                        return  # every vehicle that is heard is down
                    await clock.sleep(0.2)
                    continue
                announced_lost = False
                if not vehicle.armed or vehicle.landed_state is MavLandedState.ON_GROUND:
                    member.outcome.landed = True
                    if was_lost and not saw_landing:
                        member.outcome.landed_in_failsafe = True
                    self._event(
                        f"vehicle {member.sysid}: landed"
                        + (" (by its own failsafe)" if member.outcome.landed_in_failsafe else "")
                    )
                    return
                now_s = clock.now_s()
                hb = session.heartbeat
                landing = (
                    hb is not None and vehicle.adapter.is_landing_mode(hb)
                ) or vehicle.landed_state is MavLandedState.LANDING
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
                        self._event(
                            f"vehicle {member.sysid}: {request.name} refused ({result.describe()}); "
                            f"trying {requests[k % len(requests)].name} in {backoff_s:.0f} s",
                            warning=True,
                        )
                    elif result.result is None:
                        self._event(
                            f"vehicle {member.sysid}: {request.name}: no acknowledgement; watching its "
                            f"mode, asking again in {backoff_s:.0f} s",
                            warning=True,
                        )
                    next_request_s = clock.now_s() + backoff_s
                    backoff_s = min(2.0 * backoff_s, _LAND_BACKOFF_MAX_S)
                if now_s >= next_notice_s:
                    next_notice_s = now_s + self._timeouts.land_s
                    next_request_s = min(next_request_s, now_s)  # and ask again, whatever its mode says
                    self._event(
                        f"vehicle {member.sysid} still airborne {now_s - started_s:.0f} s after its landing "
                        f"began ({vehicle.adapter.mode_name(hb) if hb else 'no heartbeat'}); still landing it",
                        warning=True,
                    )
                await clock.sleep(0.1)
        finally:
            self._landing_set.discard(member)

    async def disarm(self, member: Member) -> None:
        """Until ``member`` is disarmed, while it is heard (its autopilot disarms it after landing;
        after ``timeouts.disarm_s`` on the ground the ground station asks, with backoff). Sets
        its ending."""
        vehicle, session, clock = member.vehicle, member.vehicle.session, self._clock
        on_ground_s = clock.now_s()
        next_request_s = on_ground_s + self._timeouts.disarm_s
        backoff_s = _LAND_BACKOFF_S
        while True:
            if not session.alive:
                member.outcome.ending = Ending.LOST_AIRBORNE if not member.outcome.landed else Ending.LANDED_ARMED
                if not member.outcome.landed:
                    self._event(f"vehicle {member.sysid}: lost while airborne; left to its own failsafe", warning=True)
                return
            if not vehicle.armed:
                member.outcome.landed = member.outcome.disarmed = True
                member.outcome.ending = (
                    Ending.LANDED_BY_FAILSAFE if member.outcome.landed_in_failsafe else Ending.LANDED_DISARMED
                )
                pos = vehicle.state()
                if pos is not None and member.outcome.final_position_enu_m is None:
                    member.outcome.final_position_enu_m = [float(x) for x in pos.pos_enu_m]
                self._event(f"vehicle {member.sysid}: disarmed")
                return
            now_s = clock.now_s()
            if vehicle.landed_state is not MavLandedState.ON_GROUND and not member.outcome.landed:
                await self.land(member)  # heard again, airborne: land it first
                continue
            if now_s >= next_request_s:
                result = await vehicle.adapter.disarm(session)
                if not result.accepted and vehicle.armed:
                    self._event(
                        f"vehicle {member.sysid}: disarm: {result.describe()}; asking again in {backoff_s:.0f} s",
                        warning=True,
                    )
                next_request_s = clock.now_s() + backoff_s
                backoff_s = min(2.0 * backoff_s, _LAND_BACKOFF_MAX_S)
            await clock.sleep(0.1)


def settle_endings(members: Sequence[Member]) -> None:
    """Endings of the vehicles whose landing did not decide one (the mission ended early, the user
    insisted on leaving), as their telemetry shows them now."""
    for m in members:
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


__all__ = ["Landing", "settle_endings"]
