import socket
import threading

import pytest

from gcs.cli import main as gcs_main
from gcs.recording.logread import RawFrame
from gcs.recording.recorder import Direction
from gcs.recording.replay import replay_frames


class FakeClock:
    def __init__(self):
        self.now = 100.0
        self.waits = []

    def monotonic(self):
        return self.now

    def wait(self, dt):
        self.waits.append(round(dt, 9))
        self.now += dt
        return False


def _frames(times_ns):
    return [RawFrame(t, Direction.RX, 1, bytes([i])) for i, t in enumerate(times_ns)]


def test_scheduler_keeps_recorded_spacing_divided_by_rate():
    clock, sent = FakeClock(), []
    res = replay_frames(
        _frames([0, 1_000_000_000, 1_500_000_000, 3_500_000_000]),
        sent.append,
        rate=2.0,
        monotonic_s=clock.monotonic,
        wait=clock.wait,
    )
    assert sent == [b"\x00", b"\x01", b"\x02", b"\x03"]
    assert clock.waits == [0.5, 0.25, 1.0]
    assert res.frames == 4 and not res.stopped and res.log_span_s == 3.5


def test_scheduler_stops_when_asked_and_rate_zero_does_not_wait():
    sent = []
    res = replay_frames(_frames([0, 10**9, 2 * 10**9]), sent.append, rate=1.0, wait=lambda dt: True)
    assert res.stopped and sent == [b"\x00"]
    clock = FakeClock()
    res = replay_frames(_frames([0, 10**9]), sent.append, rate=0, monotonic_s=clock.monotonic, wait=clock.wait)
    assert res.frames == 2 and clock.waits == []
    with pytest.raises(ValueError, match="rate"):
        replay_frames([], sent.append, rate=-1)


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_replay_delivers_the_recorded_sequence_to_a_listening_socket(synth_log, capsys):
    expected = [f for d, f, _ in sorted(synth_log.frames, key=lambda f: f[2]) if d == "rx"]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    port = sock.getsockname()[1]
    received = []

    def listen():
        try:
            for _ in range(len(expected)):
                received.append(sock.recv(4096))
        except TimeoutError:
            pass

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    try:
        # 18 s of flight at 50x: about 0.4 s.
        assert gcs_main(["replay", str(synth_log.path), "--to", f"udpout:127.0.0.1:{port}", "--rate", "50"]) == 0
        listener.join(timeout=20)
    finally:
        sock.close()
    assert f"sent {len(expected)} frames" in capsys.readouterr().out
    assert received == expected


def test_replay_rejects_a_bad_rate(synth_log, capsys):
    with pytest.raises(SystemExit):
        gcs_main(["replay", str(synth_log.path), "--to", "udpout:127.0.0.1:9", "--rate", "-2"])
    assert "--rate must be >= 0" in capsys.readouterr().err
