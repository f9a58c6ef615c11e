"""LinkSession.send_many: a tick's messages in as few datagrams as fit, each frame intact and counted."""

from __future__ import annotations

from vehicle_sim.mavlink.codec import Codec, Dialect, MessageSpec
from vehicle_sim.mavlink.session import DATAGRAM_BUDGET_BYTES, LinkSession


class _Recorder:
    """A transport that keeps what is sent (one entry per datagram)."""

    framed = True

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def peers(self):
        return (("127.0.0.1", 14550),)

    def send(self, data: bytes, peer) -> None:
        self.sent.append(data)


def _attitude(t_ms: int) -> MessageSpec:
    return MessageSpec(
        "ATTITUDE",
        {
            "time_boot_ms": t_ms,
            "roll": 0.1,
            "pitch": 0.2,
            "yaw": 0.3,
            "rollspeed": 0.01,
            "pitchspeed": 0.02,
            "yawspeed": 0.03,
        },
    )


def test_messages_share_datagrams_up_to_the_budget_and_decode_one_by_one():
    transport = _Recorder()
    session = LinkSession(transport, Codec(Dialect.COMMON, sysid=7, compid=1))
    specs = [_attitude(t) for t in range(1, 101)]  # 100 x 40-byte frames: more than one datagram
    session.send_many(specs)
    assert len(transport.sent) > 1 and all(len(d) <= DATAGRAM_BUDGET_BYTES for d in transport.sent)
    assert session.stats().sent == 100
    decoder = Codec(Dialect.COMMON, sysid=255, compid=190).decoder()
    got = [m for d in transport.sent for m in decoder.feed(d, framed=True)]
    assert [m.fields["time_boot_ms"] for m in got] == list(range(1, 101))
    assert all(m.name == "ATTITUDE" and m.src_system == 7 for m in got)


def test_a_single_message_is_one_datagram_byte_identical_to_send():
    a, b = _Recorder(), _Recorder()
    LinkSession(a, Codec(Dialect.COMMON, sysid=7, compid=1)).send_many([_attitude(5)])
    LinkSession(b, Codec(Dialect.COMMON, sysid=7, compid=1)).send(_attitude(5))
    assert a.sent == b.sent and len(a.sent) == 1
