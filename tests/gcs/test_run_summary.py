"""The lines ``gcs run`` ends with (``gcs.commands.run.summary_lines``), from a report.json."""

from __future__ import annotations

from pathlib import Path

from gcs.commands.run import summary_lines


def _report(**formation) -> dict:
    f = {
        "radius_error_m": 1.6677929526309754e-07,
        "spacing_error_m": 0.006462787322234043,
        "reference_radius_error_m": 2.5e-05,
        "reference_spacing_error_m": 0.0012,
        "tracking_error_m": 0.0312,
        "tolerances": {"tracking_m": 0.1},
        "min_separation_m": 1.3633190150251202,
        "time_to_converge_s": 26.759999999999998,
        "lost": [],
    }
    f.update(formation)
    return {"formation": f, "sim_time_s": 74.84, "wall_time_s": 4.88, "speedup": 20.0}


def test_figures_are_rounded_and_the_achieved_speed_is_set_against_the_one_asked_for():
    lines = summary_lines(_report(), True, "converged", [])
    assert lines[0] == (
        "mission completed, formation converged: references: radius error 2.5e-05 m, spacing "
        "error 0.0012 m; tracking 0.0312 m (tolerance 0.1 m); measured: radius error 1.67e-07 m, "
        "spacing error 0.00646 m; min separation 1.36 m, time to converge 26.8 s"
    )
    assert lines[-1].startswith("simulated 74.8 s in 4.9 s of wall time: 15.3x real time (--speedup 20 ")


def test_missing_figures_lost_vehicles_and_errors_are_listed():
    report = _report(time_to_converge_s=None, lost=[3])
    report["wall_time_s"] = 0.0  # no speed to give
    lines = summary_lines(report, False, "NOT converged", ["vehicle 3: link lost"])
    report["vehicles"] = {"3": {"ending": "lost_airborne"}, "1": {"ending": "landed_disarmed"}}
    lines = summary_lines(report, False, "NOT converged", ["vehicle 3: link lost"])
    assert lines == [
        "mission NOT completed, formation NOT converged: references: radius error 2.5e-05 m, spacing "
        "error 0.0012 m; tracking 0.0312 m (tolerance 0.1 m); measured: radius error 1.67e-07 m, "
        "spacing error 0.00646 m; min separation 1.36 m, time to converge n/a s",
        "  lost at the end: vehicle(s) 3",
        "  vehicle 3: link lost",
        "  vehicle 3: lost while airborne, left to its own failsafe",
    ]


def test_the_last_line_lists_what_the_run_wrote():
    from gcs.commands.run import written_line

    line = written_line(
        Path("runs/m"),
        ["flight.mcap", "report.json", "report.md", "vehicles1-5.log"],
        ["trajectories_xy.png", "trajectories_3d.png"],
    )
    assert line == "wrote runs/m/: flight.mcap, report.json, report.md, vehicles1-5.log and 2 figures (PNG)"
    assert written_line(Path("o"), ["flight.mcap"], []) == "wrote o/: flight.mcap"  # --no-figures: none named
