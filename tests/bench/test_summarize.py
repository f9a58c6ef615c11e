"""bench/summarize.py: the benchmark tables in bench/README.md and README.md are what the committed
result files in bench/results/ give, so no figure in them can drift from its file."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from tests.benchmodules import load_bench

ROOT = Path(__file__).resolve().parents[2]


summarize = load_bench("summarize.py")


@pytest.mark.parametrize("path", [ROOT / "bench" / "README.md", ROOT / "README.md"], ids=["bench", "top"])
def test_the_committed_tables_are_what_the_result_files_give(path):
    make = summarize.TARGETS[path]
    assert summarize.region(path.read_text("utf-8")) == make(), (
        f"{path.relative_to(ROOT)} is stale: run `python bench/summarize.py --write`"
    )


def test_every_committed_result_file_has_a_row_and_every_row_a_bench_script():
    rows = summarize.rows()
    files = {r.file for r in rows}
    committed = {
        f"results/{p.relative_to(ROOT / 'bench' / 'results')}"
        for p in (ROOT / "bench" / "results").glob("*")
        if p.is_file()
    }
    assert committed <= files, committed - files
    for r in rows:
        script = r.bench.split()[0]
        assert (ROOT / "bench" / script).is_file(), script
        assert r.met in {"yes", "no", "-", "n/a"}, r


def test_a_missing_result_file_gives_a_row_that_says_so(tmp_path):
    rows = summarize.rows(tmp_path)
    assert [r.bench for r in rows] == [b for b, _, _ in summarize.BENCHES]
    assert all(r.figure == "no committed result" and r.met == "n/a" for r in rows)


def test_the_speedup_row_counts_the_flights_in_the_file(tmp_path):
    run = {"speedup_requested": 20.0, "achieved_speedup": 19.5, "rms_rel_diff": {"phi": 0.02}, "target_met": False}
    one = {"speedup_requested": 1.0, "achieved_speedup": 1.0}
    ok = dict(run, achieved_speedup=20.4, target_met=True, rms_rel_diff={"phi": -0.031})
    (tmp_path / "speedup.json").write_text(json.dumps({"runs": [one, run, ok]}))
    (row,) = [r for r in summarize.rows(tmp_path) if r.file == "results/speedup.json"]
    assert row.figure.startswith("1 of 2 flights met the target: 19.5-20.4x for 20x asked")
    assert "RMS within 3.1 %" in row.figure and row.met == "no"


def test_the_speedup_row_needs_an_ordinary_stretch_and_the_log_span(tmp_path):
    """Met only with a flight at yardstick >= 55 ms making 20x, RMS and log span within 1 %."""
    one = {"speedup_requested": 1.0, "achieved_speedup": 1.0}
    fast = {
        "speedup_requested": 20.0,
        "achieved_speedup": 20.3,
        "rms_rel_diff": {"phi": 0.004},
        "target_met": True,
        "log_span_rel_diff": 0.004,
        "yardstick_ms_before": 47.0,
    }

    def row(*runs):
        (tmp_path / "speedup.json").write_text(json.dumps({"runs": [one, *runs]}))
        (r,) = [r for r in summarize.rows(tmp_path) if r.file == "results/speedup.json"]
        return r

    assert row(fast).met == "no"  # only a fast stretch
    slow = dict(fast, yardstick_ms_before=73.0)
    r = row(fast, slow)
    assert r.met == "yes" and "20.30x at 73 ms" in r.figure and "log span within 0.4 %" in r.figure
    assert row(fast, dict(slow, log_span_rel_diff=-0.02)).met == "no"
    assert row(fast, dict(slow, achieved_speedup=19.8)).met == "no"


def test_the_scale_row_judges_250_vehicles_and_the_cpu_at_100(tmp_path):
    def result(n, rtf, p99, gcs, veh, dropped=0):
        return {
            "n": n,
            "real_time_factor": rtf,
            "converged": True,
            "cpu_load": {"gcs": gcs, "vehicle_process_max": veh},
            "setpoint_latency_ms": {"p99": p99},
            "gcs_loop_ms": {"p99": 5.0},
            "messages": {"vehicle_to_gcs": {"dropped": dropped}},
        }

    def row(*results):
        (tmp_path / "scale.json").write_text(json.dumps({"results": list(results)}))
        (r,) = [r for r in summarize.rows(tmp_path) if r.file == "results/scale.json"]
        return r

    good100, good250 = result(100, 1.0, 8.0, 0.4, 0.3), result(250, 0.995, 18.0, 0.9, 0.8)
    assert row(good100, good250).met == "yes"
    assert "CPU 0.40 / 0.30 core" in row(good100, good250).figure
    assert row(result(100, 1.0, 8.0, 0.6, 0.3), good250).met == "no"  # the ground station above half a core
    assert row(good100, result(250, 0.995, 25.0, 0.9, 0.8)).met == "no"  # latency
    assert row(good100, result(250, 0.995, 18.0, 0.9, 0.8, dropped=3)).met == "no"
    assert row(good100).met == "no"  # 250 not flown


def test_write_replaces_only_the_marked_region():
    text = "intro\n<!-- summary:begin -->\nold table\n<!-- summary:end -->\nafter\n"
    new = summarize.with_table(text, "| a |\n")
    assert new == "intro\n<!-- summary:begin -->\n| a |\n<!-- summary:end -->\nafter\n"
    assert summarize.region(new) == "| a |\n"


def test_the_readme_links_to_the_bench_details():
    table = summarize.short_table()
    assert re.search(r"\(bench/README\.md\)", table)
    assert len(table.splitlines()) == len(summarize.BENCHES) + 2
