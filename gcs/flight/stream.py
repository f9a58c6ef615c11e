"""The setpoint stream: every streaming vehicle's setpoint at ``setpoints.rate_hz``, the
coordinator stepped on a fixed grid.

Setpoints go out at ``setpoints.rate_hz`` (mission time, see :mod:`gcs.clock`) with position,
velocity, acceleration and yaw, through each vehicle's adapter and in its own local NED
(:class:`gcs.vehicle.Vehicle`), one frame conversion for all of them
(:class:`gcs.vehicle.SetpointBatch`). While the formation flies, a vehicle gets its row of the
coordinator's references, the altitude on the quintic climb (SPEC §5); a vehicle with no reference
(arming, out of the formation, held by the separation guard, landing) holds at its member's
``hold_pos_enu_m``. Each tick also feeds the minimum-separation tracking and, at
``record_period_s``, the Foxglove scene. This loop is the ground station's hot path: it works on
locals and on the arrays the coordinator returns, and allocates per vehicle only where some vehicle
has no reference.
"""

from __future__ import annotations

import collections
import contextlib
import math
from collections.abc import Callable, Sequence

import numpy as np

from gcs.clock import Clock
from gcs.flight.roster import Member, Roster, measured
from gcs.formation.profile import quintic_profile
from gcs.formation.safety import LAG_WINDOW_S, GuardAction, SeparationGuard
from gcs.mission import Mission
from gcs.vehicle import SetpointBatch

# At most this many coordinator steps per setpoint tick when catching up after a stall.
_MAX_CATCH_UP_STEPS = 25
# A coordinator step or a 10 Hz record counts as due this long before its instant (mission s): the
# instants and the clock are float sums that land on the same grid by different roundings.
_STEP_DUE_EPS_S = 1e-6


def coordinator_steps_due(
    coordinator_t_s: float, horizontal_t_s: float, period_s: float, max_steps: int = _MAX_CATCH_UP_STEPS
) -> int:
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


class SetpointStream:
    """Sends the roster's streaming vehicles their setpoints at the mission's rate (:meth:`run`).

    ``guard``: the separation guard; the coordinator advances only while it says FLY (held, its
    clock runs on so that it does not catch up in a burst on resume). ``on_tick``: called after every
    tick's send (the minimum-separation tracking). ``scene`` (with ``recorder``): the Foxglove
    records, every ``record_period_s``; ``recorder``: its ``batched()`` block groups a tick's
    MAVLink records.
    """

    def __init__(
        self,
        mission: Mission,
        clock: Clock,
        roster: Roster,
        guard: SeparationGuard,
        *,
        on_tick: Callable[[], None],
        recorder=None,
        scene=None,
        record_period_s: float = 0.1,
    ) -> None:
        self._mission = mission
        self._clock = clock
        self._roster = roster
        self._guard = guard
        self._on_tick = on_tick
        self._recorder = recorder
        self._scene = scene
        self._record_period_s = record_period_s
        self._record_due_s = -math.inf  # the next 10 Hz record's instant, mission s
        self._setpoints = SetpointBatch()
        self._landing = False  # every vehicle holds where it is while it is brought down
        self.coordinator_t_s = 0.0
        """Mission seconds of horizontal motion the coordinator has stepped through (read-only outside)."""
        # Horizontal references sent over the last LAG_WINDOW_S (the separation guard's path).
        self._ref_history: collections.deque = collections.deque(
            maxlen=max(1, int(round(LAG_WINDOW_S * mission.setpoints.rate_hz)))
        )
        # What the last tick sent: (members, (k, 3) positions, (k, 3) velocities), world ENU.
        self._sent: tuple[list[Member], np.ndarray, np.ndarray] | None = None

    async def run(self) -> None:
        """Send every streaming vehicle its setpoint at the mission rate; step the coordinator.
        Runs until cancelled."""
        mission, clock, roster, guard = self._mission, self._clock, self._roster, self._guard
        period_s = 1.0 / mission.setpoints.rate_hz
        yaw = mission.setpoints.yaw_enu_rad
        zero = np.zeros(3)
        next_s = clock.now_s()
        while True:
            next_s += period_s
            await clock.sleep(next_s - clock.now_s())
            now_s = clock.now_s()
            if now_s - next_s > 10 * period_s:  # fell far behind (loaded machine): resynchronise
                next_s = now_s
            ref = None
            formation = roster.formation
            if formation is not None and guard.action is GuardAction.FLY and not self._landing:
                coordinator = formation.coordinator
                # The tick's scheduled time, not the clock's: with the loop's wake-up jitter the
                # coordinator would take 0 or 2 steps in ticks near its step boundaries, and the
                # references would stutter (the RMS would differ from run to run).
                t_s = next_s - formation.t0_s
                # Horizontal motion starts with the climb (overlap) or after it; the coordinator
                # advances in fixed steps of the setpoint period and catches up if this loop lagged.
                horizontal_t_s = t_s - (0.0 if mission.altitude.overlap else formation.plan.climb_time_s)
                for _ in range(coordinator_steps_due(self.coordinator_t_s, horizontal_t_s, period_s)):
                    coordinator.step(period_s, mission.target_enu_m()[:2])
                    self.coordinator_t_s += period_s
                alt = quintic_profile(
                    t_s, formation.start_alt_m, mission.altitude.target_m, formation.plan.climb_time_s
                )  # SPEC §5 quintic climb
                ref = coordinator.setpoints(alt, yaw)  # stage info only when recorded
                self._ref_history.append(coordinator.state.pos_xy_m.copy())
            elif guard.action is not GuardAction.FLY:
                self.coordinator_t_s += period_s  # frozen while held: no catch-up burst on resume
            members = formation.members if ref is not None else roster.members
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
                with self._recorder.batched() if self._recorder is not None else contextlib.nullcontext():
                    self._setpoints.send(vehicles, pos, vel, acc, yaw)
                self._sent = (sent_members, pos, vel)
            self._on_tick()
            if (
                self._scene is not None
                and (due_s := next_record_due_s(now_s, self._record_due_s, self._record_period_s)) is not None
            ):
                self._record_due_s = due_s
                self._record(ref)

    def _record(self, ref) -> None:
        """The Foxglove scene of every vehicle with a position (with ``ref``, the tick's references)."""
        members = [m for m in self._roster.members if m.vehicle is not None and m.vehicle.state() is not None]
        if not members:
            return
        formation = self._roster.formation if ref is not None else None
        self._scene.record(
            members,
            measured(members),
            ref,
            None if formation is None else formation.members,
            None if formation is None else formation.coordinator.info,
        )

    def references_sent(self, members: Sequence[Member]) -> tuple[np.ndarray, np.ndarray]:
        """(k, 3) positions and velocities the last tick sent ``members``, world ENU (a member it did
        not send to: its measured position, at rest)."""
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

    def recent_references_xy(self, ks: Sequence[int]) -> list[np.ndarray]:
        """The coordinator's horizontal references for indices ``ks`` over the last LAG_WINDOW_S,
        oldest first: a list of (len(ks), 2) world ENU m (empty before the formation streams)."""
        return [h[ks] for h in self._ref_history]

    def hold_at_last_sent(self, members: Sequence[Member]) -> None:
        """Stop the formation's references for good (the landing): every vehicle holds at its hold
        position, each of ``members`` where the last tick sent it."""
        self._landing = True
        sent = self._sent
        for m in members:
            if sent is not None and m in sent[0]:
                j = sent[0].index(m)
                if np.isfinite(sent[1][j]).all():
                    m.hold_pos_enu_m = np.array(sent[1][j], dtype=float)


__all__ = ["SetpointStream", "coordinator_steps_due", "next_record_due_s"]
