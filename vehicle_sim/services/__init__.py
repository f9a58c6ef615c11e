"""The vehicle's MAVLink services: one module per protocol, around a node that keeps the state.

As MAVSDK and Skybrush give each MAVLink service its own module, a
:class:`vehicle_sim.node.VehicleNode` is wired from:

* :mod:`~vehicle_sim.services.commands`: COMMAND_LONG / COMMAND_INT and SET_MODE;
* :mod:`~vehicle_sim.services.setpoints`: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT;
* :mod:`~vehicle_sim.services.params`: the PARAM_* protocol and the simulator's own parameters;
* :mod:`~vehicle_sim.services.mission`: the MISSION_* protocol (no missions: an empty plan);
* :mod:`~vehicle_sim.services.timesync`: TIMESYNC;
* :mod:`~vehicle_sim.services.telemetry`: the outgoing messages built from the state, their streams
  (SET_MESSAGE_INTERVAL's schedules, REQUEST_DATA_STREAM) and STATUSTEXT.

A service decodes and answers its protocol and changes the vehicle only through the node's
methods (arm, set a mode, start a take-off, take a setpoint, move home); every PX4 / ArduPilot
difference it meets is asked of the personality (:mod:`vehicle_sim.autopilots`). Each service
gives its inbound handlers by message name (``handlers()``), each called as
``handler(msg, link, peer)``. docs/architecture.md draws the whole picture.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from vehicle_sim.mavlink.codec import Inbound
from vehicle_sim.mavlink.session import LinkSession
from vehicle_sim.mavlink.streams import StreamSchedule
from vehicle_sim.mavlink.transport import Peer


@dataclass
class LinkState:
    """One of a node's links: its session and what the services keep per link."""

    session: LinkSession
    param_queue: list[int] = field(default_factory=list)
    """PARAM_VALUE indices still to send for a PARAM_REQUEST_LIST (a few per tick)."""
    streams: StreamSchedule | None = None
    """The telemetry schedule of this link."""


Handler = Callable[[Inbound, LinkState, Peer], None]
"""An inbound message handler: ``handler(msg, link, peer)``."""
