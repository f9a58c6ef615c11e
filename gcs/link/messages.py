"""Message specs and received messages: what the domain sees of MAVLink.

The domain (sessions, vehicles, the mission) never touches pymavlink
objects. It sends a :class:`MessageSpec` (a MAVLink message name and its
fields) and receives :class:`Message` values, both built by the codec in
:mod:`gcs.link.codec`, the only module on this side that builds or reads
pymavlink message objects.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any


@dataclass(frozen=True)
class MessageSpec:
    """A message to send: MAVLink name (``"HEARTBEAT"``) and field values.

    Fields left out are sent as zero (numbers), empty (strings) or zero arrays.
    Unknown names or fields raise ``ValueError`` in the codec.
    """

    name: str
    fields: Mapping[str, Any] = field(default_factory=dict)


@dataclass(slots=True)
class Message:
    """A decoded message received from a peer.

    ``fields`` maps pymavlink field names to values (``char`` arrays as ``str``,
    other arrays as lists). ``msg["x"]`` is ``msg.fields["x"]``.

    Treat as read-only. Not a frozen dataclass only because one is built per received
    message: a frozen one costs about three times as much to construct.
    """

    name: str
    src_sysid: int
    src_compid: int
    fields: Mapping[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]

    def get(self, key: str, default: Any = None) -> Any:
        return self.fields.get(key, default)


class Direction(Enum):
    """Direction of a MAVLink message as seen by the ground station."""

    RX = "rx"  # received from a vehicle
    TX = "tx"  # sent to a vehicle
