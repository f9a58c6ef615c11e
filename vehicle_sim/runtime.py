"""The simulator's run loop: a paced simulated clock, one shared batch, N vehicle nodes.

:class:`PacedClock` maps the monotonic wall clock to simulated time with a
speed-up ``S`` (simulated seconds per wall second). If the process cannot
keep up, simulated time is allowed to fall behind by at most
``max_lag_s`` and the clock is re-based instead of bursting -- the
achieved speed-up is then what the CPU allows, and message time stamps
(simulated) stay consistent.

:class:`Runner` owns the loop: ``select`` on every link's sockets and a
wake-up pipe until the next position-controller tick is due, then for each
due tick: every node drains its links, writes its reference, the batch
steps once for all vehicles, every node runs its state machine and
telemetry. :meth:`Runner.request_stop` is safe to call from a signal
handler; the loop then returns within one tick.

Lockstep (nodes built with ``NodeConfig.lockstep_window_s``): the batch is
never stepped past the earliest :meth:`VehicleNode.lockstep_limit_s` of its
nodes -- the latest setpoint's arrival plus the window. When it has to stop
there, every node reports its time (SYSTEM_TIME, so the ground station's
clock, which follows the vehicles', sees it) and the loop waits for input.
A ground station that stops streaming is not waited for forever: after
``lockstep_release_wall_s`` of wall time without the setpoint that would let
it go on, the holding nodes are released (:meth:`VehicleNode.lockstep_release`)
and the simulation runs on (the autopilot's own setpoint-loss failsafe then
acts in simulated time) until setpoints arrive again.
"""

from __future__ import annotations

import math
import os
import select
import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from vehicle_sim.autopilots.base import Behaviour
from vehicle_sim.behaviours import LimitArrays
from vehicle_sim.estimates import YAW, estimate_table
from vehicle_sim.node import ReferenceWriter, SmootherBank, VehicleNode, behaviour_setpoints
from vehicle_sim.services.telemetry_batch import TelemetryBatch
from vehicle_sim.sim import VehicleBatch

_WAKE_PERIOD_S = 0.02
"""The loop sleeps at most this long between batches of ticks: 50 wake-ups a second at speed-up 1.

It is simulated time: at speed-up S the loop wakes every ``_WAKE_PERIOD_S / S`` wall seconds, or a
20x run would step 0.4 s of flight per wake-up and read the ground station's setpoints at 2.5 Hz."""
_EARLY_S = 0.0005
"""A tick may run this many wall seconds early (poll() wakes with coarse timers); at most a quarter
tick of wall time at high speed-ups."""


TICK_PHASES = ("poll", "handle_inbound", "before_step", "physics", "after_step")
"""The phases of :meth:`Runner.tick`, in order: the links polled, the input handled, the references
written (behaviours, smoothers), the physics stepped, the state machines run and telemetry sent."""


class PacedClock:
    """Simulated time paced against a monotonic clock (injected)."""

    def __init__(
        self, speedup: float, *, monotonic: Callable[[], float] = time.monotonic, max_lag_s: float = 0.25
    ) -> None:
        if not speedup > 0.0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self.monotonic = monotonic
        self.max_lag_s = max_lag_s
        self._wall0 = monotonic()
        self._sim0 = 0.0
        self.rebases = 0

    def sim_target_s(self) -> float:
        """Simulated time that should have been reached by now."""
        return self._sim0 + (self.monotonic() - self._wall0) * self.speedup

    def wall_delay_s(self, sim_s: float) -> float:
        """Wall seconds until ``sim_s`` is due (0 if already due)."""
        return max(0.0, (sim_s - self.sim_target_s()) / self.speedup)

    def keep_up(self, sim_now_s: float) -> None:
        """Re-base if the simulation lags more than ``max_lag_s`` behind the target."""
        if self.sim_target_s() - sim_now_s > self.max_lag_s * max(1.0, self.speedup / 10.0):
            self._wall0 = self.monotonic()
            self._sim0 = sim_now_s
            self.rebases += 1


class TickObserver(Protocol):
    """Something that samples the batch after each tick (the ground-truth logger)."""

    def after_tick(self, batch: VehicleBatch) -> None: ...


@dataclass
class RunStats:
    ticks: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    lockstep_waits: int = 0
    """Times the loop stopped at the lockstep limit to wait for the ground station."""
    lockstep_wait_wall_s: float = 0.0
    """Wall seconds spent waiting there."""
    lockstep_releases: int = 0
    """Times it gave up waiting (``lockstep_release_wall_s``) and released the holding nodes."""


class Runner:
    """Drives one batch and its nodes in (scaled) real time."""

    def __init__(
        self,
        batch: VehicleBatch,
        nodes: list[VehicleNode],
        clock: PacedClock,
        *,
        observers: list[TickObserver] | None = None,
        max_ticks_per_wake: int = 200,
        lockstep_release_wall_s: float = 0.25,
    ) -> None:
        self.batch = batch
        self.nodes = nodes
        self.clock = clock
        self.observers = list(observers or [])
        rates = batch.rates
        self.steps_per_tick = max(1, int(round(rates.physics_hz / rates.position_hz)))
        self.tick_s = self.steps_per_tick * batch.dt_s
        self._max_ticks = max_ticks_per_wake
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.stats = RunStats()
        self._fds: list[int] | None = None
        self._node_fds: list[frozenset[int] | None] = []
        self._poller = None
        self._fds_refresh_s = 0.0
        self._lockstep = any(getattr(node.config, "lockstep_window_s", None) is not None for node in nodes)
        if not lockstep_release_wall_s > 0.0:
            raise ValueError(f"lockstep_release_wall_s must be > 0, got {lockstep_release_wall_s}")
        self.lockstep_release_wall_s = float(lockstep_release_wall_s)
        # The nodes' reference smoothers in one bank, stepped in one compiled call per tick.
        self.smoothers: SmootherBank | None = None
        self._references: ReferenceWriter | None = None
        self._telemetry: TelemetryBatch | None = None
        self.batched = True
        """Write the references and send the fast telemetry of all nodes in one pass each per tick
        (:class:`~vehicle_sim.node.ReferenceWriter`, :class:`~vehicle_sim.services.telemetry_batch.TelemetryBatch`);
        False: every node on its own (:meth:`VehicleNode.finish_step`, :meth:`VehicleNode.after_step`),
        the same bytes at a higher cost (what the batched passes are checked against)."""
        if nodes:
            self.smoothers = SmootherBank(len(nodes), nodes[0]._dt_position_s)
            for row, node in enumerate(nodes):
                node.use_bank(self.smoothers, row)
            # ... and their references written into the batch in one more.
            self._references = ReferenceWriter(nodes, self.smoothers)
            self._telemetry = TelemetryBatch(nodes, self.smoothers)
            self._estimates = estimate_table(batch, nodes[0].estimator)
            self._node_rows = np.array([node._ref.row for node in nodes], dtype=np.int64)
            self._node_index = np.array([node.index for node in nodes], dtype=np.int64)
            self._node_boot_t_s = np.array([node._boot_t_s for node in nodes], dtype=np.float64)

    def request_stop(self) -> None:
        """Ask the loop to return (async-signal-safe)."""
        self._stop = True
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def tick(self, spans: dict[str, float] | None = None) -> None:
        """One position-controller period for every vehicle (usable without the clock, e.g. in tests).

        ``spans``: the wall seconds of each phase (:data:`TICK_PHASES`) are added to it (the
        simulator's tick benchmark).
        """
        clock = time.perf_counter if spans is not None else None
        t0 = clock() if clock else 0.0
        pending = self._inbound_pending()
        t1 = clock() if clock else 0.0
        for node, has_input in zip(self.nodes, pending):
            if has_input:
                node.handle_inbound()
        t2 = clock() if clock else 0.0
        batched = self.batched and self._references is not None
        if batched:
            following: list[int] = []  # the nodes following external targets: their rows' inputs at once
            disarmed: list[int] = []  # the disarmed ones: their rows reset at once
            behaving: dict[Behaviour, list[int]] = {}  # take-off, land, hold: each one's setpoints at once
            for k, node in enumerate(self.nodes):
                if node.prepare_external():
                    following.append(k)
                elif node.prepare_disarmed():
                    disarmed.append(k)
                elif (kind := node.batched_behaviour()) is not None:
                    behaving.setdefault(kind, []).append(k)
                else:
                    node.prepare_step()
            if following:
                self._follow_external(following)
            for kind, ks in behaving.items():
                self._follow_behaviour(kind, ks)
            if disarmed:
                ks = np.array(disarmed, dtype=np.int64)
                index = self._node_index[ks]
                table = self._estimates.at(self.batch.step_count)
                self.smoothers.reset_rows(self._node_rows[ks], table.pos_ned_m[index], table.angles[index, YAW])
        else:
            for node in self.nodes:
                node.prepare_step()
        if self.smoothers is not None:
            self.smoothers.smooth()  # every armed node's reference, one position step
        if batched:
            self._references.finish_steps()
        else:
            for node in self.nodes:
                node.finish_step()
        t3 = clock() if clock else 0.0
        self.batch.step(self.steps_per_tick)
        t4 = clock() if clock else 0.0
        if batched:
            for node in self.nodes:
                node.advance_state()
            self._telemetry.send_due()  # every node's due streams, the fast ones packed together
            if self._lockstep:
                for node in self.nodes:
                    node.finish_tick()
        else:
            for node in self.nodes:
                node.after_step()
        t5 = clock() if clock else 0.0
        for obs in self.observers:
            obs.after_tick(self.batch)
        self.stats.ticks += 1
        if spans is not None:
            for key, dt in zip(TICK_PHASES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                spans[key] = spans.get(key, 0.0) + dt

    def _follow_behaviour(self, kind: Behaviour, ks: list[int]) -> None:
        """The nodes ``ks`` (positions in :attr:`nodes`) flying behaviour ``kind`` (TAKEOFF, LAND or
        HOLD): its setpoints for all of them in one call of :mod:`vehicle_sim.behaviours`, then each
        node's smoother row (VehicleNode.follow_behaviour)."""
        nodes = [self.nodes[k] for k in ks]
        lim = LimitArrays.of([node.ap.motion_limits() for node in nodes])
        pos = None
        if kind is not Behaviour.TAKEOFF:
            pos = self._estimates.at(self.batch.step_count).pos_ned_m[self._node_index[np.array(ks, dtype=np.int64)]]
        sp = behaviour_setpoints(kind, nodes, pos, lim)
        for row, node in enumerate(nodes):
            node.follow_behaviour(sp, row)

    def _follow_external(self, following: list[int]) -> None:
        """The smoother rows of the nodes ``following`` (positions in :attr:`nodes`) that follow their
        external targets: their per-tick inputs for all of them at once (SmootherBank.follow_external)."""
        ks = np.array(following, dtype=np.int64)
        rows, index = self._node_rows[ks], self._node_index[ks]
        batch = self.batch
        table = self._estimates.at(batch.step_count)
        self.smoothers.follow_external(
            rows,
            self._node_boot_t_s[ks],
            batch.t_s,
            table.pos_ned_m[index],
            table.vel_ned_mps[index],
            batch.state.on_ground[index],
        )

    def lockstep_limit_s(self) -> float:
        """Batch time the loop may step to (``inf`` unless lockstep holds a node)."""
        if not self._lockstep:
            return math.inf
        return min(node.lockstep_limit_s() for node in self.nodes)

    def _tick_allowed(self) -> bool:
        return not self._lockstep or self.batch.t_s + self.tick_s <= self.lockstep_limit_s() + 1e-9

    def _clear_wake(self, readable: set[int]) -> None:
        if self._wake_r in readable:
            try:
                os.read(self._wake_r, 64)
            except OSError:
                pass

    def _drain(self, readable: set[int]) -> None:
        """Act on the input of the nodes whose links are in ``readable`` (and of unwatchable ones)."""
        self._clear_wake(readable)
        for node, fds in zip(self.nodes, self._node_fds):
            if self._has_input(fds, readable):
                node.handle_inbound()

    def _wait_lockstep(self, blocked_wall_s: float) -> bool:
        """Held at the lockstep limit since ``blocked_wall_s`` (monotonic): wait for input a while.

        Returns True if the wait gave up (``lockstep_release_wall_s`` passed) and released the
        holding nodes.
        """
        waited_s = time.monotonic() - blocked_wall_s
        if waited_s >= self.lockstep_release_wall_s:
            limit_s = self.lockstep_limit_s()
            for node in self.nodes:
                if node.lockstep_limit_s() <= limit_s + self.tick_s:
                    node.lockstep_release()
            self.stats.lockstep_releases += 1
            return True
        readable = self._wait_readable(min(self.lockstep_release_wall_s - waited_s, 0.05))
        self._drain(readable)
        return False

    def _wait_readable(self, timeout_s: float) -> set[int]:
        """Sleep up to ``timeout_s`` until a link (or the wake-up pipe) is readable; the readable fds."""
        fds = self._filenos()
        try:
            if self._poller is not None:
                return {fd for fd, _ in self._poller.poll(timeout_s * 1000.0)}
            return set(select.select(fds, [], [], timeout_s)[0])
        except InterruptedError:
            return set()

    def _inbound_pending(self) -> list[bool]:
        """Per node: may it have input? One poll() over every link instead of a failing read per vehicle.

        A node with a link that has no descriptor to watch (e.g. a TCP client still connecting) is
        always drained, as before.
        """
        self._filenos()
        if self._poller is None:
            return [True] * len(self.nodes)
        ready = {fd for fd, _ in self._poller.poll(0)}
        return [self._has_input(fds, ready) for fds in self._node_fds]

    @staticmethod
    def _has_input(node_fds: frozenset[int] | None, readable: set[int]) -> bool:
        """A node may have input: an unwatchable link (always drained) or a readable descriptor."""
        return node_fds is None or not readable.isdisjoint(node_fds)

    def _filenos(self) -> list[int]:
        """Descriptors to wait on; transports' housekeeping (reconnects) at most every 0.1 s wall."""
        now = time.monotonic()
        if self._fds is None or now >= self._fds_refresh_s:
            fds = [self._wake_r]
            node_fds: list[frozenset[int] | None] = []
            for node in self.nodes:
                mine: set[int] = set()
                watchable = True
                for session in node.sessions:
                    session.transport.poll()
                    link_fds = session.transport.filenos()
                    watchable = watchable and bool(link_fds)
                    mine.update(link_fds)
                fds.extend(mine)
                node_fds.append(frozenset(mine) if watchable and mine else None)
            if fds != self._fds or self._poller is None:  # re-register only when the set changed
                poller = select.poll() if hasattr(select, "poll") else None  # no FD_SETSIZE limit
                if poller is not None:
                    for fd in fds:
                        poller.register(fd, select.POLLIN)
                self._poller = poller
            self._fds = fds
            self._node_fds = node_fds
            self._fds_refresh_s = now + 0.1
        return self._fds

    def run(self, *, until_sim_s: float | None = None, max_wall_s: float | None = None) -> RunStats:
        """Run until :meth:`request_stop`, ``until_sim_s`` simulated seconds or ``max_wall_s`` wall seconds.

        Blocks; returns the stats accumulated over all runs.
        """
        wall0 = time.monotonic()
        last_wake = wall0
        sim0 = self.batch.t_s
        speedup = max(1.0, self.clock.speedup)
        wake_period_s = _WAKE_PERIOD_S / speedup
        early_s = min(_EARLY_S, 0.25 * self.tick_s / speedup)
        blocked_wall_s: float | None = None  # lockstep: held at the limit since (monotonic)
        try:
            while not self._stop:
                if until_sim_s is not None and self.batch.t_s >= until_sim_s:
                    break
                if max_wall_s is not None and time.monotonic() - wall0 >= max_wall_s:
                    break
                if not self._tick_allowed():
                    if blocked_wall_s is None:
                        blocked_wall_s = time.monotonic()
                        self.stats.lockstep_waits += 1
                        self._filenos()
                        for node in self.nodes:
                            node.report_time()
                    if not self._wait_lockstep(blocked_wall_s):
                        continue  # still held (or new input): look again
                if blocked_wall_s is not None:  # went on: input let it, or the wait gave up
                    self.stats.lockstep_wait_wall_s += time.monotonic() - blocked_wall_s
                    blocked_wall_s = None
                # Sleep until the next tick is due, but wake at most every _WAKE_PERIOD_S (ticks then
                # run in a batch); never sleep while ticks are overdue. Input still wakes us at once.
                next_sim = self.batch.t_s + self.tick_s
                due_s = self.clock.wall_delay_s(next_sim)
                delay = max(due_s, wake_period_s - (time.monotonic() - last_wake)) if due_s > 0.0 else 0.0
                if delay > early_s:
                    slept_from = time.monotonic()
                    readable = self._wait_readable(delay)
                    if time.monotonic() - slept_from < delay - early_s:  # woke early: by input or a stop
                        self._drain(readable)  # input before the tick is due: act on it now, tick later
                        continue
                    self._clear_wake(readable)
                else:
                    self._filenos()
                last_wake = time.monotonic()
                n = 0
                while (
                    n < self._max_ticks
                    and not self._stop
                    and self.clock.wall_delay_s(self.batch.t_s + self.tick_s) <= early_s
                    and self._tick_allowed()
                ):
                    self.tick()
                    n += 1
                    if until_sim_s is not None and self.batch.t_s >= until_sim_s:
                        break
                self.clock.keep_up(self.batch.t_s)
        finally:
            self.stats.wall_s += time.monotonic() - wall0
            self.stats.sim_s += self.batch.t_s - sim0
        return self.stats

    def close(self) -> None:
        for node in self.nodes:
            for session in node.sessions:
                session.close()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
