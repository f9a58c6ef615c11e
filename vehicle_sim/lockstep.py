"""The lockstep gate: which simulated instant each received message takes effect at, and how far a vehicle may run.

Lockstep (``vehicle-sim run --lockstep``, :attr:`vehicle_sim.node.NodeConfig.lockstep_window_s` = W,
``lockstep_pipeline`` = P; docs/lockstep.md) makes the simulator wait for the ground station instead
of flying on without it, so that a fast or loaded run sees the setpoints at the same simulated
instants as a real-time one. The first setpoint of a stream is applied at once; the windows
``[t0 + jW, t0 + (j+1)W]`` lie on the grid of whole windows (``t0`` a multiple of W), the first the
one it arrived in; at each window's end the vehicle reports its time, and the ground station
answers with the next setpoint. Setpoint ``k`` (``k >= 1``) answers window ``k``'s start and is
applied at the start of window ``k + P``. With ``r`` setpoints received the vehicle may run to
``t0 + (r + P) W``, the start of the window that needs the next one.

:class:`LockstepGate` holds that bookkeeping for one vehicle and nothing else: it is given batch
times (simulated seconds of the shared batch) and the received messages as calls to make, and makes
them when their instant comes. It sends nothing and reads no clock: the node
(:class:`vehicle_sim.node.VehicleNode`) asks it and acts.
"""

from __future__ import annotations

import collections
import math
from typing import Callable

LOCKSTEP_EPS_S = 1e-9
"""Batch times within this are the same instant (sums of window lengths differ in the last bits)."""


class LockstepGate:
    """Lockstep bookkeeping of one vehicle (module docstring). All times are batch times, s."""

    def __init__(self, window_s: float, pipeline: int) -> None:
        self.window_s = float(window_s)
        """W: the ground station's setpoint period, s."""
        self.pipeline = int(pipeline)
        """P: windows by which each setpoint after a stream's first is applied late."""
        self.t0_s: float | None = None
        """Start of the current stream's first window, the multiple of W at or before its first
        setpoint's batch time (None: not held)."""
        self.count = 0
        """Setpoints received since ``t0_s`` (the first one included)."""
        self.report_s = math.inf
        """Batch time of the next window's end, when the vehicle says how far it got."""
        self._setpoints: collections.deque[tuple[float, Callable[[], None]]] = collections.deque()
        """Received setpoints not applied yet, as (batch time to apply at, handler call)."""
        self._commands: collections.deque[tuple[float, Callable[[], None]]] = collections.deque()
        """Other received messages not handled yet (:meth:`command`), in arrival order."""

    @property
    def holds_commands(self) -> bool:
        """A message other than a setpoint is waiting for its instant."""
        return bool(self._commands)

    def takes_commands(self) -> bool:
        """Messages other than setpoints go through :meth:`command` (held, or some already wait)."""
        return self.t0_s is not None or bool(self._commands)

    def limit_s(self, flies_by_itself: bool) -> float:
        """Batch time the vehicle may be stepped to; ``inf`` when it is not held.

        Not held: no setpoint since the last release (:meth:`release`), or ``flies_by_itself`` (armed
        in a mode that takes no setpoints, land, return, hold: the ground station need not stream then).
        """
        if self.t0_s is None or flies_by_itself:
            return math.inf
        return self.t0_s + (self.count + self.pipeline) * self.window_s

    def release(self) -> None:
        """Stop holding the vehicle until the next setpoint (the ground station stopped streaming).

        Setpoints still queued are applied at their windows' starts as the vehicle runs on.
        """
        self.t0_s = None
        self.report_s = math.inf

    def setpoint(self, t_s: float, apply: Callable[[], None], on_stream_start: Callable[[float, float], None]) -> None:
        """A setpoint arrived at batch time ``t_s``: ``apply`` it now (a new stream) or queue it for its window.

        Setpoint ``r`` (counted from the stream's first) answers window ``r``'s start. One that
        arrives before the vehicle got there (the ground station's periods lead the windows: the
        vehicle ran ahead of it before the stream began) answers the window the vehicle is in, and
        replaces any later one queued: the count then follows the vehicle's windows again. A new
        stream calls ``on_stream_start(t0_s, window_s)`` before its first setpoint is applied.
        """
        window_s = self.window_s
        t0 = self.t0_s
        if t0 is None:  # the first setpoint of a stream (the node releases one in a self-flying mode)
            # Windows on the grid of whole windows in simulated time, the first the one the stream
            # began in: the same phase against the control loops and the telemetry in every run (the
            # instant the first setpoint arrives depends on the wall clock: up to 4 % RMS between runs).
            t0 = window_s * math.floor(t_s / window_s + LOCKSTEP_EPS_S)
            self.t0_s = t0
            self.count = 1
            self.report_s = t0 + window_s
            self._commands_before(t_s, t_s)
            on_stream_start(t0, window_s)
            apply()
            return
        k = self.count
        if t0 + k * window_s > t_s + LOCKSTEP_EPS_S:
            k = int((t_s - t0) / window_s + LOCKSTEP_EPS_S)
        self.count = k + 1
        at_s = t0 + (k + self.pipeline) * window_s
        queue = self._setpoints
        while queue and queue[-1][0] >= at_s - LOCKSTEP_EPS_S:
            queue.pop()
        self._commands_before(max(at_s, t_s), t_s)
        if at_s <= t_s + LOCKSTEP_EPS_S:
            apply()
        else:
            queue.append((at_s, apply))

    def command(self, t_s: float, limit_s: float, tick_s: float, apply: Callable[[], None]) -> None:
        """A message other than a setpoint arrived while the vehicle is held: handle it at the limit.

        The ground station sent it between two setpoints, and the next one, whose window the vehicle
        may run to (``limit_s``, :meth:`limit_s`), is applied at that limit: so is this message, just
        before it, at the last position tick (``tick_s`` long) at or before the limit. Handled on
        arrival instead, a command (OFFBOARD, arm) would take effect wherever the vehicle had got to
        in its pipelined windows, an instant the wall clock chooses: up to P windows early, different
        in every run. The vehicle never waits for it: it is stepped to the limit without another
        setpoint (and, released, runs on past it).
        """
        commands = self._commands
        if limit_s < math.inf:  # the last tick at or before the limit: where the vehicle stops for it
            at_s = t_s + math.floor((limit_s - t_s) / tick_s + 1e-6) * tick_s
        else:  # not held (any more): now
            at_s = t_s
        if commands:  # never before one that arrived earlier (a realigned stream can lower the limit)
            at_s = max(at_s, commands[-1][0])
        commands.append((at_s, apply))
        self.apply_due_commands(t_s)

    def _commands_before(self, at_s: float, t_s: float) -> None:
        """A setpoint goes in at ``at_s``: the held messages that arrived before it go no later (a
        realigned stream can put it before them), those due now (``t_s``) at once."""
        commands = self._commands
        if commands and commands[-1][0] > at_s + LOCKSTEP_EPS_S:
            self._commands = commands = collections.deque((min(c_s, at_s), apply) for c_s, apply in commands)
        if commands:
            self.apply_due_commands(t_s)

    def apply_due_commands(self, t_s: float) -> None:
        """Handle the held messages whose instant has come by batch time ``t_s``.

        A command's instant is a window's start, where the setpoint that arrived after it is
        applied (:meth:`apply_due_setpoints`, at the start of the tick from there): the command goes first.
        """
        now_s = t_s + LOCKSTEP_EPS_S
        while self._commands and self._commands[0][0] <= now_s:
            self._commands.popleft()[1]()

    def apply_due_setpoints(self, t_s: float) -> None:
        """Apply the queued setpoints whose window began by batch time ``t_s``."""
        queue = self._setpoints
        while queue and queue[0][0] <= t_s + LOCKSTEP_EPS_S:
            queue.popleft()[1]()

    def window_ended(self, t_s: float) -> bool:
        """Whether a window ended by batch time ``t_s`` (the vehicle then reports its time); moves
        the next report to the end of the window ``t_s`` is in."""
        if t_s + LOCKSTEP_EPS_S < self.report_s:
            return False
        while self.report_s <= t_s + LOCKSTEP_EPS_S:
            self.report_s += self.window_s
        return True
