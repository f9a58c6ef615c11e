"""The mission service: the MISSION_* protocol of a vehicle that holds no mission.

A download is an empty plan (MISSION_COUNT 0); an upload of no items and MISSION_CLEAR_ALL are
accepted, an upload of items is refused as unsupported, a request for an item is an error
(there is none). Each answer carries the request's ``mission_type``.
"""

from __future__ import annotations

from mavwire.enums import MavMissionResult
from vehicle_sim.mavlink.codec import Inbound, MessageSpec
from vehicle_sim.mavlink.transport import Peer
from vehicle_sim.services import Handler, LinkState


class MissionService:
    """MISSION_* of one vehicle (module docstring); it keeps no state."""

    def handlers(self) -> dict[str, Handler]:
        return {
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_COUNT": self._on_count,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_REQUEST_INT": self._on_request_item,
            "MISSION_REQUEST": self._on_request_item,
        }

    def _on_request_list(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        ls.session.send(
            MessageSpec(
                "MISSION_COUNT",
                {
                    "target_system": msg.src_system,
                    "target_component": msg.src_component,
                    "count": 0,
                    "mission_type": int(msg.fields.get("mission_type", 0)),
                    "opaque_id": 0,
                },
            )
        )

    def _on_count(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        result = MavMissionResult.ACCEPTED if int(msg.fields["count"]) == 0 else MavMissionResult.UNSUPPORTED
        self._ack(msg, ls, result)

    def _on_clear_all(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        self._ack(msg, ls, MavMissionResult.ACCEPTED)

    def _on_request_item(self, msg: Inbound, ls: LinkState, peer: Peer) -> None:
        self._ack(msg, ls, MavMissionResult.ERROR)

    @staticmethod
    def _ack(msg: Inbound, ls: LinkState, result: MavMissionResult) -> None:
        ls.session.send(
            MessageSpec(
                "MISSION_ACK",
                {
                    "target_system": msg.src_system,
                    "target_component": msg.src_component,
                    "type": int(result),
                    "mission_type": int(msg.fields.get("mission_type", 0)),
                    "opaque_id": 0,
                },
            )
        )
