"""The stateless MAVLink services on their own (the others are exercised through a node in
tests/vehicle_sim/mavlink/test_node_*.py)."""

from __future__ import annotations

import pytest

from mavwire.enums import MavMissionResult
from vehicle_sim.mavlink.codec import Inbound
from vehicle_sim.services import LinkState
from vehicle_sim.services.mission import MissionService
from vehicle_sim.services.timesync import TimesyncService


class _Session:
    """Records what a service sends."""

    def __init__(self) -> None:
        self.sent = []

    def send(self, spec) -> None:
        self.sent.append(spec)


def _link() -> LinkState:
    return LinkState(_Session())  # type: ignore[arg-type]


def _msg(name: str, **fields) -> Inbound:
    return Inbound(name, 0, fields, 255, 190, False)


def test_timesync_answers_requests_on_the_simulated_clock_and_ignores_answers():
    """A request (tc1 = 0) gets tc1 = simulated ns since boot (at least 1) and its ts1 back, to its sender."""
    clock = {"t": 12.5}
    service = TimesyncService(lambda: clock["t"])
    handler = service.handlers()["TIMESYNC"]
    ls = _link()
    handler(_msg("TIMESYNC", tc1=0, ts1=777), ls, None)
    (reply,) = ls.session.sent
    assert reply.name == "TIMESYNC"
    assert reply.fields["tc1"] == 12_500_000_000 and reply.fields["ts1"] == 777
    assert reply.fields["target_system"] == 255 and reply.fields["target_component"] == 190
    clock["t"] = 0.0
    handler(_msg("TIMESYNC", tc1=0, ts1=1), ls, None)
    assert ls.session.sent[-1].fields["tc1"] == 1  # never 0: that would read as a request
    handler(_msg("TIMESYNC", tc1=5, ts1=1), ls, None)  # someone else's answer
    assert len(ls.session.sent) == 2


@pytest.mark.parametrize(
    ("name", "fields", "reply", "result"),
    [
        ("MISSION_REQUEST_LIST", {"mission_type": 1}, "MISSION_COUNT", None),
        ("MISSION_COUNT", {"count": 0, "mission_type": 0}, "MISSION_ACK", MavMissionResult.ACCEPTED),
        ("MISSION_COUNT", {"count": 3, "mission_type": 0}, "MISSION_ACK", MavMissionResult.UNSUPPORTED),
        ("MISSION_CLEAR_ALL", {"mission_type": 2}, "MISSION_ACK", MavMissionResult.ACCEPTED),
        ("MISSION_REQUEST_INT", {"seq": 0, "mission_type": 0}, "MISSION_ACK", MavMissionResult.ERROR),
        ("MISSION_REQUEST", {"seq": 0}, "MISSION_ACK", MavMissionResult.ERROR),
    ],
)
def test_mission_protocol_of_a_vehicle_with_no_mission(name, fields, reply, result):
    """An empty plan to download, empty uploads and clears accepted, items refused; the mission type echoed."""
    ls = _link()
    MissionService().handlers()[name](_msg(name, **fields), ls, None)
    (sent,) = ls.session.sent
    assert sent.name == reply
    assert sent.fields["mission_type"] == fields.get("mission_type", 0)
    if result is None:
        assert sent.fields["count"] == 0
    else:
        assert sent.fields["type"] == int(result)
