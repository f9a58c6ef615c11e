import json

import numpy as np
import pytest

from clikit.errors import UserError
from gcs.cli import main as gcs_main
from gcs.recording.report import build_report, state_at
from gcs.tracking import interp_at, rms, tracking_errors
from tests.gcs.recording.synth import expected_rms, write_synthetic_log


def test_interp_at_unwraps_angles_across_pi():
    t = np.array([0.0, 1.0])
    v = np.array([[np.pi - 0.1], [-np.pi + 0.1]])  # 0.2 rad apart across the cut
    mid = interp_at(np.array([0.5, 2.0]), t, v, angular=True)
    assert np.isclose(abs(mid[0, 0]), np.pi)
    assert np.isnan(mid[1, 0])  # outside the samples


def test_tracking_errors_are_reference_minus_actual_and_wrapped():
    e = tracking_errors(np.array([[np.pi - 0.01]]), np.array([[-np.pi + 0.01]]), angular=True)
    assert np.isclose(e[0, 0], -0.02)
    assert tracking_errors(np.array([[1.0]]), np.array([[0.25]]))[0, 0] == 0.75


def test_rms_ignores_nan_rows_and_matches_sinusoid():
    t = np.arange(1000) / 1000.0
    e = np.stack([0.3 * np.sin(2 * np.pi * 5 * t), np.full_like(t, 0.01)], axis=-1)
    e[3] = np.nan
    np.testing.assert_allclose(rms(e), [0.3 / np.sqrt(2), 0.01], rtol=2e-3)
    assert np.isnan(rms(np.full((2, 1), np.nan))).all()


def test_state_at_is_a_zero_order_hold():
    out = state_at(np.array([0, 5, 10, 15]), np.array([5, 12]), np.array([2, 4]), default=0)
    assert out.tolist() == [0, 2, 2, 4]


def test_rms_from_synthetic_log_with_known_errors(synth_log, tmp_path):
    rep = build_report(synth_log.path, tmp_path, figures=False)
    expected = expected_rms()
    assert set(rep.rms) == {1, 2}
    for sysid in (1, 2):
        for key, value in expected.items():
            # MAVLink carries float32: errors of a few 1e-8 rad / m.
            assert rep.rms[sysid][key] == pytest.approx(value, abs=2e-7), (sysid, key)
    data = json.loads(rep.json_path.read_text())
    assert data["vehicles"]["1"]["rms"]["x"] == pytest.approx(0.01, abs=1e-6)
    assert data["messages"]["rx"] == synth_log.recorded_rx
    assert data["messages"]["tx"] == synth_log.recorded_tx
    assert data["messages"]["logged"] == synth_log.recorded_rx + synth_log.recorded_tx
    assert data["messages"]["source"] == "link"
    md = rep.markdown_path.read_text()
    assert "| Vehicle | e_phi | e_theta | e_psi | e_X | e_Y | e_Z |" in md
    assert "| 1 | 0.0028 | 0.0000 | 0.0030 | 0.0100 | 0.0000 | 0.0200 |" in md


def test_report_merges_into_existing_json(synth_log, tmp_path):
    (tmp_path / "report.json").write_text(
        json.dumps({"formation": {"converged": True}, "vehicles": {"1": {"final_error_m": 0.2}}})
    )
    build_report(synth_log.path, tmp_path, figures=False)
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["formation"] == {"converged": True}
    assert data["vehicles"]["1"]["final_error_m"] == 0.2
    assert set(data["vehicles"]["1"]["rms"]) == {"phi", "theta", "psi", "x", "y", "z"}


def test_counts_fall_back_to_the_log_without_link_counters(tmp_path):
    log = write_synthetic_log(tmp_path / "f.mcap", sysids=(7,), link_counts=False)
    rep = build_report(log.path, tmp_path, figures=False)
    assert rep.messages["source"] == "log"
    assert rep.messages["rx"] == log.recorded_rx
    assert set(rep.rms) == {7}


def test_figures_are_written(synth_log, tmp_path):
    rep = build_report(synth_log.path, tmp_path, figures=True)
    names = sorted(p.name for p in rep.figures)
    assert names == sorted(
        [
            "trajectories_xy.png",
            "trajectories_3d.png",
            "vehicle1_attitude.png",
            "vehicle1_position.png",
            "vehicle2_attitude.png",
            "vehicle2_position.png",
        ]
    )
    for p in rep.figures:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unfinished_log_is_a_user_error(synth_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(open(synth_log.path, "rb").read()[:5000])
    with pytest.raises(UserError, match="gcs recover"):
        build_report(cut, tmp_path, figures=False)


def test_cli_report_recover_export(synth_log, tmp_path, capsys):
    assert gcs_main(["report", str(synth_log.path), "--out", str(tmp_path), "--no-figures"]) == 0
    assert "0.0100" in capsys.readouterr().out
    assert gcs_main(["recover", str(synth_log.path), "--out", str(tmp_path / "r.mcap")]) == 0
    assert "was already complete" in capsys.readouterr().out
    assert gcs_main(["export-tlog", str(synth_log.path), str(tmp_path / "f.tlog")]) == 0
    assert f"wrote {len(synth_log.frames)} frames" in capsys.readouterr().out
    assert gcs_main(["report", str(tmp_path / "missing.mcap")]) == 2


def _walked(path, channel_ids):
    """Every wanted message, visiting every record of every chunk (the reference for the scan)."""
    import zstandard

    from gcs.recording.logread import _walk, open_reader
    from gcs.recording.recover import _chunk_records

    stream, reader = open_reader(path)
    out = []
    with stream:
        for ci in sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset):
            stream.seek(ci.chunk_start_offset)
            record = stream.read(ci.chunk_length)
            raw = memoryview(_chunk_records(memoryview(record)[9:], zstandard.ZstdDecompressor()))
            out.extend(_walk(raw, channel_ids))
    return out


def _channels(path, prefix):
    from gcs.recording.logread import open_reader

    stream, reader = open_reader(path)
    with stream:
        return {cid for cid, ch in reader.get_summary().channels.items() if ch.topic.startswith(prefix)}


def test_the_scan_reads_through_the_message_indexes_what_a_walk_finds(synth_log):
    """Same messages, same order, for some channels and for all; the chunks' indexes are used."""
    from gcs.recording import logread

    for prefix in ("/mavlink/1/rx/", "/"):
        ids = _channels(synth_log.path, prefix)
        walked = _walked(synth_log.path, ids)
        assert len(walked) > 100
        assert list(logread.scan_messages(synth_log.path, ids)) == walked


def test_a_chunk_whose_index_does_not_match_its_records_is_walked(synth_log, tmp_path, monkeypatch):
    """A message index pointing at the wrong record, or a chunk with no index: the walk's answer."""
    from gcs.recording import logread

    ids = _channels(synth_log.path, "/mavlink/")
    walked = _walked(synth_log.path, ids)
    calls = []
    real = logread._indexed

    def shifted(stream, ci, wanted, raw):
        calls.append(1)
        # Every offset one byte off: no record starts there, so the index is refused.
        moved = type(ci)(**{**vars(ci), "message_index_offsets": dict(ci.message_index_offsets)})
        got = real(stream, moved, [(cid, off) for cid, off in wanted], raw[1:])
        assert got is None
        return got

    monkeypatch.setattr(logread, "_indexed", shifted)
    assert list(logread.scan_messages(synth_log.path, ids)) == walked
    assert calls
    monkeypatch.setattr(logread, "_indexed", lambda *a: None)  # as without message indexes
    assert list(logread.scan_messages(synth_log.path, ids)) == walked


def _batches(path, ranks):
    from gcs.recording import logread

    stream, reader = logread.open_reader(path)
    with stream:
        summary = reader.get_summary()
        return [
            (cids.tolist(), times.tolist(), offsets.tolist(), [bytes(d) for d in datas])
            for cids, times, offsets, datas in logread.scan_batches(stream, summary, ranks, path)
        ]


def test_the_batches_hold_the_scans_messages_grouped_by_rank(synth_log, monkeypatch):
    """scan_batches: per chunk, the messages scan_messages gives, ordered by their channel's rank and
    then in file order; a chunk walked record by record (no usable index) gives the same batches."""
    from gcs.recording import logread

    ids = sorted(_channels(synth_log.path, "/"))
    ranks = {cid: (cid * 7) % 3 for cid in ids}  # ranks that interleave the channels
    batches = _batches(synth_log.path, ranks)
    assert len(batches) > 1
    for cids, _, offsets, _ in batches:
        keys = [(ranks[c], o) for c, o in zip(cids, offsets)]
        assert keys == sorted(keys)
    in_file_order = [
        (c, t, d) for _, _, c, t, d in sorted((k, o, c, t, d) for k, b in enumerate(batches) for c, t, o, d in zip(*b))
    ]
    assert in_file_order == list(logread.scan_messages(synth_log.path, set(ids)))
    monkeypatch.setattr(logread, "_indexed_batch", lambda *a: None)  # as without message indexes
    assert _batches(synth_log.path, ranks) == batches


def test_a_batch_whose_index_does_not_match_its_records_is_refused(synth_log):
    """_indexed_batch: records one byte off from where the index says are refused (the chunk is walked)."""
    import zstandard

    from gcs.recording import logread
    from gcs.recording.recover import _chunk_records

    stream, reader = logread.open_reader(synth_log.path)
    with stream:
        ci = sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[0]
        stream.seek(ci.chunk_start_offset)
        raw = memoryview(_chunk_records(memoryview(stream.read(ci.chunk_length))[9:], zstandard.ZstdDecompressor()))
        wanted = list(ci.message_index_offsets.items())
        assert logread._indexed_batch(stream, ci, wanted, raw) is not None
        assert logread._indexed_batch(stream, ci, wanted, raw[1:]) is None
