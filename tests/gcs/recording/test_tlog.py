from pymavlink import mavutil

from gcs.recording.recorder import Direction
from gcs.recording.tlog import export_tlog


def _read_tlog(path):
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    try:
        for _ in range(1_000_000):  # bounded
            m = conn.recv_match(blocking=False)
            if m is None:
                break
            out.append(m)
    finally:
        conn.close()
    return out


def test_exported_tlog_reads_back_with_the_same_sequence(synth_log, tmp_path):
    out = tmp_path / "flight.tlog"
    n = export_tlog(synth_log.path, out)
    assert n == len(synth_log.frames)
    msgs = _read_tlog(out)
    in_log_time_order = sorted(synth_log.frames, key=lambda f: f[2])  # stable
    assert [bytes(m.get_msgbuf()) for m in msgs] == [f for _, f, _ in in_log_time_order]
    assert [int(round(m._timestamp * 1e6)) for m in msgs] == [t // 1000 for _, _, t in in_log_time_order]
    assert {m.get_srcSystem() for m in msgs} == {1, 2, 255}


def test_export_one_direction(synth_log, tmp_path):
    out = tmp_path / "rx.tlog"
    n = export_tlog(synth_log.path, out, Direction.RX)
    assert n == synth_log.recorded_rx
    assert all(m.get_srcSystem() in (1, 2) for m in _read_tlog(out))
