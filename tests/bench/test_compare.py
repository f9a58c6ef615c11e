"""bench/compare.py: the figures it reads from a benchmark's output and how it judges two revisions."""

from __future__ import annotations

import json

import pytest

from tests.benchmodules import load_bench


@pytest.fixture(scope="module")
def compare():
    return load_bench("compare.py")


def test_a_json_document_is_read_with_records_keyed_by_their_n(compare):
    doc = {
        "results": [{"n": 5, "us_per_step": 9.4, "neighbour_search": "brute"}, {"n": 100, "us_per_step": 40.0}],
        "ok": True,
        "dt_s": 0.02,
    }
    assert compare.parse_output(json.dumps(doc)) == {
        "results[n=5].n": 5.0,
        "results[n=5].us_per_step": 9.4,
        "results[n=100].n": 100.0,
        "results[n=100].us_per_step": 40.0,
        "dt_s": 0.02,
    }


def test_json_lines_are_keyed_by_their_n(compare):
    text = 'warming up\n{"n": 1, "vehicle_steps_per_s": 10}\n{"n": 100, "vehicle_steps_per_s": 30}\n'
    assert compare.parse_output(text) == {
        "n=1.n": 1.0,
        "n=1.vehicle_steps_per_s": 10.0,
        "n=100.n": 100.0,
        "n=100.vehicle_steps_per_s": 30.0,
    }


@pytest.mark.parametrize(
    "path, lower",
    [
        ("results[n=5].us_per_step", True),
        ("a.vehicle_steps_per_s", False),
        ("batch.rtf_cpu", False),
        ("one_seed.wall_s", True),
        ("real_time_factor", False),
        ("x.neighbour_search_us", True),
        ("us_per_vehicle_tick.mean", True),
        ("all_runs_us_per_vehicle_tick_mean[0]", True),
        ("cases.batch.rtf_cpu", False),
        ("n=100.vehicle_steps_per_s", False),
        ("results[n=100].cpu_load.gcs", True),
        ("results[n=100].cpu_load.vehicle_process_max", True),
    ],
)
def test_times_are_better_low_and_rates_high(compare, path, lower):
    assert compare.lower_is_better(path) is lower


def test_the_comparison_takes_medians_and_names_the_faster_revision(compare):
    rounds = {
        "A": [
            {"x.us_per_step": 10.0, "x.steps_per_s": 100.0},
            {"x.us_per_step": 12.0, "x.steps_per_s": 80.0},
            {"x.us_per_step": 30.0, "x.steps_per_s": 30.0},
        ],
        "B": [
            {"x.us_per_step": 8.0, "x.steps_per_s": 120.0},
            {"x.us_per_step": 9.0, "x.steps_per_s": 110.0},
            {"x.us_per_step": 7.0, "x.steps_per_s": 150.0},
        ],
    }
    rows = {r["figure"]: r for r in compare.compare(rounds, compare.DEFAULT_FIGURES)}
    assert rows["x.us_per_step"]["median"] == {"A": 12.0, "B": 8.0}
    assert rows["x.us_per_step"]["faster"] == "B by 50 %"
    assert rows["x.steps_per_s"]["median"] == {"A": 80.0, "B": 120.0}
    assert rows["x.steps_per_s"]["B / A"] == 1.5
    assert rows["x.steps_per_s"]["faster"] == "B by 50 %"


def test_a_figure_missing_from_one_round_is_left_out(compare):
    rounds = {"A": [{"p.us_per_step": 1.0, "q.us_per_step": 2.0}], "B": [{"p.us_per_step": 1.0}]}
    assert [r["figure"] for r in compare.compare(rounds, compare.DEFAULT_FIGURES)] == ["p.us_per_step"]


def test_a_checked_out_revision_gets_the_c_extensions_its_pyproject_declares(compare, tmp_path):
    """What the editable install does for the working tree, done for a revision's worktree: the
    extension is compiled in place and imports from there."""
    import subprocess
    import sys
    import sysconfig
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    tree = tmp_path / "rev"
    (tree / "gcs" / "recording").mkdir(parents=True)
    (tree / "pyproject.toml").write_text((root / "pyproject.toml").read_text())
    source = "_framerecords.c"
    (tree / "gcs" / "recording" / source).write_bytes((root / "gcs" / "recording" / source).read_bytes())
    for package in ("gcs", "gcs/recording"):  # empty packages: the extension alone is imported
        (tree / package / "__init__.py").write_text("")
    compare._build_extensions(tree)
    built = tree / "gcs" / "recording" / ("_framerecords" + sysconfig.get_config_var("EXT_SUFFIX"))
    assert built.is_file()
    probe = "import gcs.recording._framerecords as m; print(m.__file__)"
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=tree, env={"PYTHONPATH": str(tree)}, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()) == built
