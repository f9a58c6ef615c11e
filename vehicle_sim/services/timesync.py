"""The time-sync service: TIMESYNC requests answered with the vehicle's simulated clock.

A request (``tc1`` = 0) is answered with ``tc1`` = simulated nanoseconds since boot (at least 1,
so that the answer never reads as a request) and the request's ``ts1``; an answer to someone
else's request (``tc1`` != 0) is ignored.
"""

from __future__ import annotations

from typing import Callable

from vehicle_sim.mavlink.codec import Inbound, MessageSpec
from vehicle_sim.mavlink.transport import Peer
from vehicle_sim.services import Handler, LinkState


class TimesyncService:
    """TIMESYNC of one vehicle; ``clock_s()`` is its simulated time since boot, s."""

    def __init__(self, clock_s: Callable[[], float]) -> None:
        self._clock_s = clock_s

    def handlers(self) -> dict[str, Handler]:
        return {"TIMESYNC": self._on_timesync}

    def _on_timesync(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        if int(msg.fields["tc1"]) != 0:
            return  # a reply to someone else's request
        ls.session.send(
            MessageSpec(
                "TIMESYNC",
                {
                    "tc1": max(1, int(self._clock_s() * 1e9)),
                    "ts1": int(msg.fields["ts1"]),
                    "target_system": msg.src_system,
                    "target_component": msg.src_component,
                },
            )
        )
