"""One MAVLink session per vehicle: heartbeats, commands with acks, streams, link health.

A :class:`VehicleSession` sits between a :class:`~gcs.link.Link` and the
domain. It filters the link's traffic for one system id, keeps the latest
message of each type, sends the ground station's heartbeat, runs
COMMAND_LONG with retries where each wait for COMMAND_ACK is an asyncio
future with a timeout on the injected (mission-time) clock, requests stream
rates with MAV_CMD_SET_MESSAGE_INTERVAL, and declares the vehicle lost when
nothing from its autopilot component has arrived for ``heartbeat_timeout_s``
(any message is a sign of life: at 30 % loss three 1 Hz heartbeats in a row
go missing often, while the 25 Hz telemetry still gets through), and found
again as soon as its autopilot speaks again.

:func:`discover` waits for autopilots to announce themselves on a set of links.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from gcs.clock import Clock
from gcs.link import Link, Message, MessageSpec
from mavwire.enums import MavAutopilot, MavCmd, MavComponent, MavModeFlag, MavResult, MavType

log = logging.getLogger(__name__)

#: Floor of an ack wait in wall seconds. At high speedups a mission-time timeout
#: shrinks below the operating system's scheduling jitter on a loaded machine;
#: a round trip on loopback needs a few milliseconds of wall time whatever the
#: speedup. Command timeouts are therefore max(timeout in mission time, this).
MIN_ACK_WAIT_WALL_S = 0.2


@dataclass(frozen=True)
class SessionParams:
    """Timing of a session, in mission seconds (see :mod:`gcs.clock`)."""

    heartbeat_period_s: float = 1.0
    """Ground-station HEARTBEAT period."""
    heartbeat_timeout_s: float = 2.5
    """Nothing from the vehicle's autopilot (any message, not only HEARTBEAT) for this long:
    the vehicle is lost. The target is "lost within 3 s of 100 % loss": 2.5 s of silence
    plus the watch period (``heartbeat_timeout_s / 25``) and the last message's age stays
    under 3 s. At 25 Hz telemetry and 30 % loss a 2.5 s gap has probability ~0.3**60."""
    command_timeout_s: float = 1.0
    """Wait for a COMMAND_ACK this long per attempt."""
    command_retries: int = 3
    """Extra attempts after the first when no ack comes (confirmation field counts them)."""
    target_compid: int = int(MavComponent.AUTOPILOT1)
    """Component commands go to (SPEC §7: the autopilot, 1, not 0)."""


@dataclass(frozen=True)
class CommandResult:
    """Outcome of one command. ``result`` is None when no ack arrived in any attempt."""

    command: int
    result: MavResult | None
    attempts: int
    result_param2: int = 0

    @property
    def accepted(self) -> bool:
        return self.result is MavResult.ACCEPTED

    def describe(self) -> str:
        name = MavCmd(self.command).name if self.command in MavCmd._value2member_map_ else str(self.command)
        what = "no ack" if self.result is None else self.result.name
        return f"{name}: {what} after {self.attempts} attempt(s)"


@dataclass(frozen=True)
class HeartbeatInfo:
    """What the vehicle's latest HEARTBEAT says."""

    autopilot: int
    vehicle_type: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MavModeFlag.SAFETY_ARMED)

    @classmethod
    def from_message(cls, msg: Message) -> HeartbeatInfo:
        return cls(msg["autopilot"], msg["type"], msg["base_mode"], msg["custom_mode"], msg["system_status"])


@dataclass(frozen=True)
class LinkHealth:
    """Link health of one vehicle at one instant."""

    heartbeat_age_s: float
    """Mission seconds since the last HEARTBEAT (inf if none)."""
    rx_messages: int
    tx_messages: int
    lost: bool
    silence_s: float = float("inf")
    """Mission seconds since the last message of any kind from the autopilot (inf if none)."""


_SPECIAL_NAMES = frozenset({"HEARTBEAT", "COMMAND_ACK"})
"""Messages the session itself acts on beyond keeping the latest (autopilot heartbeats, command acks)."""


def is_autopilot_heartbeat(msg: Message) -> bool:
    """True for a HEARTBEAT from a vehicle's autopilot (not a GCS, not a peripheral)."""
    return msg.name == "HEARTBEAT" and msg["type"] != MavType.GCS and msg["autopilot"] != MavAutopilot.INVALID


class VehicleSession:
    """MAVLink session with vehicle ``sysid`` over ``link``.

    Create it, then run :meth:`run` as a task (it sends heartbeats and watches
    for loss until cancelled). :meth:`close` unsubscribes from the link.
    """

    def __init__(self, link: Link, sysid: int, clock: Clock, params: SessionParams = SessionParams()) -> None:
        self.link = link
        self.sysid = sysid
        self.clock = clock
        self.params = params
        self._latest: dict[str, Message] = {}
        self._latest_t_s: dict[str, float] = {}
        self._waiters: list[tuple[str, Callable[[Message], bool], asyncio.Future]] = []
        self._pending_acks: dict[int, asyncio.Queue[Message]] = {}
        self._listeners: list[tuple[Callable[[Message], None], frozenset[str] | None]] = []
        self._listeners_all: tuple[Callable[[Message], None], ...] = ()
        self._listeners_of: dict[str, tuple[Callable[[Message], None], ...]] = {}
        # Names whose messages need more than being kept as the latest (see _on_messages).
        self._special_names: frozenset[str] = _SPECIAL_NAMES
        self._command_locks: dict[int, asyncio.Lock] = {}
        self._last_heartbeat_s: float | None = None
        self._last_alive_s: float | None = None
        self.lost_count = 0
        """How many times the vehicle was declared lost."""
        self.heartbeat: HeartbeatInfo | None = None
        self.lost = asyncio.Event()
        self.found = asyncio.Event()
        self._unsubscribe = link.subscribe_datagrams(self._on_messages)

    def __repr__(self) -> str:
        return f"VehicleSession(sysid={self.sysid}, {self.link!r})"

    def close(self) -> None:
        self._unsubscribe()
        for _, _, fut in self._waiters:
            fut.cancel()

    # -- receive ----------------------------------------------------------------

    def add_listener(
        self, listener: Callable[[Message], None], names: Iterable[str] | None = None
    ) -> Callable[[], None]:
        """Call ``listener`` for every message from this vehicle, or only for those named in ``names``
        (a listener of one kind then costs the other messages nothing); returns a remover."""
        entry = (listener, None if names is None else frozenset(names))
        self._listeners.append(entry)
        self._index_listeners()

        def remove() -> None:
            if entry in self._listeners:
                self._listeners.remove(entry)
                self._index_listeners()

        return remove

    def _index_listeners(self) -> None:
        self._listeners_all = tuple(f for f, names in self._listeners if names is None)
        by_name: dict[str, list] = {}
        for f, names in self._listeners:
            for name in names or ():
                by_name.setdefault(name, []).append(f)
        self._listeners_of = {name: tuple(fs) for name, fs in by_name.items()}
        self._special_names = _SPECIAL_NAMES | self._listeners_of.keys()

    def _on_messages(self, msgs: list[Message]) -> None:
        """A datagram's messages: those from this vehicle taken in order, with one time observation (the
        datagram's newest ``time_boot_ms``: its frames were sent together) and one clock reading.

        A message that no waiter, listener or protocol rule (heartbeat, command ack) asks for is only
        kept as the latest of its name: the telemetry streams, nearly every message.
        """
        sysid = self.sysid
        mine = msgs
        boot_ms = None
        for msg in msgs:
            if msg.src_sysid != sysid:  # another vehicle's on a shared link: keep only this one's
                mine = [m for m in msgs if m.src_sysid == sysid]
                boot_ms = max((t for m in mine if (t := m.fields.get("time_boot_ms")) is not None), default=None)
                break
            t_ms = msg.fields.get("time_boot_ms")
            if t_ms is not None and (boot_ms is None or t_ms > boot_ms):
                boot_ms = t_ms
        if not mine:
            return
        clock = self.clock
        if boot_ms is not None:
            clock.observe(sysid, boot_ms * 1e-3)
        now_s = clock.now_s()
        target_compid = self.params.target_compid
        latest = self._latest
        latest_t_s = self._latest_t_s
        special = None if self._waiters or self._listeners_all else self._special_names
        from_autopilot = None  # the datagram's first message from the autopilot component
        for msg in mine:
            name = msg.name
            if special is not None and name not in special:
                if from_autopilot is None and msg.src_compid == target_compid:
                    from_autopilot = msg
                latest[name] = msg
                latest_t_s[name] = now_s
                continue
            if name == "HEARTBEAT":
                if not is_autopilot_heartbeat(msg) or msg.src_compid != target_compid:
                    continue
                self._last_heartbeat_s = now_s
                self.heartbeat = HeartbeatInfo.from_message(msg)
                self.found.set()
            if from_autopilot is None and msg.src_compid == target_compid:
                from_autopilot = msg
            if name == "COMMAND_ACK":
                acks = self._pending_acks.get(msg["command"])
                if acks is not None:
                    acks.put_nowait(msg)
            latest[name] = msg
            latest_t_s[name] = now_s
            if self._waiters:
                for entry in list(self._waiters):
                    wanted, predicate, fut = entry
                    if wanted == name and not fut.done() and predicate(msg):
                        fut.set_result(msg)
            for listener in self._listeners_all:
                listener(msg)
            named = self._listeners_of.get(name)
            if named is not None:
                for listener in named:
                    listener(msg)
            special = None if self._waiters or self._listeners_all else self._special_names  # a listener may add one
        if from_autopilot is not None and self.found.is_set():
            self._last_alive_s = now_s  # any autopilot message is a sign of life
            if self.lost.is_set():
                log.info("vehicle %d: link back (%s)", sysid, from_autopilot.name)
                self.lost.clear()

    def latest(self, name: str) -> Message | None:
        """The most recent message ``name`` from this vehicle, or None."""
        return self._latest.get(name)

    def age_s(self, name: str) -> float:
        """Mission seconds since ``name`` last arrived (inf if never)."""
        t = self._latest_t_s.get(name)
        return float("inf") if t is None else self.clock.now_s() - t

    async def wait_message(
        self, name: str, predicate: Callable[[Message], bool] | None = None, *, timeout_s: float
    ) -> Message:
        """Wait for the next ``name`` message satisfying ``predicate``.

        Raises ``TimeoutError`` after ``timeout_s`` mission seconds.
        """
        fut: asyncio.Future = asyncio.get_running_loop().create_future()
        entry = (name, predicate or (lambda m: True), fut)
        self._waiters.append(entry)
        try:
            return await asyncio.wait_for(fut, self.clock.wall_s(timeout_s))
        finally:
            self._waiters.remove(entry)

    # -- send -------------------------------------------------------------------

    def send(self, spec: MessageSpec) -> bool:
        """Fire-and-forget: send ``spec`` to this vehicle. False if the link cannot route it yet."""
        return self.link.send(spec, self.sysid)

    def send_heartbeat(self) -> None:
        self.send(
            MessageSpec(
                "HEARTBEAT",
                {
                    "type": int(MavType.GCS),
                    "autopilot": int(MavAutopilot.INVALID),
                    "base_mode": 0,
                    "custom_mode": 0,
                    "system_status": 4,
                    "mavlink_version": 3,
                },
            )
        )

    async def command_long(
        self,
        command: MavCmd | int,
        params: Iterable[float] = (),
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
    ) -> CommandResult:
        """Send COMMAND_LONG and wait for its COMMAND_ACK.

        Each attempt waits ``timeout_s`` mission seconds (IN_PROGRESS acks
        restart the wait); without an ack it is resent, up to ``retries``
        more times, with ``confirmation`` counting the resends. Never raises on
        refusal or silence: the outcome is the returned value. One command id
        is in flight at a time per vehicle (MAVLink command protocol).
        """
        command = int(command)
        timeout_s = self.params.command_timeout_s if timeout_s is None else timeout_s
        retries = self.params.command_retries if retries is None else retries
        p = [float(x) for x in params] + [0.0] * 7
        lock = self._command_locks.setdefault(command, asyncio.Lock())
        async with lock:
            acks: asyncio.Queue[Message] = asyncio.Queue()  # a late ack to an earlier attempt still counts
            self._pending_acks[command] = acks
            try:
                for attempt in range(1, retries + 2):
                    self.send(
                        MessageSpec(
                            "COMMAND_LONG",
                            {
                                "target_system": self.sysid,
                                "target_component": self.params.target_compid,
                                "command": command,
                                "confirmation": min(attempt - 1, 255),
                                "param1": p[0],
                                "param2": p[1],
                                "param3": p[2],
                                "param4": p[3],
                                "param5": p[4],
                                "param6": p[5],
                                "param7": p[6],
                            },
                        )
                    )
                    try:
                        ack = await self._await_final_ack(acks, timeout_s)
                    except TimeoutError:
                        continue
                    return CommandResult(command, _result(ack["result"]), attempt, ack.get("result_param2", 0))
                return CommandResult(command, None, retries + 1)
            finally:
                self._pending_acks.pop(command, None)

    async def _await_final_ack(self, acks: asyncio.Queue[Message], timeout_s: float) -> Message:
        while True:
            ack = await asyncio.wait_for(acks.get(), max(self.clock.wall_s(timeout_s), MIN_ACK_WAIT_WALL_S))
            if ack["result"] != MavResult.IN_PROGRESS:
                return ack

    async def set_message_interval(self, message_name: str, rate_hz: float) -> CommandResult:
        """Ask for ``message_name`` at ``rate_hz`` (MAV_CMD_SET_MESSAGE_INTERVAL; 0 Hz stops it).

        The interval is in microseconds of the vehicle's (simulated) time.
        """
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return await self.command_long(MavCmd.SET_MESSAGE_INTERVAL, (self.link.message_id(message_name), interval_us))

    async def request_message(self, message_name: str) -> CommandResult:
        """Ask for one ``message_name`` now (MAV_CMD_REQUEST_MESSAGE)."""
        return await self.command_long(MavCmd.REQUEST_MESSAGE, (self.link.message_id(message_name),))

    # -- parameters ---------------------------------------------------------------

    async def read_param(
        self, name: str, *, timeout_s: float | None = None, retries: int | None = None
    ) -> float | None:
        """The value of the vehicle's parameter ``name`` (PARAM_REQUEST_READ, answered by PARAM_VALUE),
        or None when no answer came in ``retries + 1`` attempts of ``timeout_s`` mission seconds (the
        vehicle has no such parameter, or the answers were lost). Float parameters only: an integer
        one may be byte-wise encoded in the float."""
        timeout_s = self.params.command_timeout_s if timeout_s is None else timeout_s
        retries = self.params.command_retries if retries is None else retries
        for _ in range(retries + 1):
            waiting = asyncio.ensure_future(
                self.wait_message("PARAM_VALUE", lambda m: _param_name(m) == name, timeout_s=timeout_s)
            )
            await asyncio.sleep(0)  # the waiter is registered before the request goes out
            self.send(
                MessageSpec(
                    "PARAM_REQUEST_READ",
                    {
                        "target_system": self.sysid,
                        "target_component": self.params.target_compid,
                        "param_id": name,
                        "param_index": -1,
                    },
                )
            )
            try:
                return float((await waiting)["param_value"])
            except TimeoutError:
                continue
        return None

    async def set_param(
        self, name: str, value: float, *, timeout_s: float | None = None, retries: int | None = None
    ) -> float | None:
        """Set the vehicle's float parameter ``name`` (PARAM_SET, confirmed by the PARAM_VALUE the
        vehicle echoes); the value it now has, or None when no echo came (see :meth:`read_param`)."""
        timeout_s = self.params.command_timeout_s if timeout_s is None else timeout_s
        retries = self.params.command_retries if retries is None else retries
        for _ in range(retries + 1):
            waiting = asyncio.ensure_future(
                self.wait_message("PARAM_VALUE", lambda m: _param_name(m) == name, timeout_s=timeout_s)
            )
            await asyncio.sleep(0)
            self.send(
                MessageSpec(
                    "PARAM_SET",
                    {
                        "target_system": self.sysid,
                        "target_component": self.params.target_compid,
                        "param_id": name,
                        "param_value": float(value),
                        "param_type": _MAV_PARAM_TYPE_REAL32,
                    },
                )
            )
            try:
                return float((await waiting)["param_value"])
            except TimeoutError:
                continue
        return None

    # -- health -----------------------------------------------------------------

    def health(self) -> LinkHealth:
        now_s = self.clock.now_s()
        age = float("inf") if self._last_heartbeat_s is None else now_s - self._last_heartbeat_s
        silence = float("inf") if self._last_alive_s is None else now_s - self._last_alive_s
        return LinkHealth(
            age, self.link.rx_count[self.sysid], self.link.tx_count[self.sysid], self.lost.is_set(), silence
        )

    @property
    def alive(self) -> bool:
        return self.found.is_set() and not self.lost.is_set()

    async def run(self) -> None:
        """Send heartbeats and watch for link loss until cancelled.

        Loss: no message at all from the autopilot component for
        ``heartbeat_timeout_s`` after its first HEARTBEAT — sets :attr:`lost`
        (cleared by the next message from the autopilot). A ground-station
        stall is not a link loss, however long: when this loop wakes up late,
        datagrams that arrived meanwhile may still wait in the socket (and, at a
        speed-up, a stall of a few tenths of a wall second is seconds of mission
        time), so the check waits one more watch period. It waits so at most
        :data:`_LATE_CHECKS_DEFERRED` times in a row, so that a loop that always
        wakes late still detects a loss.
        """
        period = self.params.heartbeat_period_s
        timeout_s = self.params.heartbeat_timeout_s
        watch_s = min(period, timeout_s / 25.0)
        next_heartbeat_s = self.clock.now_s()
        prev_s = next_heartbeat_s
        late_in_a_row = 0
        while True:
            now_s = self.clock.now_s()
            late_in_a_row = late_in_a_row + 1 if now_s - prev_s > 3.0 * watch_s else 0
            prev_s = now_s
            if now_s >= next_heartbeat_s:
                self.send_heartbeat()
                next_heartbeat_s += period * max(1, int((now_s - next_heartbeat_s) // period) + 1)
            silence_s = math.inf if self._last_alive_s is None else now_s - self._last_alive_s
            if (
                self._last_alive_s is not None
                and not self.lost.is_set()
                and silence_s > timeout_s
                and not 0 < late_in_a_row <= _LATE_CHECKS_DEFERRED
            ):
                log.warning("vehicle %d: nothing heard for %.1f s, lost", self.sysid, now_s - self._last_alive_s)
                self.lost_count += 1
                self.lost.set()
            await self.clock.sleep(watch_s)


#: Link-loss checks in a row that :meth:`VehicleSession.run` defers because its loop woke up late.
_LATE_CHECKS_DEFERRED = 3

_MAV_PARAM_TYPE_REAL32 = 9


def _param_name(msg: Message) -> str:
    value = msg["param_id"]
    if isinstance(value, (bytes, bytearray)):
        value = value.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(value).rstrip("\x00")


def _result(value: int) -> MavResult | None:
    try:
        return MavResult(value)
    except ValueError:
        return MavResult.FAILED


async def discover(
    links: Iterable[Link],
    clock: Clock,
    *,
    expected_sysids: Iterable[int] | None = None,
    timeout_s: float,
    on_found: Callable[[int, Link, Message], None] | None = None,
    hello_period_s: float = 1.0,
) -> dict[int, tuple[Link, Message]]:
    """Find autopilots by their HEARTBEATs.

    Returns ``{sysid: (link, heartbeat)}`` once every expected system id has
    been heard (or, with ``expected_sysids`` None, after ``timeout_s`` with all
    heard). Never raises on timeout: missing vehicles are simply absent. Sends
    a GCS heartbeat on links with a default peer every ``hello_period_s`` so
    autopilots that speak only after hearing us (ArduPilot) start streaming.
    """
    links = list(links)
    expected = None if expected_sysids is None else set(expected_sysids)
    found: dict[int, tuple[Link, Message]] = {}
    done = asyncio.get_running_loop().create_future()

    def handler_for(link: Link) -> Callable[[Message], None]:
        def handle(msg: Message) -> None:
            if not is_autopilot_heartbeat(msg) or msg.src_compid != MavComponent.AUTOPILOT1:
                return
            if msg.src_sysid in found or (expected is not None and msg.src_sysid not in expected):
                return
            found[msg.src_sysid] = (link, msg)
            if on_found is not None:
                on_found(msg.src_sysid, link, msg)
            if expected is not None and expected <= set(found) and not done.done():
                done.set_result(None)

        return handle

    unsubscribes = [link.subscribe(handler_for(link)) for link in links]
    hello = MessageSpec(
        "HEARTBEAT",
        {"type": int(MavType.GCS), "autopilot": int(MavAutopilot.INVALID), "system_status": 4, "mavlink_version": 3},
    )
    try:
        deadline_s = clock.now_s() + timeout_s
        while not done.done() and clock.now_s() < deadline_s:
            for link in links:
                link.send(hello, 0)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(
                    asyncio.shield(done), clock.wall_s(min(hello_period_s, deadline_s - clock.now_s()))
                )
    finally:
        for unsubscribe in unsubscribes:
            unsubscribe()
        if not done.done():
            done.cancel()
    return found
