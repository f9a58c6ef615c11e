"""The roster: the mission's vehicles, the formation they fly in, and who is in it.

A vehicle whose link falls silent (see :class:`gcs.session.SessionParams`) is dropped from the
coordinator: the rest re-space to the new ``d_near``. When its link comes back during the
formation it rejoins: if it is still armed and airborne (its setpoint-loss failsafe held it in
the air, PX4 ``COM_OBL_RC_ACT`` hold / ArduPilot ``FS_GCS``-style brake) the ground station
streams a hold setpoint at its measured position, asks it back into setpoint control (PX4
OFFBOARD, ArduPilot GUIDED) and re-adds its mass to the coordinator at its measured position and
velocity, and the formation re-spaces for the larger count. A vehicle that landed or disarmed
during its failsafe stays out (taking off again amid a flying formation is a decision for an
operator, not for an automatic rejoin); it stays counted as lost. A vehicle that slipped out of
setpoint control while linked (a failsafe, a pilot, an idle disarm) is taken back.

The :class:`Roster` is the one object the flight's collaborators share: its :class:`Member` records
(one per mission vehicle) carry what the stream sends each vehicle (``streaming``,
``hold_pos_enu_m``) and how it fared (``outcome``); its :class:`Formation` is the coordinator and
the plan it flies, once the formation has begun.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass

import numpy as np

from gcs.autopilots import EngageError
from gcs.autopilots.base import KinematicLimits, wait_until
from gcs.clock import Clock
from gcs.flight.results import EventFn, VehicleOutcome
from gcs.formation.coordinator import Coordinator
from gcs.limits import Plan
from gcs.session import SessionParams
from gcs.vehicle import Vehicle
from mavwire.enums import MavLandedState

# Ask a vehicle that left setpoint control back at most this often, mission s.
_RESUME_PERIOD_S = 2.0
# A rejoining vehicle's position and heartbeat must be at most this old, mission s.
_REJOIN_FRESH_S = 1.0
# Wait this long for a rejoining vehicle to enter setpoint control, mission s (then try again later).
_REJOIN_TIMEOUT_S = 5.0


class Member:
    """The ground station's record of one mission vehicle (``index``: its place in the mission)."""

    def __init__(self, index: int, sysid: int) -> None:
        self.index = index
        self.sysid = sysid
        self.vehicle: Vehicle | None = None
        self.streaming = False
        """The setpoint stream sends it setpoints (its reference, or ``hold_pos_enu_m``)."""
        self.hold_pos_enu_m: np.ndarray | None = None
        """Where it holds when it has no reference, world ENU m."""
        self.last_resume_s = -math.inf
        self.recovering = False
        self.rejoining = False
        self.limits: KinematicLimits | None = None  # read from its parameters before it flies
        self.outcome = VehicleOutcome(sysid)

    @property
    def flying(self) -> bool:
        return self.vehicle is not None and self.outcome.engaged and not self.outcome.lost


def measured(members: Sequence[Member]) -> np.ndarray:
    """(k, 3) measured world-ENU positions of ``members`` (each with a state)."""
    return np.array([m.vehicle.state().pos_enu_m for m in members]).reshape(-1, 3)


@dataclass(frozen=True, slots=True)
class Formation:
    """The formation once it has begun: coordinator index k is ``members[k]`` (every vehicle that
    connected; those not flying start inactive)."""

    members: list[Member]
    coordinator: Coordinator
    plan: Plan
    """The coordinator's parameters and the climb, within the vehicles' limits (gcs.limits)."""
    start_alt_m: np.ndarray
    """(k,) altitude each member climbs from, m."""
    t0_s: float
    """Mission time the formation began, s."""


class Roster:
    """The mission's members and the formation they fly in; drops the lost, rejoins those whose link
    is back and takes back those that slipped out of control.

    ``event`` tells the user and the log; ``report`` shows an engaging vehicle's progress text;
    ``spawn`` starts a task that the flight owns (cancelled when it ends).
    """

    def __init__(
        self,
        members: list[Member],
        clock: Clock,
        session_params: SessionParams,
        *,
        event: EventFn,
        report: Callable[[str], None],
        spawn: Callable[[Coroutine], asyncio.Future],
    ) -> None:
        self.members = members
        self.formation: Formation | None = None
        self._clock = clock
        self._session_params = session_params
        self._event = event
        self._report = report
        self._spawn = spawn

    def form(self, formation: Formation) -> None:
        """The formation begins: from here its members are the ones dropped, rejoined and taken back."""
        self.formation = formation

    @property
    def formation_members(self) -> list[Member]:
        """The formation's members (empty before it begins)."""
        return self.formation.members if self.formation is not None else []

    def airborne_now(self) -> list[int]:
        """Sysids of the vehicles that are (or may be) airborne now, as their telemetry says."""
        return sorted(m.sysid for m in self.members if m.vehicle is not None and self._may_be_airborne(m))

    @staticmethod
    def _may_be_airborne(m: Member) -> bool:
        if not m.outcome.engaged:
            return False
        v = m.vehicle
        return v.armed and v.landed_state is not MavLandedState.ON_GROUND

    def lost_airborne(self) -> list[Member]:
        """Lost vehicles that may still be in the air (hovering in their failsafe hold)."""
        return [
            m
            for m in self.formation_members or self.members
            if m.outcome.lost
            and m.outcome.engaged
            and not m.outcome.landed_in_failsafe
            and m.vehicle is not None
            and m.vehicle.state() is not None
        ]

    def check_losses(self) -> None:
        """Drop vehicles whose link fell silent; start a rejoin for lost ones whose link is back."""
        now_s = self._clock.now_s()
        coordinator = self.formation.coordinator
        for k, m in enumerate(self.formation.members):
            if m.flying and m.vehicle.session.lost.is_set():
                m.outcome.lost = True
                m.outcome.times_lost += 1
                m.streaming = False
                coordinator.drop(k)
                self._event(
                    f"vehicle {m.sysid} lost (nothing heard for "
                    f"{self._session_params.heartbeat_timeout_s:.1f} s): {coordinator.n_active} "
                    f"vehicles re-space to {coordinator.d_near_m:.2f} m",
                    warning=True,
                )
            elif (
                m.outcome.lost
                and m.outcome.engaged
                and not m.outcome.landed_in_failsafe
                and not m.rejoining
                and m.vehicle.session.alive
                and now_s - m.last_resume_s >= _RESUME_PERIOD_S
            ):
                m.last_resume_s = now_s
                self._spawn(self._rejoin(k, m))

    async def _rejoin(self, k: int, member: Member) -> None:
        """Bring a lost vehicle whose link is back into the formation (see the module docstring)."""
        vehicle, session = member.vehicle, member.vehicle.session
        coordinator = self.formation.coordinator
        member.rejoining = True
        try:
            self._event(f"vehicle {member.sysid}: link back; rejoining")
            try:  # fresh state and heartbeat: the cached ones are from before the loss
                if session.age_s("LOCAL_POSITION_NED") > _REJOIN_FRESH_S:
                    await session.wait_message("LOCAL_POSITION_NED", timeout_s=_REJOIN_TIMEOUT_S)
                if session.age_s("HEARTBEAT") > _REJOIN_FRESH_S:
                    await session.wait_message("HEARTBEAT", timeout_s=_REJOIN_TIMEOUT_S)
            except TimeoutError:
                self._event(
                    f"vehicle {member.sysid}: no fresh telemetry after its link came back; trying again later",
                    warning=True,
                )
                return
            hb = session.heartbeat
            if not hb.armed or vehicle.landed_state is MavLandedState.ON_GROUND:
                member.outcome.landed_in_failsafe = True
                self._event(
                    f"vehicle {member.sysid}: back on the ground after its failsafe "
                    f"({vehicle.adapter.mode_name(hb)}, {'armed' if hb.armed else 'disarmed'}); "
                    "it stays out of the formation",
                    warning=True,
                )
                return
            member.hold_pos_enu_m = vehicle.state().pos_enu_m.copy()
            member.streaming = True  # hold where it hovers; PX4 needs the stream before OFFBOARD
            if not vehicle.adapter.in_control_mode(hb):
                in_control = False
                for _ in range(3):  # PX4 refuses OFFBOARD until the setpoint stream has run a while
                    await self._clock.sleep(1.0)
                    result = await vehicle.adapter.resume(session)
                    in_control = await wait_until(
                        lambda: session.heartbeat is not None and vehicle.adapter.in_control_mode(session.heartbeat),
                        session,
                        _REJOIN_TIMEOUT_S if result.accepted else 1.0,
                    )
                    if in_control or session.lost.is_set():
                        break
                if not in_control or session.lost.is_set():
                    member.streaming = False
                    self._event(
                        f"vehicle {member.sysid}: would not return to setpoint control "
                        f"({result.describe()}); trying again later",
                        warning=True,
                    )
                    return
            state = vehicle.state()
            coordinator.add(k, state.pos_enu_m, state.vel_enu_mps)
            member.outcome.lost = False
            member.outcome.rejoined += 1
            self._event(
                f"vehicle {member.sysid} rejoined at its measured position: {coordinator.n_active} "
                f"vehicles re-space to {coordinator.d_near_m:.2f} m"
            )
        finally:
            member.rejoining = False

    def check_control(self) -> None:
        """Take back vehicles that slipped out of control, at most once per ``_RESUME_PERIOD_S``:
        one that left the setpoint-following mode while armed (a failsafe, a pilot) is asked
        back into it; one that disarmed itself (idle on the ground too long) is engaged again."""
        now_s = self._clock.now_s()
        for m in self.formation_members:
            hb = m.vehicle.session.heartbeat if m.flying else None
            if hb is None or (hb.armed and m.vehicle.adapter.in_control_mode(hb)):
                continue
            if now_s - m.last_resume_s < _RESUME_PERIOD_S or m.recovering:
                continue
            m.last_resume_s = now_s
            if hb.armed:
                self._event(
                    f"vehicle {m.sysid} left setpoint control ({m.vehicle.adapter.mode_name(hb)}); asking it back",
                    warning=True,
                )
                self._spawn(m.vehicle.adapter.resume(m.vehicle.session))
            else:
                self._event(f"vehicle {m.sysid} disarmed itself; engaging it again", warning=True)
                self._spawn(self._reengage(m))

    async def _reengage(self, member: Member) -> None:
        member.recovering = True
        try:
            await member.vehicle.adapter.engage(member.vehicle.session, lambda text: self._report(text))
        except (EngageError, TimeoutError) as exc:
            self._event(str(exc), warning=True)
        finally:
            member.recovering = False


__all__ = ["Formation", "Member", "Roster", "measured"]
